"""The wire's byte loops in ``@micropython.viper``: native code over raw pointers.

Imported only through ``device.wire``, which falls back to the plain twins in
``device.wire_plain`` where MicroPython has no native emitter (the WebAssembly
port: ``SyntaxError: invalid micropython decorator``) or under CPython. Each
function has the twin's signature and gives the same result byte for byte
(``tests/device/test_wire.py`` compares them on golden vectors and fuzzed frames, on
the emulated RP2040 too). On the RP2040 a CRC over a STREAM costs about 13 us
here against 331 us through the table in Python (``bench/bench_rp2040.py``).

Viper ints are machine words: every value here is a byte, a 16-bit CRC or an
index below 256, so none can overflow. No division: the Cortex-M0+ has none.

    n = cobs_decode(rx, rx_n, dec)      # length, or a negative cobs.ERR_* code
    ok = crc16(dec, n - 2) == dec[n - 2] | dec[n - 1] << 8
"""

from array import array

import micropython
from micropython import const


def _table():
    t = array("H", [0] * 256)
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        t[i] = c & 0xFFFF
    return t


_CRC = _table()


@micropython.viper
def crc16(buf, n: int) -> int:
    """CRC-16/CCITT-FALSE of ``buf[:n]``."""
    p = ptr8(buf)  # noqa: F821 -- viper's pointer casts (builtins there)
    t = ptr16(_CRC)  # noqa: F821
    crc = 0xFFFF
    i = 0
    while i < n:
        crc = ((crc << 8) & 0xFF00) ^ t[((crc >> 8) ^ p[i]) & 0xFF]
        i += 1
    return crc


@micropython.viper
def cobs_decode(src, n: int, dst) -> int:
    """``protocol.cobs.decode_into``: decode ``src[:n]`` into ``dst``."""
    s = ptr8(src)  # noqa: F821
    d = ptr8(dst)  # noqa: F821
    cap = int(len(dst))
    i = 0
    out = 0
    while i < n:
        code = s[i]
        if code == 0:
            return -1  # ERR_ZERO
        i += 1
        end = i + code - 1
        stop = end
        if stop > n:
            stop = n
        while i < stop:
            b = s[i]
            if b == 0:
                return -1
            if out >= cap:
                return -3  # ERR_OVERFLOW
            d[out] = b
            out += 1
            i += 1
        if end > n:
            return -2  # ERR_SHORT
        if i < n and code < 0xFF:
            if out >= cap:
                return -3
            d[out] = 0
            out += 1
    return out


@micropython.viper
def cobs_encode(src, n: int, dst) -> int:
    """``protocol.cobs.encode_into``: encode ``src[:n]`` into ``dst``; the encoded length."""
    s = ptr8(src)  # noqa: F821
    d = ptr8(dst)  # noqa: F821
    code_i = 0
    out = 1
    code = 1
    full = 0
    i = 0
    while i < n:
        b = s[i]
        full = 0
        if b == 0:
            d[code_i] = code
            code_i = out
            out += 1
            code = 1
        else:
            d[out] = b
            out += 1
            code += 1
            if code == 0xFF:
                d[code_i] = code
                code_i = out
                out += 1
                code = 1
                full = 1
        i += 1
    if full:
        return out - 1
    d[code_i] = code
    return out


@micropython.viper
def find_zero(buf, i: int, n: int) -> int:
    """The index of the first 0x00 in ``buf[i:n]``, or ``n``."""
    p = ptr8(buf)  # noqa: F821
    while i < n:
        if p[i] == 0:
            return i
        i += 1
    return n


@micropython.viper
def copy(dst, d0: int, src, s0: int, k: int):
    """``dst[d0:d0 + k] = src[s0:s0 + k]`` without a slice (no allocation)."""
    d = ptr8(dst)  # noqa: F821
    s = ptr8(src)  # noqa: F821
    i = 0
    while i < k:
        d[d0 + i] = s[s0 + i]
        i += 1


# --- the firmware's per-frame and per-tick packing (layouts handed in as offset arrays) ---

_M30 = const(0x3FFFFFFF)  # ticks wrap at 2**30
_H30 = const(0x20000000)
_NJ = const(2)  # protocol.table.N_JOINTS, checked by device.wire
_NC = const(4)  # protocol.table.N_CHANNELS
_CLK_N = const(16)  # buckets of the host clock estimate, a power of two
_CLK_SHIFT = const(12)  # 4096 ms per bucket
_FUTURE_MS = const(50)  # device.wire.FUTURE_MS
_FUTURE_RUN = const(8)  # device.wire.FUTURE_RUN
_SV_VALUE = const(9)  # device.wire.SV_*: 3 + 3 * _NJ
_SV_SESSION = const(11)
_SV_AGE = const(12)
_SV_OLD = const(14)


