"""protocol.cobs against the PyPI ``cobs`` package (the reference implementation)."""

import pytest
from cobs import cobs as ref
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import cobs as ours

BOUNDARY_INPUTS = [
    b"",
    b"\x00",
    b"\x00" * 300,
    b"\x11\x22\x00\x33",
    b"\x11\x00\x00\x00",
] + [
    fill * n + tail
    for n in (252, 253, 254, 255, 256, 507, 508, 509)
    for fill in (b"\x01", b"\xff")
    for tail in (b"", b"\x00", b"\x00\x01")
]


@pytest.mark.parametrize("data", BOUNDARY_INPUTS, ids=lambda d: "%dB" % len(d))
def test_encode_matches_reference_at_boundaries(data):
    assert ours.encode(data) == ref.encode(data)
    assert ours.decode(ref.encode(data)) == data


@given(st.binary(max_size=1200))
@settings(max_examples=400)
def test_encode_decode_match_reference(data):
    enc = ours.encode(data)
    assert enc == ref.encode(data)
    assert b"\x00" not in enc
    assert ours.decode(enc) == data


@given(st.lists(st.sampled_from([b"\x00", b"\x01", b"\xfe" * 253, b"\x7f" * 254]), max_size=6))
def test_runs_around_the_254_byte_block(parts):
    data = b"".join(parts)
    assert ours.encode(data) == ref.encode(data)


def _ref_decode(data):
    try:
        return ref.decode(data)
    except ref.DecodeError:
        return None


def _our_decode(data):
    try:
        return ours.decode(data)
    except ours.DecodeError:
        return None


MUST_FAIL = [
    b"\x00",
    b"\x02\x00",
    b"\x05\x01\x02",
    b"\x03\x11",
    b"\x01\x00\x01",
    b"\xff" + b"\x01" * 10,
]


@pytest.mark.parametrize("data", MUST_FAIL, ids=lambda d: d.hex())
def test_must_fail_cases_fail_in_both(data):
    with pytest.raises(ref.DecodeError):
        ref.decode(data)
    with pytest.raises(ours.DecodeError) as exc:
        ours.decode(data)
    assert isinstance(exc.value, ValueError)
    assert str(exc.value) in ("zero byte found in input", "not enough input bytes for length code")


@given(st.binary(max_size=600))
@settings(max_examples=600)
def test_arbitrary_input_decodes_or_fails_like_reference(data):
    assert _our_decode(data) == _ref_decode(data)


@given(st.binary(min_size=1, max_size=300), st.integers(0, 299), st.integers(0, 255))
def test_mutated_encodings_agree_with_reference(data, pos, byte):
    enc = bytearray(ref.encode(data))
    enc[pos % len(enc)] = byte
    assert _our_decode(bytes(enc)) == _ref_decode(bytes(enc))


def test_into_variants_use_caller_buffers_and_report_errors():
    src = b"\x11\x00\x22"
    dst = bytearray(8)
    n = ours.encode_into(src, len(src), dst)
    assert bytes(dst[:n]) == ref.encode(src)
    out = bytearray(8)
    m = ours.decode_into(dst, n, out)
    assert bytes(out[:m]) == src
    assert ours.decode_into(b"\x00", 1, out) == ours.ERR_ZERO
    assert ours.decode_into(b"\x05\x01", 2, out) == ours.ERR_SHORT
    assert ours.decode_into(ref.encode(b"\x01" * 20), 21, bytearray(5)) == ours.ERR_OVERFLOW


def test_encoded_size_is_exact_below_254():
    for n in (0, 1, 100, 253):
        assert len(ref.encode(b"\x00" * n)) == ours.encoded_size(n) == n + 1
