"""Which test modules run against the wall clock, read from their source.

A module that sleeps, starts the emulated board in real time, opens a real pseudo-
terminal or serial port, starts a process or signals one runs against the wall clock,
and must say so with ``pytest.mark.realtime`` (``pytestmark`` or a test's decorator):
``make test`` runs those apart, two at a time (tests/conftest.py).
``tests/system/test_realtime_marks.py`` fails on one that does not. A match whose line, or
the line above it, says ``not realtime:`` and why is not counted.
"""

from __future__ import annotations

import re
from pathlib import Path

# what makes a test depend on the wall clock, by the call that does it
WALL_CLOCK = {
    "sleeps": re.compile(r"\b(?:time|asyncio)\.sleep\(|(?<![\w.])sleep\("),
    "starts the emulated board": re.compile(r"\bstart_emulator\(|engine\s*=\s*[\"']emulator[\"']"),
    "opens a real terminal or port": re.compile(r"\b(?:os|pty)\.openpty\(|\bserial\.Serial\("),
    "starts or signals a process": re.compile(r"\bPopen\(|\.send_signal\(|\bos\.kill\("),
}
MARK = re.compile(r"\bpytest\.mark\.realtime\b")


def unmarked(paths: list[Path]) -> list[str]:
    """One line per module that runs against the wall clock without the mark: why."""
    found = []
    for path in sorted(paths):
        text = path.read_text()
        if MARK.search(text):
            continue
        lines = text.splitlines()
        for why, pattern in WALL_CLOCK.items():
            hits = []
            for m in pattern.finditer(text):
                n = text.count("\n", 0, m.start())  # 0-based line of the match
                near = lines[n] + (lines[n - 1] if n else "")
                if "not realtime:" not in near:
                    hits.append((n + 1, m.group(0)))
            if hits:
                line, call = hits[0]
                found.append(f"{path.name}:{line} {why} ({call}) but is not marked realtime")
                break
    return found