@micropython.viper
def parse_stream(dec, lay, out):
    """A decoded STREAM into ``out``: seq, t_ms (mod 2**30), valid, meas[], setpoint[], ff[].

    ``lay`` holds the byte offsets of meas, valid, setpoint and ff (from the table);
    the three per-joint fields are signed 16-bit.
    """
    b = ptr8(dec)  # noqa: F821
    L = ptr32(lay)  # noqa: F821
    o = ptr32(out)  # noqa: F821
    o[0] = b[2] | (b[3] << 8)
    o[1] = b[4] | (b[5] << 8) | (b[6] << 16) | ((b[7] & 0x3F) << 24)
    o[2] = b[L[1]]
    k = 0
    while k < 3:
        off = L[0]
        if k == 1:
            off = L[2]
        elif k == 2:
            off = L[3]
        j = 0
        while j < _NJ:
            v = b[off + 2 * j] | (b[off + 2 * j + 1] << 8)
            if v & 0x8000:
                v -= 0x10000
            o[3 + k * _NJ + j] = v
            j += 1
        k += 1
    j = 0
    while j < _NJ:
        o[_SV_AGE + j] = b[L[10] + j]
        j += 1
    o[_SV_SESSION] = b[L[9]] | (b[L[9] + 1] << 8)


@micropython.viper
def host_delay(clk, now: int, ht: int) -> int:
    """This frame's delay beyond the least seen recently, ms; updates the estimate in ``clk``.

    ``clk``: the _CLK_N bucket minima, then the bucket index, its start, the offset and
    a flag (0: no estimate yet). ``now`` is the board's ticks_ms, ``ht`` the frame's
    t_ms mod 2**30. The logic of ``device.wire.host_delay``; every ticks_diff inline
    (a call between viper functions costs more than the arithmetic).
    """
    c = ptr32(clk)  # noqa: F821
    d = (now - ht) & _M30
    if c[_CLK_N + 3] != 0:
        ahead = ((d - c[_CLK_N + 2] + _H30) & _M30) - _H30
        if ahead < 0 - _FUTURE_MS:
            c[_CLK_N + 4] += 1
            if c[_CLK_N + 4] < _FUTURE_RUN:
                return ahead
            c[_CLK_N + 3] = 0
        else:
            c[_CLK_N + 4] = 0
    if c[_CLK_N + 3] == 0:
        i = 0
        while i < _CLK_N:
            c[i] = d
            i += 1
        c[_CLK_N] = 0
        c[_CLK_N + 1] = now
        c[_CLK_N + 2] = d
        c[_CLK_N + 3] = 1
        c[_CLK_N + 4] = 0
        return 0
    el = ((now - c[_CLK_N + 1] + _H30) & _M30) - _H30
    if el >= (1 << _CLK_SHIFT) or el < 0:
        steps = _CLK_N
        if el >= 0:
            steps = el >> _CLK_SHIFT
        if steps >= _CLK_N:
            steps = _CLK_N
            c[_CLK_N + 1] = now
        else:
            c[_CLK_N + 1] = (now + (steps << _CLK_SHIFT) - el) & _M30
        i = c[_CLK_N]
        k = 0
        while k < steps:
            i = (i + 1) & (_CLK_N - 1)
            c[i] = d
            k += 1
        c[_CLK_N] = i
        m = d
        k = 0
        while k < _CLK_N:
            if ((c[k] - m + _H30) & _M30) - _H30 < 0:
                m = c[k]
            k += 1
        c[_CLK_N + 2] = m
    else:
        i = c[_CLK_N]
        if ((d - c[i] + _H30) & _M30) - _H30 < 0:
            c[i] = d
    if ((d - c[_CLK_N + 2] + _H30) & _M30) - _H30 < 0:
        c[_CLK_N + 2] = d
    return ((d - c[_CLK_N + 2] + _H30) & _M30) - _H30


