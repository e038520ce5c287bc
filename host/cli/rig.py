"""Rig files: ``rig-keys`` lists every key, ``rig-init`` starts a lab's own file from the paper's.

softwear rig-keys > rig-keys.md     # a Markdown table: section, key, unit, range, meaning
softwear rig-init my-rig.toml       # a copy of the paper's rig, comments and all, to edit
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from host.errors import UserError
from host.rig import DEFAULT_RIG, KeySpec, rig_keys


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


def cmd_rig_init(args: argparse.Namespace) -> int:
    out = Path(args.file)
    if out.exists() and not args.force:
        raise UserError(f"{out} exists: choose another name, or --force to overwrite it")
    if not out.parent.is_dir():
        raise UserError(f"{out.parent}: no such folder")
    # Written aside and renamed, so a failed write leaves no half a rig file.
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    try:
        tmp.write_bytes(DEFAULT_RIG.read_bytes())
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UserError(f"{out}: cannot write ({exc.strerror})") from None
    print(f"wrote {out}: the paper's rig; edit it, then pass --rig {out}")
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("rig-keys", help="every rig-file key with its unit, range and meaning")
    p.set_defaults(func=cmd_rig_keys)
    p = sub.add_parser("rig-init", help="write a copy of the paper's rig file to edit")
    p.add_argument("file", metavar="FILE.toml", help="the new rig file")
    p.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    p.set_defaults(func=cmd_rig_init)
