"""Write identified models and tuned gains into a rig file, keeping its comments and layout.

    write_rig_values("my-rig.toml", {("plant", "elbow", "num"): [16.1]})

The file is edited with tomlkit (which keeps every comment, blank line and
key order), validated with :func:`host.rig.load_rig` as a whole, and only
then put in place of the old one, atomically (a temporary file in the same
folder, then ``os.replace``): a rig file is never left half-written or invalid.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import tomlkit

from host.errors import UserError
from host.rig import RigError, load_rig


def write_rig_values(path: str | Path, values: dict[tuple[str, ...], Any]) -> None:
    """Set each dotted key (section, sub-section, key) to its value; UserError if invalid."""
    p = Path(path)
    try:
        doc = tomlkit.parse(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UserError(f"{p}: cannot read rig file ({exc.strerror})") from None
    except tomlkit.exceptions.ParseError as exc:
        raise UserError(f"{p}: not valid TOML ({exc})") from None
    for keys, value in values.items():
        table: Any = doc
        for k in keys[:-1]:
            if k not in table:
                raise UserError(f"{p}: has no [{'.'.join(keys[:-1])}] section to write into")
            table = table[k]
        table[keys[-1]] = value
    text = tomlkit.dumps(doc)
    fd, tmp = tempfile.mkstemp(prefix=p.name + ".", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        try:
            load_rig(tmp)
        except RigError as exc:
            why = str(exc).replace(tmp, str(p))
            raise UserError(f"{p} not written, the result would be invalid: {why}") from None
        os.replace(tmp, p)
    except OSError as exc:
        raise UserError(f"{p}: cannot write ({exc.strerror})") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
