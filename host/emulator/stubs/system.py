"""``sys``, ``os`` (and its VFS) and ``gc``, as the rp2 port has them."""

from __future__ import annotations

import errno
import gc as _cpython_gc
import os as _cpython_os
import types
from typing import Any

from host.emulator.repl import format_exception
from host.emulator.rp2 import (
    MACHINE_NAME,
    MP_BUILD,
    MP_VERSION,
    MP_VERSION_STR,
    SYS_MPY,
)
from host.emulator.services import BoardServices
from host.emulator.stubs.common import _module
from host.emulator.stubs.console import StdinText, StdoutText
from host.emulator.vfs import mp_oserror


def print_exception_to(board: BoardServices, exc: BaseException, file: Any = None) -> None:
    text = format_exception(exc, board.is_emulated_file)
    if file is None:
        board.stdout_text(text)
    else:
        file.write(text)


def _sys(board: BoardServices, modules: dict[str, Any]) -> types.ModuleType:
    stdout = StdoutText(board)
    stdin = StdinText(board)
    impl = types.SimpleNamespace(
        name="micropython", version=MP_VERSION, _machine=MACHINE_NAME, _mpy=SYS_MPY
    )

    def exit(code: Any = None) -> None:
        raise SystemExit(code) if code is not None else SystemExit

    def print_exception(exc: BaseException, file: Any = None) -> None:
        print_exception_to(board, exc, file)

    return _module(
        "sys",
        "MicroPython sys module (emulated)",
        argv=[],
        byteorder="little",
        exit=exit,
        implementation=impl,
        maxsize=2**31 - 1,
        modules=modules,
        path=["", ".frozen", "/lib"],
        platform="rp2",
        print_exception=print_exception,
        stdin=stdin,
        stdout=stdout,
        stderr=stdout,
        version="3.4.0; MicroPython " + MP_BUILD,
        version_info=(3, 4, 0),
        atexit=lambda f: f,
    )


def _os(board: BoardServices) -> types.ModuleType:
    fs = board.vfs
    uname = _Uname(("rp2", "rp2", MP_VERSION_STR, MP_BUILD + " (emulated)", MACHINE_NAME))
    return _module(
        "os",
        "MicroPython os module over the emulated flash",
        sep="/",
        listdir=fs.listdir,
        ilistdir=fs.ilistdir,
        stat=fs.stat,
        mkdir=fs.mkdir,
        remove=fs.remove,
        rmdir=fs.rmdir,
        rename=fs.rename,
        getcwd=fs.getcwd,
        chdir=fs.chdir,
        statvfs=fs.statvfs,
        uname=lambda: uname,
        urandom=_cpython_os.urandom,
        sync=lambda: None,
        dupterm=lambda stream=None, index=0: None,
    )


class VfsLfs2:
    """The flash filesystem object ``vfs.mount()`` lists."""

    def __repr__(self) -> str:
        return "<VfsLfs2>"


def _vfs(board: BoardServices) -> types.ModuleType:
    flash = VfsLfs2()

    def mount(fs: Any = None, mount_point: str | None = None, **kw: Any) -> Any:
        if fs is None:
            return [(flash, "/")]
        raise mp_oserror(errno.EPERM)

    def umount(mount_point: Any) -> None:
        raise mp_oserror(errno.EINVAL)

    return _module(
        "vfs", "MicroPython vfs module (emulated)", mount=mount, umount=umount, VfsLfs2=VfsLfs2
    )


class _Uname(tuple[str, str, str, str, str]):
    _fields = ("sysname", "nodename", "release", "version", "machine")

    def __getattr__(self, name: str) -> str:
        try:
            return self[self._fields.index(name)]
        except ValueError:
            raise AttributeError(name) from None

    def __repr__(self) -> str:
        return "(%s)" % ", ".join("%s=%r" % (k, v) for k, v in zip(self._fields, self, strict=True))


def _gc(board: BoardServices) -> types.ModuleType:
    state = {"enabled": True}

    def collect() -> None:
        # A young-generation pass: as cheap as MicroPython's collect is on the board.
        _cpython_gc.collect(0)

    return _module(
        "gc",
        "MicroPython gc module (emulated)",
        collect=collect,
        mem_free=board.gc_mem_free,
        mem_alloc=lambda: board.HEAP_BYTES - board.gc_mem_free(),
        enable=lambda: state.update(enabled=True),
        disable=lambda: state.update(enabled=False),
        isenabled=lambda: state["enabled"],
        threshold=lambda amount=None: -1 if amount is None else None,
    )
