"""The README's commands are the ones the program takes: every command and option it names.

Rows of the Commands table name a command and its options; code lines starting with
``softwear`` are parsed whole by the real parser (nothing runs).
"""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from host.cli import build_parser

README = (Path(__file__).resolve().parents[2] / "README.md").read_text()


def _subparsers(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    return {}


def _options(p: argparse.ArgumentParser) -> set[str]:
    return {s for a in p._actions for s in a.option_strings}


def _table_rows() -> list[str]:
    section = README.split("## Commands", 1)[1].split("\n## ", 1)[0]
    return [
        m.group(1) for m in re.finditer(r"^\| `([^`]+)` \|", section, re.MULTILINE) if m.group(1)
    ]


def _code_lines() -> list[str]:
    lines = []
    for block in re.findall(r"```\n(.*?)```", README, re.DOTALL):
        for line in block.splitlines():
            line = line.split("  #", 1)[0].strip()
            if line.startswith("softwear "):
                lines.append(line)
    return lines


def test_the_readme_has_commands_to_check() -> None:
    assert len(_table_rows()) >= 20 and len(_code_lines()) >= 4


@pytest.mark.parametrize("row", _table_rows())
def test_every_command_and_option_in_the_table_exists(row: str) -> None:
    parser = build_parser()
    words = row.split()
    p = parser
    for w in words:  # the command, and a nested one (sysid record)
        sub = _subparsers(p)
        if w in sub:
            p = sub[w]
        elif not sub or p is not parser:
            break
        else:
            pytest.fail(f"README names the command {w!r}, which the program lacks")
    missing = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", row)) - _options(p)
    assert not missing, f"{row!r}: options the program lacks: {sorted(missing)}"


@pytest.mark.parametrize("line", _code_lines())
def test_every_example_line_parses(line: str) -> None:
    argv = shlex.split(line)[1:]
    args, extra = build_parser().parse_known_args(argv)
    assert extra == [] and getattr(args, "func", None) is not None, line
