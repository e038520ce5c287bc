"""Test frames as a host in a session sends them: the session and STREAM.meas_age filled.

fields = fill("ARM", {"joint_mask": 3}, fw.session)   # {"session": ..., "joint_mask": 3}
"""

from protocol import codec, table


def fill(name, fields, session):
    """``fields`` with ``session`` (and meas_age 0 on a STREAM) where the message has them and
    the caller gave none: a test says which session only when that is what it tests."""
    names = {f.name for f in codec.BY_NAME[name].fields}
    out = dict(fields or {})
    if "session" in names:
        out.setdefault("session", session)
    if "meas_age" in names:
        out.setdefault("meas_age", (0,) * table.N_JOINTS)
    return out
