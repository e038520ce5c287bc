"""What the line held before a board (re)started is not a bad frame, on either side.

A board restarted from the REPL or by a reset sees the rest of whatever frame was
cut, and the host sees the REPL's or boot's text: neither is line trouble. The first
frame after the restart must arrive whole (the board sends a delimiter at boot).
"""

from __future__ import annotations

import time

import pytest

from host.emulator import start_emulator
from host.link.framing import Link
from host.link.session import Session
from host.rig import load_rig
from protocol import codec
from tests.support.firmware_harness import Bench

pytestmark = pytest.mark.realtime  # against the wall clock: tests/conftest.py


def _errors(frames: list) -> list:
    return [f for f in frames if isinstance(f, codec.Frame) and f.msg == "ERROR"]


def test_board_drops_the_fragment_before_its_first_delimiter_uncounted() -> None:
    b = Bench(synced=False)
    hello = codec.encode_frame(
        "HELLO", 1, 0, {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
    )
    b.feed(hello[3:])  # the tail of a frame the reset cut, then its 0x00
    assert b.fw.rx_bad == 0 and _errors(b.frames()) == []
    b.feed(b"\x05\x01\x02\x00")  # after it, junk is line trouble again
    assert b.fw.rx_bad == 1 and len(_errors(b.frames())) == 1


def test_board_takes_a_whole_first_frame_even_without_a_leading_delimiter() -> None:
    b = Bench(synced=False)
    hello = codec.encode_frame(
        "HELLO", 1, 0, {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
    )
    b.feed(hello)
    assert [f.msg for f in b.frames()] == ["HELLO_REPLY"]


def test_board_fragment_that_waits_out_the_idle_time_is_dropped_uncounted() -> None:
    b = Bench(synced=False)
    b.feed(b"\x07\x01\x02")
    b.advance(500)
    b.fw.rx_idle(b.now)  # the main loop's call when no byte came
    assert b.fw.rx_bad == 0 and _errors(b.frames()) == []
    b.feed(b"\x07\x01\x02")
    b.advance(500)
    b.fw.rx_idle(b.now)
    assert b.fw.rx_bad == 1  # synced by the silence: an incomplete frame now counts


def test_host_counts_one_chunk_before_the_first_frame_as_sync_not_bad() -> None:
    with Link("loop://") as link:
        link.write_raw(b"MPY: soft reboot\r\n\x00")  # the REPL's text, then the boot's 0x00
        link.send("PING", {"token": 3})
        assert link.wait_for(lambda f: f.msg == "PING", 2.0) is not None
        assert (link.bad, link.sync_dropped) == (0, 1)
        link.write_raw(b"junk\x00")  # after a frame: bad
        link.send("PING", {"token": 4})
        assert link.wait_for(lambda f: f.msg == "PING" and f.fields["token"] == 4, 2.0)
        assert (link.bad, link.sync_dropped) == (1, 1)
        link.resync()  # a reset the host asked for: its boot text is sync again
        link.write_raw(b"boot\x00")
        link.send("PING", {"token": 5})
        assert link.wait_for(lambda f: f.msg == "PING" and f.fields["token"] == 5, 2.0)
        assert (link.bad, link.sync_dropped) == (1, 2)


def test_waking_a_board_at_the_repl_costs_no_bad_frame_and_no_hello(tmp_path) -> None:
    rig = load_rig()
    with start_emulator(tmp_path) as emu:
        with Link(emu.port) as link:
            Session(link, rig).hello(check=False)
            link.request("REPL", {"magic": codec.table.REPL_MAGIC}, "ACK")
        time.sleep(0.3)
        with Link(emu.port) as link:
            s = Session(link, rig)
            t0 = time.monotonic()
            s.hello(check=False)
            woke_s = time.monotonic() - t0
            tel = s.status().fields
            assert link.bad == 0, link.bad_kinds
        assert tel["rx_bad"] == 0
    assert woke_s < 5.0
