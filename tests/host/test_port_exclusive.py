"""Who holds a port, said in one clean line; and a port opened exclusive at the tty level.

``port_holder`` reads a fake /proc tree (its ``proc`` argument): /proc/locks
for pyserial's flock, else the processes' open files, and the holder's
NUL-separated cmdline. ``open_serial`` on a pseudo-terminal must leave the
tty exclusive (TIOCEXCL): Linux reports the flag with TIOCGEXCL, and a
process of another user is refused (EBUSY). Root is never refused, so that
process is forked and made ``nobody`` when the tests run as root.
"""

from __future__ import annotations

import errno
import fcntl
import os
import struct
import sys
from pathlib import Path

import pytest
import serial

from host.errors import UserError
from host.link.framing import open_serial
from host.link.transport import exclusive_tty, port_holder

pytestmark = pytest.mark.realtime  # a real pseudo-terminal: tests/conftest.py

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux tty ioctls")
_TIOCGEXCL = 0x80045440  # Linux: _IOR('T', 0x40, int), the tty's exclusive flag
_NOBODY = 65534

_CMDLINE = b"python3\0-m\0host\0run\0--port\0/dev/ttyACM0\0"
_SHOWN = "python3 -m host run --port /dev/ttyACM0"


def _fake_proc(tmp_path: Path, pid: int, cmdline: bytes) -> tuple[Path, Path]:
    port = tmp_path / "ttyFAKE0"
    port.write_text("")
    proc = tmp_path / "proc"
    (proc / str(pid)).mkdir(parents=True)
    (proc / str(pid) / "cmdline").write_bytes(cmdline)
    return proc, port


def test_the_holder_of_a_flock_is_named_by_its_cmdline_without_nul_bytes(tmp_path):
    proc, port = _fake_proc(tmp_path, 4242, _CMDLINE)
    st = os.stat(port)
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    (proc / "locks").write_text(
        f"1: POSIX  ADVISORY  WRITE 999 00:00:1 0 EOF\n2: FLOCK  ADVISORY  WRITE 4242 {dev} 0 EOF\n"
    )
    held = port_holder(str(port), proc=proc)
    assert held == f"PID 4242 ({_SHOWN})"
    assert "\0" not in held


def test_a_holder_found_by_its_open_files_is_one_printable_line(tmp_path):
    proc, port = _fake_proc(tmp_path, 4243, b"picocom\x00-b\x00115200\x00my\nport\x1b[2J\x00")
    (proc / "4243" / "fd").mkdir()
    (proc / "4243" / "fd" / "3").symlink_to(port)
    (proc / "locks").write_text("")
    held = port_holder(str(port), proc=proc)
    assert held == "PID 4243 (picocom -b 115200 my port [2J)"
    assert held.isprintable()


@pytest.fixture
def pty():
    master, slave = os.openpty()
    try:
        yield slave, os.ttyname(slave)
    finally:
        os.close(master)
        os.close(slave)


def _exclusive(fd: int) -> int:
    return struct.unpack("i", fcntl.ioctl(fd, _TIOCGEXCL, b"\0" * 4))[0]


def _open_as_another_user(path: str) -> int:
    """The errno of an open(2) of ``path`` by a process that is not root (0: it opened)."""
    if os.geteuid() != 0:
        try:
            os.close(os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK))
        except OSError as exc:
            return exc.errno or -1
        return 0
    pid = os.fork()
    if pid == 0:  # the child: only os calls, then out
        code = 0
        try:
            os.setgid(_NOBODY)
            os.setuid(_NOBODY)
            os.close(os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK))
        except OSError as exc:
            code = exc.errno or 255
        finally:
            os._exit(code)
    _pid, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


@linux_only
def test_open_serial_makes_the_tty_exclusive(pty):
    slave, path = pty
    assert _exclusive(slave) == 0
    ser = open_serial(path)
    try:
        assert _exclusive(slave) == 1
    finally:
        ser.close()
    assert _exclusive(slave) == 0  # given back at close: the pty's other side stays open


@linux_only
def test_another_user_cannot_open_a_port_the_host_holds(pty):
    slave, path = pty
    os.chmod(path, 0o666)  # anyone could, but for TIOCEXCL
    assert _open_as_another_user(path) == 0
    ser = open_serial(path)
    try:
        assert _open_as_another_user(path) == errno.EBUSY
    finally:
        ser.close()
    assert _open_as_another_user(path) == 0  # free again once the host closes it


def test_a_port_with_no_tty_under_it_is_left_as_it_is(tmp_path):
    ser = open_serial("loop://")
    try:
        assert exclusive_tty(ser) is False
        ser.write(b"x")
        assert ser.read(1) == b"x"
    finally:
        ser.close()

    class _OnAFile:  # a port object over a plain file: no terminal to make exclusive
        def __init__(self, fd):
            self.fd = fd

        def fileno(self):
            return self.fd

    with open(tmp_path / "f", "wb") as fh:
        assert exclusive_tty(_OnAFile(fh.fileno())) is False
    closed = serial.Serial()  # not open: fileno() raises
    assert exclusive_tty(closed) is False


def test_a_tty_refused_as_busy_is_reported_in_use(monkeypatch):
    def busy(port, **kwargs):
        raise serial.SerialException(
            errno.EBUSY, f"could not open port {port}: [Errno 16] Device or resource busy"
        )

    monkeypatch.setattr(serial, "serial_for_url", busy)
    with pytest.raises(UserError, match=r"the port /dev/ttyFAKE9 is in use"):
        open_serial("/dev/ttyFAKE9")
