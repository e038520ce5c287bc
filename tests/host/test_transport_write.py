"""SerialTransport.write: every byte, or a timeout only when the port took nothing while
this process waited (pyserial's wall-clock timeout calls a stopped host's write a timeout)."""

from __future__ import annotations

import os
import time
import tty

import pytest
import serial

from host.link.transport import SerialTransport

pytestmark = pytest.mark.realtime  # real pseudo-terminals and sleeps: tests/conftest.py


@pytest.fixture
def pty_port():
    master, slave = os.openpty()
    tty.setraw(slave)
    ser = serial.Serial(os.ttyname(slave), timeout=0.02, write_timeout=0.2)
    yield master, ser
    ser.close()
    os.close(master)
    os.close(slave)


def test_a_write_arrives_whole(pty_port):
    master, ser = pty_port
    SerialTransport(ser).write(b"\x05\x01\x02\x03\x04\x00" * 10)
    time.sleep(0.05)
    assert os.read(master, 4096) == b"\x05\x01\x02\x03\x04\x00" * 10


def test_a_port_that_takes_nothing_times_out_after_the_write_timeout(pty_port):
    _master, ser = pty_port
    t = time.monotonic()
    with pytest.raises(serial.SerialTimeoutException):
        SerialTransport(ser).write(b"\x11" * 1_000_000)  # nobody reads the other end
    assert time.monotonic() - t < 5.0


def test_a_write_that_went_through_is_no_timeout_however_late_the_check(pty_port, monkeypatch):
    # as if this process had been stopped right after the bytes went out: the wall clock
    # says the timeout passed, the port says it took everything
    master, ser = pty_port
    real = os.write

    def slow_write(fd, data):
        n = real(fd, data)
        time.sleep(0.3)  # longer than the 0.2 s write timeout
        return n

    monkeypatch.setattr(os, "write", slow_write)
    SerialTransport(ser).write(b"\x02\x01\x00")
    monkeypatch.setattr(os, "write", real)
    assert os.read(master, 16) == b"\x02\x01\x00"
    with pytest.raises(serial.SerialTimeoutException):
        monkeypatch.setattr(os, "write", slow_write)
        ser.write(b"\x02\x01\x00")  # pyserial's own write calls this a timeout
