"""The per-reset interpreter: modules, builtins, ``__main__``; imports as MicroPython's.

A name is searched as ``py/builtinimport.c`` does: a folder (package), then ``X.py``,
then ``X.mpy``, which runs only as the source it is proven built from
(:mod:`host.emulator.mpy`).
"""

from __future__ import annotations

import builtins
import importlib
import types
from collections.abc import Mapping, Sequence
from typing import Any, Literal

from host.emulator import stubs
from host.emulator.mpy import mpy_source
from host.emulator.services import BoardServices


def _pointer(fmt: Literal["B", "H", "i"]) -> Any:
    def cast(obj: Any) -> memoryview:
        return memoryview(obj).cast("B").cast(fmt)

    return cast


class _Namespace:
    """Everything that lives for one soft-reset lifetime: modules, builtins, ``__main__``."""

    def __init__(self, board: BoardServices) -> None:
        self.board = board
        self.modules: dict[str, Any] = {}
        self.standins = stubs.make_modules(board, self.modules)
        self.sys = self.standins["sys"]
        bi = dict(builtins.__dict__)
        for name in ("exit", "quit", "copyright", "credits", "license", "breakpoint"):
            bi.pop(name, None)
        bi.update(
            print=self._print,
            input=self._input,
            open=board.vfs.open,
            __import__=self._import,
            help=self._help,
            _repl_display=self._display,
            # viper's pointer casts (``@micropython.viper`` runs as Python here): the
            # buffer's bytes seen as 8- and 16-bit unsigned or 32-bit signed words, as on the chip
            ptr8=_pointer("B"),
            ptr16=_pointer("H"),
            ptr32=_pointer("i"),  # a word load is a signed int in viper
        )
        self.builtins = bi
        main = types.ModuleType("__main__")
        main.__builtins__ = bi  # type: ignore[attr-defined]
        self.main: dict[str, Any] = main.__dict__
        self.modules["__main__"] = main

    # builtins ----------------------------------------------------------
    def _print(self, *args: Any, sep: str | None = " ", end: str | None = "\n", file: Any = None):
        text = (" " if sep is None else sep).join(str(a) for a in args) + (
            "\n" if end is None else end
        )
        (file or self.sys.stdout).write(text)

    def _input(self, prompt: str = "") -> str:
        out = self.sys.stdout
        out.write(prompt)
        line = bytearray()
        stdin = self.board.stdin
        while True:
            c = stdin.read_byte()
            if c == 0x0D:
                out.write("\n")
                return line.decode("utf-8", "surrogateescape")
            if c in (0x08, 0x7F):
                if line:
                    del line[-1]
                    self.board.console_write(b"\x08\x1b[K")
                continue
            if c == 0x0A:
                continue
            line.append(c)
            self.board.console_write(bytes([c]))

    def _help(self, obj: Any = None) -> None:
        if obj is None:
            self.sys.stdout.write(
                "Welcome to MicroPython on the emulated RP2040!\n\n"
                "Control commands:\n  CTRL-A -- on a blank line, enter raw REPL mode\n"
                "  CTRL-B -- on a blank line, enter normal REPL mode\n"
                "  CTRL-C -- interrupt a running program\n"
                "  CTRL-D -- on a blank line, do a soft reset of the board\n"
                "  CTRL-E -- on a blank line, enter paste mode\n"
            )
        else:
            self.sys.stdout.write("object %r is of type %s\n" % (obj, type(obj).__name__))

    def _display(self, value: Any) -> None:
        if value is not None:
            self.sys.stdout.write(repr(value) + "\n")

    # imports -----------------------------------------------------------
    def _import(
        self,
        name: str,
        globals: Mapping[str, Any] | None = None,
        locals: Any = None,
        fromlist: Sequence[str] | None = (),
        level: int = 0,
    ) -> Any:
        if level > 0:
            g = globals or {}
            package = g.get("__package__") or ""
            if not package:
                modname = g.get("__name__", "")
                package = modname if "__path__" in g else modname.rpartition(".")[0]
            base = package.split(".")
            if level > 1:
                base = base[: -(level - 1)]
            if not base or not base[0]:
                raise ImportError("can't perform relative import")
            fullname = ".".join(base + ([name] if name else []))
        else:
            fullname = name
        module = self._import_full(fullname)
        if fromlist:
            for item in fromlist:
                if item != "*" and not hasattr(module, item) and hasattr(module, "__path__"):
                    try:
                        self._import_full(fullname + "." + item)
                    except ImportError:
                        pass  # the from-import itself reports the missing name
            return module
        if level > 0:
            return module
        return self.modules[fullname.partition(".")[0]]

    def _import_full(self, fullname: str) -> Any:
        parts = fullname.split(".")
        module = None
        for i in range(len(parts)):
            sub = ".".join(parts[: i + 1])
            if sub in self.modules:
                module = self.modules[sub]
                continue
            module = self._load(sub, module)
            if i > 0:
                setattr(self.modules[".".join(parts[:i])], parts[i], module)
        return module

    def _load(self, fullname: str, parent: Any) -> Any:
        if parent is None:
            if fullname in self.standins:
                self.modules[fullname] = self.standins[fullname]
                return self.standins[fullname]
            if fullname in stubs.PASS_THROUGH:
                mod = importlib.import_module(fullname)
                self.modules[fullname] = mod
                return mod
            search = [self._path_dir(p) for p in self.sys.path]
        else:
            search = list(getattr(parent, "__path__", []))
            if not search:
                raise ImportError("no module named '%s'" % fullname)
        leaf = fullname.rpartition(".")[2]
        vfs = self.board.vfs
        for directory in search:
            if directory is None:
                continue
            base = directory.rstrip("/") + "/" + leaf if directory else leaf
            host = vfs.host_path(base)
            if host.is_dir():
                return self._exec_module(fullname, base, package=True)
            # as py/builtinimport.c's stat_file_py_or_mpy: X.py first, then X.mpy
            for ext in (".py", ".mpy"):
                if vfs.host_path(base + ext).is_file():
                    return self._exec_module(fullname, base + ext, package=False)
        raise ImportError("no module named '%s'" % fullname)

    def _path_dir(self, entry: str) -> str | None:
        if entry == ".frozen":
            return None
        return entry  # "" = the current directory, as on the board

    def _exec_module(self, fullname: str, path: str, package: bool) -> Any:
        vfs = self.board.vfs
        mod = types.ModuleType(fullname)
        mod.__builtins__ = self.builtins  # type: ignore[attr-defined]
        if package:
            mod.__path__ = [path]  # type: ignore[attr-defined]
            mod.__package__ = fullname
            inits = (path + "/__init__.py", path + "/__init__.mpy")
            source_path = next((i for i in inits if vfs.host_path(i).is_file()), None)
        else:
            mod.__package__ = fullname.rpartition(".")[0]
            source_path = path
        self.modules[fullname] = mod
        if source_path is None:
            return mod
        display = source_path.lstrip("/") if not path.startswith("/") else source_path
        mod.__file__ = display
        try:
            source = vfs.host_path(source_path).read_bytes()
            if source_path.endswith(".mpy"):
                # its source, once proven to be what the .mpy was built from
                source, display = mpy_source(source_path, source)
            code = self.board.compile(source, display, "exec")
            exec(code, mod.__dict__)
        except BaseException:
            self.modules.pop(fullname, None)
            raise
        return mod
