"""``python -m host rig-keys``: every key a rig file holds, from the declarations in ``host.rig``.

python -m host rig-keys > rig-keys.md     # a Markdown table: section, key, unit, range, meaning
"""

from __future__ import annotations

import argparse
from typing import Any

from host.rig import KeySpec, rig_keys


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _allowed(spec: KeySpec) -> str:
    if spec.choices is not None:
        return ", ".join(f"`{c}`" for c in spec.choices)
    text = "text" if spec.kind is str else ""
    if spec.lo is not None and spec.hi is not None:
        text = f"{_num(spec.lo)} to {_num(spec.hi)}"
    if spec.items is not None:
        text = f"{spec.items[0]} to {spec.items[1]} items, each {text}"
    return text


def key_table() -> list[str]:
    """The Markdown reference table of the rig keys, one row per key."""
    rows = ["| section | key | unit | allowed | meaning |", "|---|---|---|---|---|"]
    for section, spec in rig_keys():
        rows.append(f"| {section} | {spec.name} | {spec.unit} | {_allowed(spec)} | {spec.doc} |")
    return rows


def cmd_rig_keys(args: argparse.Namespace) -> int:
    print("\n".join(key_table()))
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("rig-keys", help="every rig-file key with its unit, range and meaning")
    p.set_defaults(func=cmd_rig_keys)
