"""The emulated chip's flash filesystem: the board's files in a LittleFS2 image.

Flash erase and program are not emulated by rp2040js, so the chip cannot be flashed
with ``mpremote`` at run time: whatever the board should hold is put in the image it
boots with, at flash offset ``0xa0000`` where MicroPython's rp2 port (RPI_PICO) mounts
its 1408 KB filesystem. The layout is ``softwear flash``'s: every file of
``device/manifest.py`` at its board path, ``main.py`` as source, and with ``compiled``
every other module as the ``.mpy`` of ``host/mpy.py``'s mpy-cross command.

    files = manifest_files(compiled=True, build=tmp, extra={"main.py": b"print('hi')\\n"})
    Path("fs.img").write_bytes(build_image(files))
"""

from __future__ import annotations

import subprocess
from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from types import ModuleType
from typing import TYPE_CHECKING

from device import manifest
from host import mpy

if TYPE_CHECKING:  # littlefs-python is imported when an image is made
    from littlefs import LittleFS

REPO = Path(__file__).resolve().parents[2]

# MicroPython rp2 port, boards/RPI_PICO: a 2 MB flash whose last 1408 KB is the filesystem
# (MICROPY_HW_FLASH_STORAGE_BYTES), formatted by rp2's _boot.py / vfs_lfs2 with these
# parameters (extmod/vfs_lfs.c: read 32, prog 256, lookahead 32; the erase block is 4 KB).
FS_OFFSET = 0xA0000
BLOCK_SIZE = 4096
BLOCK_COUNT = 352
PROG_SIZE = 256
READ_SIZE = 32
LOOKAHEAD_SIZE = 32
# littlefs's on-disk format 2.0: readable by every littlefs 2.x, the board's included
# (a newer littlefs writes 2.1 by default, which an older one refuses to mount).
DISK_VERSION = 0x0002_0000


class ImageError(ValueError):
    """A file that cannot go into the image (bad path, no room, mpy-cross failed)."""


def manifest_files(
    compiled: bool,
    build: Path,
    extra: Mapping[str, bytes] | None = None,
    sources: Mapping[str, bytes] | None = None,
    repo: Path = REPO,
) -> dict[str, bytes]:
    """Board path -> contents, as ``softwear flash [--mpy]`` leaves a board.

    ``sources`` replaces a manifest file's source by repo path before it is compiled
    (a test's ``device/board_config.py``); ``extra`` adds or replaces files by board
    path as they are (a test's own ``main.py``). ``build`` holds the ``.mpy`` files.
    """
    sources = dict(sources or {})
    unknown = sorted(set(sources) - set(manifest.FIRMWARE))
    if unknown:
        raise ImageError(f"not files of device/manifest.py: {', '.join(unknown)}")
    files: dict[str, bytes] = {}
    for rel, remote in manifest.board_files():
        src = repo / rel
        if rel in sources:
            src = build / "src" / rel
            src.parent.mkdir(parents=True, exist_ok=True)
            src.write_bytes(sources[rel])
        if compiled and PurePosixPath(remote).name != "main.py":
            out = build / "mpy" / PurePosixPath(rel).with_suffix(".mpy")
            try:
                mpy.compile_mpy(src, out, remote)
            except subprocess.CalledProcessError as exc:
                last = (exc.stderr or "").strip().splitlines()[-1:] or ["no output"]
                raise ImageError(f"mpy-cross could not compile {rel}: {last[0]}") from None
            files[str(PurePosixPath(remote).with_suffix(".mpy"))] = out.read_bytes()
        else:
            files[remote] = src.read_bytes()
    files.update(extra or {})
    return files


def _littlefs() -> ModuleType:
    try:
        import littlefs
    except ImportError:
        raise ImageError(
            "the chip's filesystem image needs littlefs-python: pip install littlefs-python "
            "(or make setup)"
        ) from None
    return littlefs


def _filesystem(image: bytes | None = None) -> LittleFS:
    """A LittleFS with the board's geometry: a fresh one, or ``image`` mounted."""
    littlefs = _littlefs()
    context = littlefs.UserContext(BLOCK_SIZE * BLOCK_COUNT)
    if image is not None:
        context.buffer[:] = image
    return littlefs.LittleFS(
        context,
        block_size=BLOCK_SIZE,
        block_count=BLOCK_COUNT,
        prog_size=PROG_SIZE,
        read_size=READ_SIZE,
        lookahead_size=LOOKAHEAD_SIZE,
        disk_version=DISK_VERSION,
    )


def build_image(files: Mapping[str, bytes]) -> bytes:
    """A LittleFS2 image (1408 KB) holding ``files`` (board path -> contents), folders made."""
    fs = _filesystem()
    for path in sorted(files):
        parts = PurePosixPath(path).parts
        if not parts or PurePosixPath(path).is_absolute() or ".." in parts:
            raise ImageError(f"{path!r}: a board path is relative, without '..'")
        for depth in range(1, len(parts)):
            folder = "/".join(parts[:depth])
            if not _exists(fs, folder):
                fs.mkdir(folder)
        try:
            with fs.open(path, "wb") as fh:
                fh.write(files[path])
        except _littlefs().errors.LittleFSError as exc:  # no space, name too long
            raise ImageError(f"{path}: cannot be written to the image ({exc})") from None
    return bytes(fs.context.buffer)


def read_image(image: bytes) -> dict[str, bytes]:
    """Board path -> contents of every file in an image (the inverse of :func:`build_image`)."""
    if len(image) != BLOCK_SIZE * BLOCK_COUNT:
        raise ImageError(f"an image is {BLOCK_SIZE * BLOCK_COUNT} bytes, not {len(image)}")
    fs = _filesystem(image)
    files: dict[str, bytes] = {}
    for root, _dirs, names in fs.walk("/"):
        for name in names:
            path = f"{root.rstrip('/')}/{name}".lstrip("/")
            with fs.open(path, "rb") as fh:
                files[path] = fh.read()
    return files


def _exists(fs: LittleFS, path: str) -> bool:
    try:
        fs.stat(path)
    except _littlefs().errors.LittleFSError:
        return False
    return True
