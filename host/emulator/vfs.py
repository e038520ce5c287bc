"""The emulated board's flash filesystem: a host folder seen as MicroPython's ``/``.

Paths are resolved against an emulated current directory and confined to the
folder; errors are raised the way MicroPython's littlefs VFS raises them, as
``OSError(errno)`` whose text is ``[Errno 2] ENOENT``.

    fs = Vfs(Path("/tmp/flash"))
    fs.mkdir("/lib")
    with fs.open("/lib/x.py", "w") as f:
        f.write("X = 1\\n")
    fs.stat("lib/x.py")          # (32768, 0, 0, 0, 0, 0, 6, mtime, mtime, mtime)
"""

from __future__ import annotations

import errno
import os
import posixpath
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from device import manifest

# MicroPython's stat/ilistdir report only the type bits.
S_IFDIR = 0x4000
S_IFREG = 0x8000

# The errno names MicroPython's rp2 port knows (py/moderrno.c); others print as a number.
MP_ERRNO_NAMES = {
    errno.EPERM: "EPERM",
    errno.ENOENT: "ENOENT",
    errno.EIO: "EIO",
    errno.EBADF: "EBADF",
    errno.EAGAIN: "EAGAIN",
    errno.ENOMEM: "ENOMEM",
    errno.EACCES: "EACCES",
    errno.EEXIST: "EEXIST",
    errno.ENODEV: "ENODEV",
    errno.EISDIR: "EISDIR",
    errno.EINVAL: "EINVAL",
    errno.EOPNOTSUPP: "EOPNOTSUPP",
    errno.EADDRINUSE: "EADDRINUSE",
    errno.ECONNABORTED: "ECONNABORTED",
    errno.ECONNRESET: "ECONNRESET",
    errno.ENOBUFS: "ENOBUFS",
    errno.ENOTCONN: "ENOTCONN",
    errno.ETIMEDOUT: "ETIMEDOUT",
    errno.ECONNREFUSED: "ECONNREFUSED",
    errno.EHOSTUNREACH: "EHOSTUNREACH",
    errno.EALREADY: "EALREADY",
    errno.EINPROGRESS: "EINPROGRESS",
}

# Flash of a Raspberry Pi Pico as the rp2 port formats it: 1.4 MB, 4 KiB blocks.
BLOCK_SIZE = 4096
FLASH_BLOCKS = 352


def mp_oserror(code: int) -> OSError:
    """An OSError as MicroPython raises it: ``errno`` set, text ``[Errno 2] ENOENT``."""
    name = MP_ERRNO_NAMES.get(code)
    if name is None:
        return OSError(code)
    return OSError(code, name)


def _translate(exc: OSError) -> OSError:
    code = exc.errno if exc.errno is not None else errno.EIO
    if code == errno.ENOTEMPTY:
        # littlefs reports a non-empty directory as LFS_ERR_NOTEMPTY (-39).
        return OSError(39)
    return mp_oserror(code)


