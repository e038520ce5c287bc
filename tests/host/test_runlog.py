"""The run log keeps whole rows only, also when the disk fails mid-run."""

import csv
import errno
import json

import pytest

from host.errors import UserError
from host.runlog.write import COLUMNS, RunLog


class _FailingAfter:
    """A file whose writes fail (disk full) after ``n`` rows, leaving half a row behind."""

    def __init__(self, fh, n):
        self.fh, self.n = fh, n

    def write(self, text):
        if self.n == 0:
            self.fh.write(text[: len(text) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")
        self.n -= 1
        return self.fh.write(text)


def _row(i):
    return {"t_host_s": i * 0.01, "seq": i, "state": 3}


def test_a_failed_write_keeps_only_whole_rows_and_the_sidecar_says_why(tmp_path):
    log = RunLog.create(tmp_path, "P5", {"target": "P5"})
    for i in range(5):
        log.row(_row(i))
    log.sync()
    log._csv = csv.writer(_FailingAfter(log._fh, 3))
    with pytest.raises(UserError, match=r"cannot write the log .*No space left on device"):
        for i in range(5, 20):
            log.row(_row(i))
    log.finish("error: the disk is full", {})
    log.finish("aborted", {})  # a second finish (the context manager's) changes nothing

    with open(log.csv_path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == COLUMNS
    assert all(len(r) == len(COLUMNS) for r in rows[1:])
    assert [int(r[2]) for r in rows[1:]] == list(range(8))  # every row written whole is kept
    side = json.loads(log.json_path.read_text())
    assert side["exit_reason"] == "error: the disk is full"
    assert side["rows"] == 8


def test_a_finished_log_keeps_its_exit_reason(tmp_path):
    with RunLog.create(tmp_path, "P1", {}) as log:
        log.row(_row(0))
        log.finish("completed", {"frames": 1})
    side = json.loads(log.json_path.read_text())
    assert side["exit_reason"] == "completed" and side["rows"] == 1
    with pytest.raises(UserError, match="closed"):
        log.row(_row(1))


def test_a_failed_final_flush_still_leaves_whole_rows_and_a_sidecar(tmp_path):
    log = RunLog.create(tmp_path, "P2", {})
    for i in range(3):
        log.row(_row(i))
    log.sync()
    real = log._fh

    class _FullDisk:  # the last second's rows reach the buffer, the final flush fails
        def __getattr__(self, name):
            return getattr(real, name)

        def flush(self):
            real.write("9.99,99,")
            real.flush()
            raise OSError(errno.ENOSPC, "No space left on device")

    log.row(_row(3))
    log._fh = _FullDisk()
    log.finish("completed", {})
    with open(log.csv_path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert [int(r[2]) for r in rows[1:]] == [0, 1, 2, 3]  # row 3 reached the OS whole
    side = json.loads(log.json_path.read_text())
    assert side["exit_reason"].startswith("completed; the log's last rows could not be written")
    assert side["rows"] == 4