@micropython.viper
def pack_telemetry(fw, seq: int, now: int) -> int:
    """Fill the firmware's TELEMETRY frame, seal it, COBS-encode it into ``fw.tel_wire``.

    ``seq`` and ``now`` (ticks_ms) go in the header; the other fields are the firmware's
    attributes of their names (an attribute load here costs less than an array store
    there). ``fw.tel_lay``: the offsets of last_seq, state, faults, armed_mask, pump, vent,
    pressure, u, error, meas_age_ms, sp_age_ms, rx_bad, rx_refused, overruns, tick_us,
    the frame's size, then the protocol version and the type id;
    ``fw.pres`` what goes on the wire as pressures (NO_PRESSURE included). Returns the
    wire length. Stores inline: a call between viper functions costs more than the store.
    """
    b = fw.tel
    w = fw.tel_wire
    p = ptr8(b)  # noqa: F821
    L = ptr32(fw.tel_lay)  # noqa: F821
    pu = ptr32(fw.pump)  # noqa: F821
    ve = ptr32(fw.vent)  # noqa: F821
    pr = ptr32(fw.pres)  # noqa: F821
    uu = ptr32(fw.u)  # noqa: F821
    er = ptr32(fw.err)  # noqa: F821
    mm = ptr32(fw.meas_ms)  # noqa: F821
    sm = ptr32(fw.sp_ms)  # noqa: F821
    p[0] = L[16]
    p[1] = L[17]
    v = seq
    p[2] = v & 0xFF
    p[3] = (v >> 8) & 0xFF
    p[4] = now & 0xFF
    p[5] = (now >> 8) & 0xFF
    p[6] = (now >> 16) & 0xFF
    p[7] = (now >> 24) & 0xFF
    o = L[0]
    v = int(fw.last_seq)
    p[o] = v & 0xFF
    p[o + 1] = (v >> 8) & 0xFF
    p[L[1]] = int(fw.state)
    o = L[2]
    v = int(fw.faults)
    p[o] = v & 0xFF
    p[o + 1] = (v >> 8) & 0xFF
    p[L[3]] = int(fw.armed)
    ch = 0
    while ch < _NC:
        o = L[4] + 2 * ch
        v = pu[ch]
        p[o] = v & 0xFF
        p[o + 1] = (v >> 8) & 0xFF
        o = L[5] + 2 * ch
        v = ve[ch]
        p[o] = v & 0xFF
        p[o + 1] = (v >> 8) & 0xFF
        o = L[6] + 2 * ch
        v = pr[ch]
        if v > 0xFFFF:
            v = 0xFFFF
        p[o] = v & 0xFF
        p[o + 1] = (v >> 8) & 0xFF
        ch += 1
    sp_age = 0
    j = 0
    while j < _NJ:
        o = L[7] + 2 * j
        v = uu[j]
        p[o] = v & 0xFF
        p[o + 1] = (v >> 8) & 0xFF
        o = L[8] + 2 * j
        v = er[j]
        if v > 32767:
            v = 32767
        elif v < -32768:
            v = -32768
        p[o] = v & 0xFF
        p[o + 1] = (v >> 8) & 0xFF
        o = L[9] + 2 * j
        v = (((now - mm[j] + _H30) & _M30) - _H30) & _M30
        if v > 0xFFFF:
            v = 0xFFFF
        p[o] = v & 0xFF
        p[o + 1] = (v >> 8) & 0xFF
        v = (((now - sm[j] + _H30) & _M30) - _H30) & _M30
        if v > sp_age:
            sp_age = v
        j += 1
    if sp_age > 0xFFFF:
        sp_age = 0xFFFF
    o = L[10]
    p[o] = sp_age & 0xFF
    p[o + 1] = (sp_age >> 8) & 0xFF
    k = 0
    while k < 4:  # rx_bad, rx_refused, overruns (wrapping), tick_us (saturating)
        if k == 0:
            v = int(fw.rx_bad)
        elif k == 1:
            v = int(fw.rx_refused)
        elif k == 2:
            v = int(fw.overruns) & 0xFFFF
        else:
            v = int(fw.tick_us)
            if v > 0xFFFF:
                v = 0xFFFF
        o = L[11 + k]
        p[o] = v & 0xFF
        p[o + 1] = (v >> 8) & 0xFF
        k += 1
    n = L[15]
    c = int(crc16(b, n - 2))
    p[n - 2] = c & 0xFF
    p[n - 1] = (c >> 8) & 0xFF
    m = int(cobs_encode(b, n, w))
    q = ptr8(w)  # noqa: F821
    q[m] = 0
    return m + 1


