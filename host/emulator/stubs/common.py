"""What the stand-in modules share: module building, argument checks, the port's constants."""

from __future__ import annotations

import types
from typing import Any

# CPython modules MicroPython also has, close enough to pass straight through.
PASS_THROUGH = (
    "struct",
    "array",
    "math",
    "cmath",
    "binascii",
    "random",
    "errno",
    "hashlib",
    "json",
    "collections",
    "re",
    "io",
    "heapq",
)

POLLIN = 0x0001
POLLOUT = 0x0004
POLLERR = 0x0008
POLLHUP = 0x0010

_STREAM_POLL = 3  # MP_STREAM_POLL: the ioctl a Python-level stream answers for poll()


def _module(name: str, doc: str, **attrs: Any) -> types.ModuleType:
    mod = types.ModuleType(name, doc)
    for key, value in attrs.items():
        setattr(mod, key, value)
    return mod


def _int_arg(value: Any, what: str) -> int:
    # MicroPython's ticks functions take small ints only; a float here is the
    # "tick count stored in a float" bug the design forbids, so refuse it.
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError("%s: can't convert %s to int" % (what, type(value).__name__))
    return value
