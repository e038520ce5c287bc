"""device/wire_viper.py against the plain twins of device/wire.py, byte for byte.

Two places run the pair:

- CPython: wire_viper.py executed with a stand-in ``micropython`` module (``viper`` the
  identity) and the pointer casts as memoryviews (as tests/device/test_kernel.py loads
  kernel_viper.py), against ``device.wire``'s twins (``wire.FAST`` is False here), on the
  golden frames, on Hypothesis-generated input and against independent references
  (``binascii.crc_hqx``, the PyPI ``cobs`` package).
- The emulated RP2040 (the manifest's ``.mpy``): ``device.wire_viper`` and the twins
  (extracted from wire.py's fallback branch into a module of the image) over frames
  fuzzed on the host; the chip's digests equal the host's.
"""

from __future__ import annotations

import ast
import binascii
import copy
import json
import random
import sys
import types
from array import array
from pathlib import Path
from typing import Any

import cobs.cobs
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from device import wire as P
from device.firmware import ARMED, NC, NJ, STREAMING
from protocol import codec
from tests.support.firmware_harness import Bench

REPO = Path(__file__).resolve().parents[2]
M30 = (1 << 30) - 1
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _pointer(fmt: str) -> Any:
    def cast(obj: Any) -> memoryview:
        return memoryview(obj).cast("B").cast(fmt)

    return cast


def load_viper() -> types.ModuleType:
    """device/wire_viper.py as Python: viper the identity, ptr8/16/32 memoryviews."""
    mp = types.ModuleType("micropython")
    mp.viper = mp.native = lambda f: f  # type: ignore[attr-defined]
    mp.const = lambda x: x  # type: ignore[attr-defined]
    path = REPO / "device" / "wire_viper.py"
    module = types.ModuleType("wire_viper_python")
    module.__file__ = str(path)
    module.ptr8 = _pointer("B")  # type: ignore[attr-defined]
    module.ptr16 = _pointer("H")  # type: ignore[attr-defined]
    module.ptr32 = _pointer("i")  # type: ignore[attr-defined]
    saved = sys.modules.get("micropython")
    sys.modules["micropython"] = mp
    try:
        exec(compile(path.read_text(), str(path), "exec"), module.__dict__)
    finally:
        if saved is None:
            del sys.modules["micropython"]
        else:
            sys.modules["micropython"] = saved
    return module


V = load_viper()


def plain_source() -> str:
    """The twins of device/wire.py (its ``except`` branch) as a module of their own."""
    tree = ast.parse((REPO / "device" / "wire.py").read_text())
    (node,) = [n for n in tree.body if isinstance(n, ast.Try)]
    body = ast.Module(node.handlers[0].body, [])
    names = ("CLK_N", "CLK_SIZE", "FUTURE_MS", "FUTURE_RUN", "SV_VALUE", "SV_DELAY")
    names += ("SV_SESSION", "SV_AGE", "SV_OLD", "SV_SIZE")
    head = "from protocol import table\n" + "".join(f"{n} = {getattr(P, n)}\n" for n in names)
    return head + ast.unparse(body) + "\n"


def golden() -> list[tuple[bytes, bytes]]:
    """(encoded without the 0x00, decoded) per frame of tests/golden/frames.json."""
    doc = json.loads((REPO / "tests" / "golden" / "frames.json").read_text())
    out = []
    for f in doc["frames"]:
        wire = bytes.fromhex(f["wire_hex"])
        assert wire[-1] == 0
        out.append((wire[:-1], cobs.cobs.decode(wire[:-1])))
    return out


GOLDEN = golden()


def test_the_twins_are_plain_and_the_loader_is_viper() -> None:
    assert P.FAST is False
    assert P.cobs_encode.__module__ == "protocol.cobs"
    assert V.crc16.__module__ == "wire_viper_python"


# ---------------------------------------------------------------- the byte loops