@micropython.viper
def take_stream(sv, jl, sp, ff, sp_ms, meas, meas_ms, armed: int, delay: int, stamp: int) -> int:
    """Take a parsed STREAM's fields, each on its own merits (``Firmware._on_stream``).

    ``jl``: angle_min[], angle_max[], meas_margin[], timeout_ms[] per joint, then the
    wire limits of meas, setpoint and ff (lo, hi each). Returns the joints whose setpoint
    (bits 0-1) and measurement (bits 2-3) were taken, bit 4: stale on arrival, bit 5: a
    measurement of an armed joint out of range, bits 6-7 the first refused field (1
    setpoint, 2 ff, 3 meas; 0 none) and bit 8 its joint, its raw value in ``sv[9]``.
    """
    s = ptr32(sv)  # noqa: F821
    L = ptr32(jl)  # noqa: F821
    psp = ptr32(sp)  # noqa: F821
    pff = ptr32(ff)  # noqa: F821
    psm = ptr32(sp_ms)  # noqa: F821
    pm = ptr32(meas)  # noqa: F821
    pmm = ptr32(meas_ms)  # noqa: F821
    if delay < 0:
        return 0x400  # from the future: nothing taken
    valid = s[2]
    r = 0
    bad = 0
    beyond = 0
    j = 0
    while j < _NJ:
        if delay >= L[3 * _NJ + j]:
            r |= 0x10  # stale on arrival: this joint takes nothing from it
            j += 1
            continue
        arm = (armed >> j) & 1
        amin = L[j]
        amax = L[_NJ + j]
        v = s[3 + _NJ + j]
        f = s[3 + 2 * _NJ + j]
        if v < L[4 * _NJ + 2] or v > L[4 * _NJ + 3] or (arm and (v < amin or v > amax)):
            if bad == 0:
                bad = 1 | (j << 2)
                s[_SV_VALUE] = v
        elif f < L[4 * _NJ + 4] or f > L[4 * _NJ + 5]:
            if bad == 0:
                bad = 2 | (j << 2)
                s[_SV_VALUE] = f
        else:
            psp[j] = v
            pff[j] = f
            psm[j] = stamp
            r |= 1 << j
        if (valid >> j) & 1:
            m = s[3 + j]
            margin = L[2 * _NJ + j]
            if m < L[4 * _NJ] or m > L[4 * _NJ + 1] or m < amin - margin or m > amax + margin:
                if bad == 0 or (arm and not beyond):
                    bad = 3 | (j << 2)
                    s[_SV_VALUE] = m
                if arm:
                    beyond = 1
            else:
                age = delay + s[_SV_AGE + j]
                if age >= L[3 * _NJ + j]:
                    r |= 0x200  # the sample behind it is too old: not taken
                    s[_SV_OLD] = age
                else:
                    pm[j] = m
                    pmm[j] = (stamp - s[_SV_AGE + j]) & _M30
                    r |= 4 << j
        j += 1
    if beyond:
        r |= 0x20
    return r | (bad << 6)


@micropython.viper
def stale_bits(now: int, armed: int, meas_ms, sp_ms, stale_after, sp, meas, err) -> int:
    """The tick's first step: err[] = sp[] - meas[]; 1 | 2 for an armed joint whose
    measurement | setpoint is older than its ``stale_after`` ms (the STALE_* bits)."""
    pmm = ptr32(meas_ms)  # noqa: F821
    psm = ptr32(sp_ms)  # noqa: F821
    sa = ptr32(stale_after)  # noqa: F821
    psp = ptr32(sp)  # noqa: F821
    pm = ptr32(meas)  # noqa: F821
    pe = ptr32(err)  # noqa: F821
    bits = 0
    j = 0
    while j < _NJ:
        pe[j] = psp[j] - pm[j]
        if (armed >> j) & 1:
            if ((now - pmm[j] + _H30) & _M30) - _H30 > sa[j]:
                bits |= 1
            if ((now - psm[j] + _H30) & _M30) - _H30 > sa[j]:
                bits |= 2
        j += 1
    return bits


@micropython.viper
def order_outputs(pump, vent, out_pump, out_vent, mid_pump, mid_vent) -> int:
    """1 when some output moves towards safe while another moves away: then ``mid_*``
    holds the safe-ward half-step (``Firmware._write``); ``out_*`` takes the new outputs."""
    p = ptr32(pump)  # noqa: F821
    v = ptr32(vent)  # noqa: F821
    lp = ptr32(out_pump)  # noqa: F821
    lv = ptr32(out_vent)  # noqa: F821
    mp = ptr32(mid_pump)  # noqa: F821
    mv = ptr32(mid_vent)  # noqa: F821
    up = 0
    down = 0
    ch = 0
    while ch < _NC:
        if p[ch] > lp[ch] or v[ch] < lv[ch]:
            up = 1
        if p[ch] < lp[ch] or v[ch] > lv[ch]:
            down = 1
        ch += 1
    both = up & down
    ch = 0
    while ch < _NC:
        if both:
            mp[ch] = p[ch] if p[ch] < lp[ch] else lp[ch]
            mv[ch] = v[ch] if v[ch] > lv[ch] else lv[ch]
        lp[ch] = p[ch]
        lv[ch] = v[ch]
        ch += 1
    return both


