"""A full disk mid-run: the log keeps every row written before the failed one, and says so.

The disk is made full two ways: a file whose writes take only the bytes that
fit and then fail with ENOSPC (what write(2) does on a full file system), and,
in a child process, a real file-size limit (RLIMIT_FSIZE: the kernel refuses
the write with EFBIG). Either way the file is read back with the project's own
reader and must hold exactly the rows the error message says it keeps, no
partial row, and every row whose ``row()`` call returned.
"""

from __future__ import annotations

import builtins
import errno
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from host.errors import UserError
from host.runlog import write as runlog
from host.runlog.read import read_run
from host.runlog.write import RunLog

REPO = Path(__file__).resolve().parents[2]
_KEPT = re.compile(r"it keeps its first (\d+) rows?, (\d+) rows? not written")


class _FullDisk(io.FileIO):
    """A file on a disk with ``room`` bytes left: a write takes what fits, then ENOSPC."""

    room = 0

    def write(self, b):  # type: ignore[override]
        if self.room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        data = bytes(b)[: self.room]
        n = super().write(data)
        self.room -= n
        return n


def _full_disk(monkeypatch) -> list[io.TextIOWrapper]:
    """``telemetry.csv`` opens on a :class:`_FullDisk` (its ``room`` set after the header)."""

    def fake_open(path, mode="r", *args, **kwargs):
        if Path(path).name != "telemetry.csv":
            return builtins.open(path, mode, *args, **kwargs)
        raw = _FullDisk(path, "w")
        raw.room = 10_000  # the header fits; the room left is set once it is written
        fh = io.TextIOWrapper(
            io.BufferedWriter(raw), encoding=kwargs["encoding"], newline=kwargs["newline"]
        )
        fh._disk = raw  # type: ignore[attr-defined]  # (the test's handle on the fake disk)
        opened.append(fh)
        return fh

    opened: list[io.TextIOWrapper] = []
    monkeypatch.setattr(runlog, "open", fake_open, raising=False)
    return opened


def _row(i: int) -> dict[str, object]:
    return {"t_host_s": i * 0.01, "seq": i, "setpoint_s_rad": 0.1, "setpoint_e_rad": 0.2}


@pytest.mark.parametrize("room", [1, 60, 1000, 2345])
def test_a_full_disk_keeps_every_row_written_before_it_and_counts_the_lost(
    tmp_path, monkeypatch, room
):
    opened = _full_disk(monkeypatch)
    log = RunLog.at(tmp_path / "run", {"target": "P5"})
    opened[0]._disk.room = room
    written = []  # seqs whose row() returned: the run loop sent their STREAMs
    with pytest.raises(UserError) as err:
        for i in range(10_000):
            log.row(_row(i))
            written.append(i)
            if i == 2:
                log.sync()  # a sync early on: what follows it must not be lost either
    message = str(err.value)
    log.finish("error: " + message, {})

    text = log.csv_path.read_bytes()
    assert text.endswith(b"\n")  # no partial row
    if written:
        rec = read_run(log.folder)
        assert rec.cut_rows == 0
        assert rec.column("seq").astype(int).tolist() == written
        assert rec.meta["rows"] == len(written)
    else:
        assert text.count(b"\n") == 1  # the header alone
    assert "No space left on device" in message
    kept, lost = map(int, _KEPT.search(message).groups())
    assert kept == len(written) and lost == 1  # only the row being written is lost


def test_a_full_disk_at_a_row_boundary_keeps_every_whole_row(tmp_path, monkeypatch):
    opened = _full_disk(monkeypatch)
    log = RunLog.at(tmp_path / "run", {})
    line = len(",".join(runlog._fmt(_row(0).get(c)) for c in runlog.COLUMNS)) + 2  # \r\n
    opened[0]._disk.room = 4 * line  # exactly four rows of this length fit
    with pytest.raises(UserError, match=r"keeps its first 4 rows, 1 row not written"):
        for _ in range(100):
            log.row(_row(0))
    log.finish("error", {})
    assert len(read_run(log.folder)) == 4


_CHILD = """
import json, os, resource, sys
from pathlib import Path
from host.errors import UserError
from host.runlog.write import RunLog

log = RunLog.at(Path(sys.argv[1]), {"target": "P5"})
limit = os.path.getsize(log.csv_path) + int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
written, message = [], None
try:
    for i in range(100000):
        log.row({"t_host_s": i * 0.01, "seq": i, "setpoint_s_rad": 0.1, "setpoint_e_rad": 0.2})
        written.append(i)
except UserError as exc:
    message = str(exc)
log.finish("error: " + str(message), {})
print(json.dumps({"written": written, "message": message}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE as on Linux")
def test_a_file_size_limit_in_a_real_process_keeps_every_returned_row(tmp_path):
    folder = tmp_path / "run"
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(folder), "3001"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    res = json.loads(out.stdout)
    assert "File too large" in res["message"]
    kept, lost = map(int, _KEPT.search(res["message"]).groups())
    rec = read_run(folder)
    assert rec.cut_rows == 0 and (folder / "telemetry.csv").read_bytes().endswith(b"\n")
    assert len(rec) == kept == len(res["written"]) > 10 and lost == 1
    assert rec.column("seq").astype(int).tolist() == res["written"]
    assert rec.meta["rows"] == kept