def enc_both(data: bytes) -> bytes:
    n = len(data)
    outs = []
    for f in (V.cobs_encode, P.cobs_encode):
        dst = bytearray(n + n // 254 + 2)
        m = f(data, n, dst)
        outs.append(bytes(dst[:m]))
    assert outs[0] == outs[1], data.hex()
    return outs[0]


def dec_both(src: bytes, cap: int, n: int | None = None) -> tuple[int, bytes]:
    n = len(src) if n is None else n
    outs = []
    for f in (V.cobs_decode, P.cobs_decode):
        dst = bytearray(cap)
        m = f(src, n, dst)
        outs.append((m, bytes(dst)))
    assert outs[0] == outs[1], (src.hex(), cap, n)
    return outs[0]


def loops_agree(data: bytes) -> None:
    enc = enc_both(data)
    assert enc == cobs.cobs.encode(data)
    m, dst = dec_both(enc, len(data) + 2)
    assert (m, dst[:m]) == (len(data), data)
    for n in range(len(data) + 1):
        assert V.crc16(data, n) == P.crc16(data, n) == binascii.crc_hqx(data[:n], 0xFFFF)
    for i in range(len(data) + 1):
        for k in (i, len(data)):
            assert V.find_zero(data, i, k) == P.find_zero(data, i, k)
    for s0, k in ((0, len(data)), (len(data) // 3, len(data) // 2)):
        a, b = bytearray(b"\xaa" * (len(data) + 3)), bytearray(b"\xaa" * (len(data) + 3))
        V.copy(a, 2, data, s0, k)
        P.copy(b, 2, data, s0, k)
        assert a == b


def test_golden_frames() -> None:
    for enc, dec in GOLDEN:
        assert enc_both(dec) == enc
        loops_agree(dec)
        for cap in (0, 1, len(dec) - 1, len(dec), 300):
            dec_both(enc, max(cap, 0))
        for n in range(len(enc)):  # every truncation: short codes
            dec_both(enc, 300, n)
        lay = array("i", P_STREAM_LAY)
        if dec[1] == codec.BY_NAME["STREAM"].type_id:
            a, b = array("i", [7] * P.SV_SIZE), array("i", [7] * P.SV_SIZE)
            V.parse_stream(dec, lay, a)
            P.parse_stream(dec, lay, b)
            assert a == b


@FAST
@given(st.binary(max_size=600))
def test_loops_on_random_bytes(data: bytes) -> None:
    loops_agree(data)


@FAST
@given(st.binary(max_size=300), st.integers(0, 300))
def test_decode_of_anything_gives_the_same_code(src: bytes, cap: int) -> None:
    m, _ = dec_both(src, cap)
    assert m >= -3


@FAST
@given(st.binary(max_size=300), st.integers(0, 299), st.integers(0, 255))
def test_decode_of_a_mangled_encoding(data: bytes, at: int, byte: int) -> None:
    enc = bytearray(enc_both(data))
    enc[at % len(enc)] = byte  # a zero inside, a code pointing past the end, or anything
    for cap in (len(data) // 2, len(data) + 1):
        dec_both(bytes(enc), cap)


def test_decode_error_codes() -> None:
    assert dec_both(b"\x03\x01\x00\x01", 10)[0] == -1  # a zero inside
    assert dec_both(b"\x00", 10)[0] == -1
    assert dec_both(b"\x05\x01\x02", 10)[0] == -2  # short
    assert dec_both(b"\x04\x01\x02\x03\x02\x01", 2)[0] == -3  # overflow
    assert dec_both(b"\x02\x01\x02\x01", 1)[0] == -3  # overflow at the implied zero


# ---------------------------------------------------------------- parsing and the clock


def ready_fw():
    b = Bench()
    b.ready()
    assert b.fw.state == ARMED, b.fw.state
    return b.fw


P_STREAM_LAY = list(ready_fw().stream_lay)


@FAST
@given(st.binary(min_size=codec.BY_NAME["STREAM"].size, max_size=codec.BY_NAME["STREAM"].size))
def test_parse_stream(dec: bytes) -> None:
    lay = array("i", P_STREAM_LAY)
    a, b = array("i", [3] * P.SV_SIZE), array("i", [3] * P.SV_SIZE)
    V.parse_stream(dec, lay, a)
    P.parse_stream(dec, lay, b)
    assert a == b


def _steps():
    small = st.integers(0, 200)
    bucket = st.integers(1, 20).map(lambda k: k * 4096 + random.Random(k).randint(-3, 3))
    jump = st.integers(-(1 << 30), 1 << 30)
    back = st.integers(-5000, -1)
    return st.lists(
        st.tuples(
            st.one_of(small, small, bucket, jump, back),  # now's step
            st.one_of(st.integers(0, 300), st.integers(0, M30)),  # the host's delay
            st.integers(0, 30),  # 0: reset the estimate (a new session)
        ),
        max_size=60,
    )


def host_delay_agree(now0: int, steps) -> None:
    a, b = array("i", [0] * P.CLK_SIZE), array("i", [0] * P.CLK_SIZE)
    now = now0
    for dn, delay, reset in steps:
        now = (now + dn) & M30
        ht = (now - delay) & M30
        if not reset:
            a[P.CLK_N + 3] = b[P.CLK_N + 3] = 0
        ra, rb = V.host_delay(a, now, ht), P.host_delay(b, now, ht)
        assert (ra, a) == (rb, b), (now, ht)


@FAST
@given(st.sampled_from((0, M30 - 300, M30 - 5000, 1 << 29)), _steps())
def test_host_delay(now0: int, steps) -> None:
    host_delay_agree(now0, steps)


def test_host_delay_across_the_wrap() -> None:
    rnd = random.Random(5)
    steps = [
        (rnd.choice((1, 7, 4095, 4096, 4097, 3 * 4096, 17 * 4096, -1, -4096, 1 << 29)), d, 1)
        for d in (rnd.randint(0, 50) for _ in range(400))
    ]
    host_delay_agree(M30 - 100, steps)


i16 = st.integers(-32768, 32767)
t30 = st.integers(0, M30)


def arr(n: int, s: st.SearchStrategy[int]) -> st.SearchStrategy[array]:
    return st.lists(s, min_size=n, max_size=n).map(lambda v: array("i", v))


def jl_strategy() -> st.SearchStrategy[array]:
    lims = [v for v in ready_fw().jl[4 * NJ :]]
    per = st.tuples(
        st.lists(st.integers(-31416, 31416), min_size=2 * NJ, max_size=2 * NJ),
        st.lists(st.integers(0, 10000), min_size=NJ, max_size=NJ),
        st.lists(st.integers(1, 5000), min_size=NJ, max_size=NJ),
    )
    return per.map(lambda t: array("i", t[0] + t[1] + t[2] + lims))


@FAST
@given(
    arr(P.SV_SIZE, i16),
    st.integers(0, 3),
    jl_strategy(),
    st.lists(arr(NJ, i16), min_size=5, max_size=5),
    st.integers(0, 3),
    st.integers(-100, 6000),
    t30,
)
def test_take_stream(sv, valid, jl, outs, armed, delay, stamp) -> None:
    sv[2] = valid
    va = [array("i", a) for a in [sv, *outs]]
    pa = [array("i", a) for a in [sv, *outs]]
    ra = V.take_stream(va[0], jl, *va[1:], armed, delay, stamp)
    rb = P.take_stream(pa[0], jl, *pa[1:], armed, delay, stamp)
    assert (ra, va) == (rb, pa)


@FAST
@given(
    t30,
    st.integers(0, 3),
    arr(NJ, t30),
    arr(NJ, t30),
    arr(NJ, st.integers(0, 1 << 29)),
    arr(NJ, i16),
    arr(NJ, i16),
)
def test_stale_bits(now, armed, meas_ms, sp_ms, stale_after, sp, meas) -> None:
    ea, eb = array("i", [9] * NJ), array("i", [9] * NJ)
    ra = V.stale_bits(now, armed, meas_ms, sp_ms, stale_after, sp, meas, ea)
    rb = P.stale_bits(now, armed, meas_ms, sp_ms, stale_after, sp, meas, eb)
    assert (ra, ea) == (rb, eb)


@FAST
@given(st.lists(arr(NC, st.integers(0, 10000)), min_size=6, max_size=6))
def test_order_outputs(arrays) -> None:
    va = [array("i", a) for a in arrays]
    pa = [array("i", a) for a in arrays]
    assert V.order_outputs(*va) == P.order_outputs(*pa)
    assert va == pa


class FakePWM:
    def __init__(self, log: list, k: int) -> None:
        self.log, self.k = log, k

    def duty_u16(self, v: int) -> None:
        self.log.append((self.k, v))


@FAST
@given(arr(NC, st.integers(0, 10000)), arr(NC, st.integers(0, 10000)), st.integers(0, 1))
def test_pwm_write(pump, vent, energised) -> None:
    logs = []
    for f in (V.pwm_write, P.pwm_write):
        log: list = []
        f([FakePWM(log, k).duty_u16 for k in range(2 * NC)], pump, vent, energised)
        logs.append(log)
    assert logs[0] == logs[1]
    assert len(logs[0]) == 2 * NC


class FakeLink:
    """A poller and a stream over ``data``; ``gaps``: polls that find nothing."""

    def __init__(self, data: bytes, gaps: set[int], short: set[int]) -> None:
        self.data, self.gaps, self.short, self.polls, self.i = data, gaps, short, 0, 0
        self.ready = [None]

    def ipoll(self, t: int):
        self.polls += 1
        return [] if self.polls in self.gaps or self.i >= len(self.data) else self.ready

    def readinto(self, one) -> int:
        if self.i in self.short:
            self.short.discard(self.i)
            return 0
        one[0] = self.data[self.i]
        self.i += 1
        return 1


@FAST
@given(
    st.binary(max_size=40).map(lambda b: b if b[:1] else b"\x03\x03" + b),
    st.sets(st.integers(1, 40)),
    st.sets(st.integers(0, 40)),
    st.integers(0, 45),
    st.integers(0, 1),
)
def test_read_line(data, gaps, short, cap, at_start) -> None:
    res = []
    for f in (V.read_line, P.read_line):
        link = FakeLink(data, set(gaps), set(short))
        buf, one = bytearray(48), bytearray(1)
        n = f(link.ipoll, link.readinto, one, buf, cap, at_start)
        res.append((n, bytes(buf), link.i, link.polls))
    assert res[0] == res[1]


# ---------------------------------------------------------------- the firmware's packers


@FAST
@given(
    st.integers(0, 0xFFFF),
    t30,
    st.lists(st.integers(0, 0xFFFF), min_size=8, max_size=8),
    st.lists(st.integers(0, 255), min_size=2, max_size=2),
    arr(NC, st.integers(0, 10000)),
    arr(NC, st.integers(0, 10000)),
    arr(NC, st.one_of(st.integers(0, 0x1FFFF), st.just(0xFFFF))),
    arr(NJ, i16),
    arr(NJ, st.integers(-100000, 100000)),
    arr(NJ, t30),
    arr(NJ, t30),
)
def test_pack_telemetry(seq, now, words, bytes_, pump, vent, pres, u, err, mm, sm) -> None:
    fw = ready_fw()
    fw.last_seq, fw.faults, fw.rx_bad, fw.rx_refused = words[:4]
    fw.overruns, fw.tick_us = words[4] * 3, words[5] * 2
    fw.state, fw.armed = bytes_[0] % 8, bytes_[1] % 4
    fw.pump, fw.vent, fw.pres, fw.u, fw.err, fw.meas_ms, fw.sp_ms = pump, vent, pres, u, err, mm, sm
    got = []
    for f in (V.pack_telemetry, P.pack_telemetry):
        fw.tel[:] = bytes(len(fw.tel))
        fw.tel_wire[:] = bytes(len(fw.tel_wire))
        m = f(fw, seq, now)
        got.append((m, bytes(fw.tel), bytes(fw.tel_wire)))
    assert got[0] == got[1]
    m, tel, w = got[0]
    assert w[m - 1] == 0 and cobs.cobs.decode(w[: m - 1]) == tel
    assert binascii.crc_hqx(tel[:-2], 0xFFFF) == tel[-2] | tel[-1] << 8


STATE = ("sv", "dec", "clk", "sp", "ff", "sp_ms", "meas", "meas_ms")
KEPT = ("clk", "sp", "ff", "sp_ms", "meas", "meas_ms")


def stream_in_agree(fw, src: bytes, now: int) -> int:
    saved = {k: copy.copy(getattr(fw, k)) for k in STATE}
    got = []
    for f in (V.stream_in, P.stream_in):
        for k in STATE:
            getattr(fw, k)[:] = saved[k]
        r = f(fw, bytearray(src), len(src), now)
        got.append((r, {k: bytes(getattr(fw, k)) for k in STATE}))
    assert got[0] == got[1], src.hex()
    r = got[0][0]
    if r == -1:
        for k in KEPT:
            assert got[0][1][k] == bytes(saved[k]), k
    return r


def stream_fields(rnd: random.Random) -> dict[str, Any]:
    def v() -> int:
        return rnd.choice((0, 100, -100, 15708, 31416, -31416, rnd.randint(-32768, 32767)))

    return {
        "meas": [v(), v()],
        "valid": rnd.randint(0, 3),
        "setpoint": [v(), v()],
        "ff": [rnd.choice((0, 10000, -10000, rnd.randint(-32768, 32767))) for _ in range(2)],
        "session": rnd.choice((0, 0x5E55, rnd.randint(0, 65535))),
        "meas_age": [rnd.choice((0, 5, 199, 255, rnd.randint(0, 255))) for _ in range(2)],
    }


def seal(dec: bytes) -> bytes:
    c = binascii.crc_hqx(dec[:-2], 0xFFFF)
    return dec[:-2] + bytes((c & 0xFF, c >> 8))


def test_stream_in() -> None:
    rnd = random.Random(11)
    fw = ready_fw()
    size = codec.BY_NAME["STREAM"].size
    now = M30 - 2000
    taken = refused = 0
    for i in range(400):
        now = (now + rnd.choice((1, 10, 10, 4096, 70000, -3))) & M30
        t = (now - rnd.choice((0, 5, 30, 300, 100000))) & M30
        fw.state = rnd.choice((ARMED, STREAMING, STREAMING, 0))
        fw.armed = rnd.randint(0, 3)
        fields = stream_fields(rnd)
        mangle = rnd.randrange(13)
        # the board's session but for mangle 8: another host's, or none
        fields["session"] = (
            fw.session if mangle != 8 else (fw.session + rnd.randint(1, 65535)) % 65536
        )
        frame = codec.encode_frame("STREAM", i & 0xFFFF, t, fields, raw=True, check=False)
        dec = cobs.cobs.decode(frame[:-1])
        if mangle == 1:  # a bad CRC
            b = bytearray(dec)
            b[rnd.randrange(len(b))] ^= 1 << rnd.randrange(8)
            frame = cobs.cobs.encode(bytes(b)) + b"\x00"
        elif mangle == 2:  # a wrong length, its CRC right
            b = dec + b"\x05" if rnd.random() < 0.5 else dec[:-3] + dec[-2:]
            frame = cobs.cobs.encode(seal(b)) + b"\x00"
        elif mangle == 3:  # escape-like prefixes
            frame = rnd.choice((b"\x03\x03", b"\x0d\x03")) + frame[2:]
        elif mangle == 4:  # another type, or another version
            b = bytearray(dec)
            b[rnd.randrange(2)] ^= 0x40
            frame = cobs.cobs.encode(seal(bytes(b))) + b"\x00"
        elif mangle == 5:  # a zero inside, no zero last, too short
            frame = rnd.choice((frame[:5] + b"\x00" + frame[5:], frame[:-1], b"\x01\x00", b""))
        elif mangle == 6:  # a partial frame pending, an escape pending, an overflow
            attr = rnd.choice(("rx_n", "esc_pending", "rx_overflow"))
            setattr(fw, attr, 1 if attr == "rx_n" else True)
            assert stream_in_agree(fw, frame, now) == -1
            setattr(fw, attr, 0 if attr == "rx_n" else False)
            continue
        elif mangle == 7:  # valid beyond the joints
            b = bytearray(dec)
            b[fw.stream_lay[1]] = rnd.randint(4, 255)
            frame = cobs.cobs.encode(seal(bytes(b))) + b"\x00"
        r = stream_in_agree(fw, frame, now)
        if mangle in (1, 2, 3, 4, 5, 7, 8) or len(dec) != size or fw.state == 0:
            assert r == -1, (mangle, r)
        taken += r >= 0
        refused += r == -1
    assert taken > 100 and refused > 100, (taken, refused)


# ---------------------------------------------------------------- on the emulated RP2040

CHIP_SCRIPT = b"""
from array import array
from device import wire_viper as V
import wire_plain as P
from wire_data import FRAMES, BAD, STREAMS, CLOCK, LAY


def dig(h, b, n):
    for i in range(n):
        h = (h * 33 + b[i]) & 0xFFFFF
    return h


def mix(h, x):
    return (h * 33 + (x & 0xFFFF) + ((x >> 16) & 0x3FFF)) & 0xFFFFF


def run(M):
    enc = bytearray(700)
    dec = bytearray(600)
    small = bytearray(9)
    h = [0, 0, 0, 0, 0]
    for f in FRAMES:
        n = len(f)
        m = M.cobs_encode(f, n, enc)
        h[0] = dig(mix(h[0], m), enc, m)
        k = M.cobs_decode(enc, m, dec)
        h[1] = dig(mix(h[1], k), dec, n)
        h[2] = mix(h[2], M.crc16(f, n))
        h[2] = mix(h[2], M.find_zero(f, 0, n))
    for f in BAD:
        h[1] = mix(h[1], M.cobs_decode(f, len(f), dec))
        h[1] = mix(h[1], M.cobs_decode(f, len(f), small))
    lay = array('i', LAY)
    out = array('i', [0] * 15)
    for f in STREAMS:
        M.parse_stream(f, lay, out)
        for x in out:
            h[3] = mix(h[3], x)
    clk = array('i', [0] * 21)
    for now, ht, reset in CLOCK:
        if reset:
            clk[19] = 0
        h[4] = mix(h[4], M.host_delay(clk, now, ht))
        for x in clk:
            h[4] = mix(h[4], x)
    return h


def main():
    import time
    t = time.ticks_us()
    a = run(V)
    t1 = time.ticks_us()
    b = run(P)
    t2 = time.ticks_us()
    print('viper', *a)
    print('plain', *b)
    print('us', time.ticks_diff(t1, t), time.ticks_diff(t2, t1))
"""


def chip_data(rnd: random.Random) -> dict[str, Any]:
    size = codec.BY_NAME["STREAM"].size
    frames = [bytes(rnd.randrange(256) for _ in range(rnd.choice((0, 1, 5, 20, 40, 60))))]
    for _ in range(300):
        n = rnd.choice((1, 3, 8, 20, 30, 40, 50, 64))
        frames.append(bytes(rnd.choice((0, 0, 1, 255, rnd.randrange(256))) for _ in range(n)))
    frames += [bytes([7] * 254), bytes([9] * 300), bytes([1] * 253 + [0] + [2] * 3)]
    frames += [dec for _, dec in GOLDEN]
    bad = [bytes(rnd.randrange(256) for _ in range(rnd.randint(1, 30))) for _ in range(120)]
    for f in frames[:60]:
        e = bytearray(cobs.cobs.encode(f))
        e[rnd.randrange(len(e))] = rnd.choice((0, 1, 255, rnd.randrange(256)))
        bad.append(bytes(e))
    streams = [bytes(rnd.randrange(256) for _ in range(size)) for _ in range(100)]
    streams += [dec for _, dec in GOLDEN if len(dec) == size]
    clock, now = [], M30 - 3000
    for _ in range(200):
        now = (now + rnd.choice((1, 10, 4096, 4097, 9000, 70000, -5, 1 << 29))) & M30
        ht = (now - rnd.choice((0, 3, 40, 500, rnd.randrange(1 << 30)))) & M30
        clock.append((now, ht, int(rnd.random() < 0.03)))
    return dict(FRAMES=frames, BAD=bad, STREAMS=streams, CLOCK=clock, LAY=P_STREAM_LAY)


def host_run(M: Any, d: dict[str, Any]) -> list[int]:
    """CHIP_SCRIPT's run, under CPython."""
    ns: dict[str, Any] = {}
    src = CHIP_SCRIPT.decode().split("def run(M):")[0]
    src = src.replace("from device import wire_viper as V\nimport wire_plain as P\n", "")
    src = src.replace("from wire_data import FRAMES, BAD, STREAMS, CLOCK, LAY\n", "")
    body = "def run(M):" + CHIP_SCRIPT.decode().split("def run(M):")[1].split("def main")[0]
    ns.update(d)
    exec(src + body, ns)
    return ns["run"](M)


def _needs_chip() -> None:
    from host import mpy
    from host.chip import ChipSetupError, check_setup

    try:
        check_setup()
    except ChipSetupError as exc:
        pytest.skip(str(exc))
    if not mpy.available():
        pytest.skip("mpy-cross is not installed")


def test_on_the_chip_viper_equals_the_twins_and_the_host(tmp_path: Path) -> None:
    _needs_chip()
    from host import mpy
    from host.chip import Chip, RawRepl, build_image, manifest_files

    d = chip_data(random.Random(2026))
    data = "".join(f"{k} = {tuple(v)!r}\n" for k, v in d.items())
    extra = {}
    for name, src in (
        ("wire_check", CHIP_SCRIPT.decode()),
        ("wire_plain", plain_source()),
        ("wire_data", data),
    ):
        (tmp_path / f"{name}.py").write_text(src)
        mpy.compile_mpy(tmp_path / f"{name}.py", tmp_path / f"{name}.mpy", f"{name}.py")
        extra[f"{name}.mpy"] = (tmp_path / f"{name}.mpy").read_bytes()
    files = manifest_files(compiled=True, build=tmp_path, extra=extra)
    assert "device/wire_viper.mpy" in files
    with Chip(fs_image=build_image(files), inputs={15: False}) as chip:  # GP15 low: the REPL
        repl = RawRepl(chip)
        repl.enter(timeout_us=5_000_000)
        out = repl.exec("import wire_check\nwire_check.main()\n", timeout_us=30_000_000)
    rows = {}
    for line in out.splitlines():
        name, *vals = line.split()
        rows[name] = [int(v) for v in vals]
    assert set(rows) == {"viper", "plain", "us"}, out
    host_plain = host_run(P, d)
    host_viper = host_run(V, d)
    assert host_viper == host_plain
    names = ("cobs_encode", "cobs_decode", "crc16/find_zero", "parse_stream", "host_delay")
    for i, name in enumerate(names):
        assert rows["viper"][i] == rows["plain"][i] == host_plain[i], name
    print("chip us: viper %d, plain %d" % tuple(rows["us"]))