@micropython.viper
def read_line(ipoll, readinto, one, buf, cap: int, at_start: int) -> int:
    """``device.hal._Link.read_into``: bytes that have arrived, one per poll, up to a 0x00.

    ``ipoll`` and ``readinto`` are the poller's and the stream's methods, bound once by
    the link: looked up per byte, they cost a third of the read on the RP2040.
    """
    b = ptr8(buf)  # noqa: F821
    o = ptr8(one)  # noqa: F821
    n = 0
    while n < cap:
        got = 0
        for _ in ipoll(0):
            got = 1
        if not got:
            break
        r = readinto(one)  # None: a non-blocking stream (a UART) had nothing
        if not r or int(r) != 1:
            break
        c = o[0]
        b[n] = c
        n += 1
        if c == 0:
            break
        if n == 2 and at_start and c == 0x03 and (b[0] == 0x03 or b[0] == 0x0D):
            break
    return n


@micropython.viper
def stream_in(fw, src, k: int, now: int) -> int:
    """One whole STREAM frame ``src[:k]`` (its 0x00 last) taken at once, or -1 untouched.

    The frame of every tick: ``Firmware.rx_bytes`` hands any other chunk (a partial
    frame, another message, a bad frame, an escape's bytes, a STREAM the state refuses)
    to the byte-by-byte path, which changes nothing this has not. Taken, it is decoded
    into ``fw.dec``, aged by ``host_delay`` (its delay left in ``fw.sv[10]``) and its
    fields taken by ``take_stream``, whose result it returns. ``fw.stream_lay``: the
    offsets of meas, valid, setpoint, ff, then the frame's size, type id, protocol
    version and the ARMED and STREAMING state codes.
    """
    if k < 3:
        return -1
    s = ptr8(src)  # noqa: F821
    z = k - 1
    if s[z] != 0 or int(fw.rx_n) != 0 or fw.esc_pending or fw.rx_overflow:
        return -1
    i = 0
    while i < z:
        if s[i] == 0:
            return -1
        i += 1
    if s[1] == 0x03 and (s[0] == 0x03 or s[0] == 0x0D):
        return -1  # maybe the REPL escape: the byte path decides
    L = ptr32(fw.stream_lay)  # noqa: F821
    dec = fw.dec
    if z > int(len(fw.rx)) or int(cobs_decode(src, z, dec)) != L[4]:
        return -1
    d = ptr8(dec)  # noqa: F821
    m = L[4]
    if d[1] != L[5] or d[0] != L[6] or int(crc16(dec, m - 2)) != (d[m - 2] | (d[m - 1] << 8)):
        return -1
    st = int(fw.state)
    if st != L[7] and st != L[8]:
        return -1
    sv = fw.sv
    parse_stream(dec, fw.stream_lay, sv)
    v = ptr32(sv)  # noqa: F821
    if v[2] >= (1 << _NJ) or L[11] == 0 or v[_SV_SESSION] != L[11]:
        return -1
    delay = int(host_delay(fw.clk, now, v[1]))
    v[10] = delay
    return int(
        take_stream(
            sv,
            fw.jl,
            fw.sp,
            fw.ff,
            fw.sp_ms,
            fw.meas,
            fw.meas_ms,
            int(fw.armed),
            delay,
            (now - delay) & _M30,
        )
    )


@micropython.viper
def pwm_write(duties, pump, vent, energised: int):
    """``device.hal.Hardware.write``: ``duties`` are the pump PWMs' then the valve PWMs'
    ``duty_u16`` methods, bound once (a lookup per call costs a fifth of the write), one
    per channel; duties in 0.01 % (vents: how far open) become ``duty_u16`` values."""
    pu = ptr32(pump)  # noqa: F821
    ve = ptr32(vent)  # noqa: F821
    n = int(len(duties)) >> 1
    ch = 0
    while ch < n:
        duties[ch](pu[ch] * 65535 // 10000)
        v = ve[ch]
        if not energised:
            v = 10000 - v
        duties[n + ch](v * 65535 // 10000)
        ch += 1
