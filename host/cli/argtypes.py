"""Bounded numbers for command-line options: a bad value is one argparse line, not a traceback."""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path

from host.errors import UserError

MAX_SECONDS = 3600.0  # settle/hold times: an hour is far beyond any session with a child
MAX_RATE_HZ = 10_000.0  # sample rates of files written from a trajectory or recording


def number(lo: float, hi: float, *, lo_open: bool = False, what: str = "a number") -> Callable:
    """An argparse ``type`` accepting finite floats in [lo, hi] ((lo, hi] with ``lo_open``)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {what}") from None
        ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
        if not ok:
            low = f"above {lo:g}" if lo_open else f"at least {lo:g}"
            raise argparse.ArgumentTypeError(f"{text!r}: expected {what} {low} and at most {hi:g}")
        return v

    return parse


def integer(lo: int, hi: int) -> Callable:
    """An argparse ``type`` accepting integers in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {lo} to {hi}")
        return v

    return parse


seconds = number(0.0, MAX_SECONDS, what="seconds")
rate_hz = number(0.0, MAX_RATE_HZ, lo_open=True, what="a rate in Hz")
positive = number(0.0, 1e9, lo_open=True, what="a positive number")


def check_output(
    path: str | Path | None,
    option: str,
    image: bool = False,
    suffix: str | tuple[str, ...] | None = None,
) -> None:
    """Refuse an output file that cannot be written, before doing the work it would hold.

    ``image``: its extension must be one matplotlib writes; ``suffix``: exactly that one
    (or one of those). No path (an option not given) passes.
    """
    if path is None or path == "":
        return
    p = Path(path)
    parent = p.expanduser().resolve().parent
    if p.is_dir():
        raise UserError(f"{option} {p}: is a folder; give a file name")
    allowed = (suffix,) if isinstance(suffix, str) else suffix
    if allowed is not None and p.suffix.lower() not in allowed:
        raise UserError(f"{option} {p}: expected a file name ending in {' or '.join(allowed)}")
    if not parent.is_dir():
        raise UserError(f"{option} {p}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise UserError(f"{option} {p}: the folder {parent} is not writable")
    if image:
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        ext = p.suffix.lower().lstrip(".")
        kinds = FigureCanvasAgg.get_supported_filetypes()
        if ext not in kinds:
            raise UserError(
                f"{option} {p}: unknown image type {ext!r} (use one of {', '.join(sorted(kinds))})"
            )
