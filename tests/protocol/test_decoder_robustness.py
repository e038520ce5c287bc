"""The stream decoder yields only Frames or ProtocolErrors, bounded, resyncing at 0x00."""

import json
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import codec

GOLDEN = json.loads((Path(__file__).parents[1] / "golden" / "frames.json").read_text())
WIRES = [bytes.fromhex(v["wire_hex"]) for v in GOLDEN["frames"]]
STREAM = b"".join(WIRES)


def _feed_all(chunks):
    d = codec.FrameDecoder(raw=True)
    out = []
    for c in chunks:
        out.extend(d.feed(c))
        assert len(d._buf) <= codec.MAX_ENCODED  # bounded buffering
    return out


def _only_frames_or_errors(items):
    for it in items:
        assert isinstance(it, codec.Frame | codec.ProtocolError), type(it)


@given(st.binary(max_size=4000))
@settings(max_examples=300)
def test_random_bytes_give_only_frames_or_protocol_errors(data):
    _only_frames_or_errors(_feed_all([data]))


@given(st.lists(st.tuples(st.integers(0, len(STREAM) - 1), st.integers(0, 255)), max_size=20))
@settings(max_examples=300)
def test_mutated_streams_lose_at_most_the_damaged_frames(mutations):
    data = bytearray(STREAM)
    for pos, byte in mutations:
        data[pos] = byte
    items = _feed_all([bytes(data)])
    _only_frames_or_errors(items)
    good = [it for it in items if isinstance(it, codec.Frame)]
    # Every intact golden frame whose bytes and delimiters survived is still decoded.
    intact = 0
    pos = 0
    touched = {p for p, _ in mutations}
    for w in WIRES:
        span = set(range(max(pos - 1, 0), pos + len(w)))
        if not span & touched:
            intact += 1
        pos += len(w)
    assert len(good) >= intact


def test_truncation_at_every_byte_then_recovery():
    for cut in range(len(STREAM)):
        items = _feed_all([STREAM[:cut], b"\x00", STREAM])
        _only_frames_or_errors(items)
        good = [it for it in items if isinstance(it, codec.Frame)]
        # the full stream after the cut is decoded in full
        assert [f.msg for f in good[-len(WIRES) :]] == [v["msg"] for v in GOLDEN["frames"]]


def test_frame_split_across_every_read_boundary():
    expected = [v["msg"] for v in GOLDEN["frames"]]
    for cut in range(1, len(STREAM)):
        items = _feed_all([STREAM[:cut], STREAM[cut:]])
        assert [f.msg for f in items] == expected


def test_byte_at_a_time():
    items = _feed_all([bytes([b]) for b in STREAM])
    assert [f.msg for f in items] == [v["msg"] for v in GOLDEN["frames"]]


def test_overlong_garbage_is_one_error_then_resync():
    items = _feed_all([b"\x01" * 5000, b"\x00", STREAM])
    assert isinstance(items[0], codec.ProtocolError) and items[0].code == "TOO_LONG"
    assert sum(isinstance(i, codec.ProtocolError) for i in items) == 1
    assert len(items) == 1 + len(WIRES)
    # without a delimiter after the garbage, the first frame is dropped with it
    items = _feed_all([b"\x01" * 5000, STREAM])
    assert [i.msg for i in items[1:]] == [v["msg"] for v in GOLDEN["frames"][1:]]


def test_mpremote_leftovers_before_a_frame():
    # What a REPL session leaves on the line: text, prompts, Ctrl-chars.
    leftovers = b"raw REPL; CTRL-B to exit\r\n>OK\x04\x04>\r\n>>> \x03\x03"
    items = _feed_all([leftovers, b"\x00", WIRES[0]])
    assert isinstance(items[-1], codec.Frame) and items[-1].msg == "HELLO"