class Vfs:
    """A folder presented as the board's root filesystem."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root).resolve()
        self.cwd = "/"

    # --- paths ---------------------------------------------------------
    def abspath(self, path: str | bytes) -> str:
        """The emulated absolute path (``/a/b``) of ``path``."""
        if isinstance(path, bytes):
            path = path.decode()
        if not isinstance(path, str):
            raise TypeError("can't convert %s to str" % type(path).__name__)
        joined = path if path.startswith("/") else posixpath.join(self.cwd, path)
        norm = posixpath.normpath(joined)
        if norm.startswith("//"):
            norm = "/" + norm.lstrip("/")
        return norm

    def host_path(self, path: str | bytes) -> Path:
        """The host file behind an emulated path; never outside the root."""
        rel = self.abspath(path).lstrip("/")
        return self.root / rel if rel else self.root

    # --- os functions ---------------------------------------------------
    def getcwd(self) -> str:
        return self.cwd

    def chdir(self, path: str) -> None:
        target = self.abspath(path)
        host = self.host_path(target)
        if not host.exists():
            raise mp_oserror(errno.ENOENT)
        if not host.is_dir():
            raise mp_oserror(errno.ENOTDIR)
        self.cwd = target

    def ilistdir(self, path: str = "") -> Iterator[tuple[str, int, int, int]]:
        host = self.host_path(path or ".")
        try:
            names = sorted(os.listdir(host))
        except OSError as exc:
            raise _translate(exc) from None
        entries = []
        for name in names:
            st = (host / name).stat()
            if (host / name).is_dir():
                entries.append((name, S_IFDIR, 0, 0))
            else:
                entries.append((name, S_IFREG, 0, st.st_size))
        return iter(entries)

    def listdir(self, path: str = "") -> list[str]:
        return [entry[0] for entry in self.ilistdir(path)]

    def stat(self, path: str) -> tuple[int, ...]:
        host = self.host_path(path)
        try:
            st = host.stat()
        except OSError as exc:
            raise _translate(exc) from None
        is_dir = host.is_dir()
        mode = S_IFDIR if is_dir else S_IFREG
        size = 0 if is_dir else st.st_size
        mtime = int(st.st_mtime)
        return (mode, 0, 0, 0, 0, 0, size, mtime, mtime, mtime)

    def mkdir(self, path: str) -> None:
        try:
            os.mkdir(self.host_path(path))
        except OSError as exc:
            raise _translate(exc) from None

    def remove(self, path: str) -> None:
        host = self.host_path(path)
        if host == self.root:
            raise mp_oserror(errno.EPERM)
        try:
            # littlefs removes files and empty directories alike.
            if host.is_dir():
                os.rmdir(host)
            else:
                os.remove(host)
        except OSError as exc:
            raise _translate(exc) from None

    def rmdir(self, path: str) -> None:
        host = self.host_path(path)
        if host == self.root:
            raise mp_oserror(errno.EPERM)
        try:
            os.rmdir(host)
        except OSError as exc:
            raise _translate(exc) from None

    def rename(self, old: str, new: str) -> None:
        try:
            os.rename(self.host_path(old), self.host_path(new))
        except OSError as exc:
            raise _translate(exc) from None

    def statvfs(self, path: str = "/") -> tuple[int, ...]:
        used = 0
        for dirpath, dirnames, filenames in os.walk(self.root):
            used += len(dirnames)
            for name in filenames:
                size = os.path.getsize(os.path.join(dirpath, name))
                used += max(1, -(-size // BLOCK_SIZE))
        free = max(0, FLASH_BLOCKS - used)
        return (BLOCK_SIZE, BLOCK_SIZE, FLASH_BLOCKS, free, free, 0, 0, 0, 0, 255)

    def open(self, path: str | int, mode: str = "r", *args: Any, **kwargs: Any) -> IO[Any]:
        if isinstance(path, int):
            raise mp_oserror(errno.EINVAL)
        host = self.host_path(path)
        if host.is_dir():
            raise mp_oserror(errno.EISDIR)
        try:
            if "b" in mode:
                return open(host, mode)
            # MicroPython neither translates newlines nor validates UTF-8.
            return open(host, mode, encoding="utf-8", errors="surrogateescape", newline="")
        except OSError as exc:
            raise _translate(exc) from None
        except ValueError:
            raise mp_oserror(errno.EINVAL) from None


def populate_flash(flash: Path, repo: Path) -> list[str]:
    """Lay out ``repo``'s firmware in ``flash`` the way ``make flash`` does.

    The files of ``device/manifest.py``, each at its board path (``device/main.py``
    also as ``/main.py``); host-only tools stay off. Returns the emulated paths written.
    """
    written: list[str] = []
    for rel, remote in manifest.board_files():
        dest = flash / remote
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(repo / rel, dest)
        written.append("/" + remote)
    return written
