"""The board's byte loops and packers: viper where MicroPython emits native code.

``device.wire_viper`` holds them as ``@micropython.viper`` functions (the RP2040,
and any port with a native emitter); where that module cannot be compiled (the
WebAssembly port has no native emitter) or under CPython, the plain twins below
stand in, with the same signatures and results (``tests/device/test_wire.py`` holds
each pair to the same bytes, on the emulated RP2040 too). ``FAST`` says which
were taken (the benchmark and the chip tests read it).

    from device import wire
    n = wire.cobs_decode(rx, rx_n, dec)     # length, or a negative cobs.ERR_* code
    c = wire.crc16(dec, n - 2)
    wire.copy(dst, 0, src, 4, 16)           # dst[0:16] = src[4:20], no slice
    z = wire.find_zero(buf, i, n)           # first 0x00 in buf[i:n], or n
    wire.parse_stream(dec, lay, out)        # a STREAM's fields into an int array
    delay = wire.host_delay(clk, now, ht)   # the host clock estimate (firmware.py)
    n = wire.pack_telemetry(fw, seq, now)   # fw.tel from fw's fields, into fw.tel_wire
    r = wire.take_stream(sv, jl, sp, ff, sp_ms, meas, meas_ms, armed, delay, stamp)
    bits = wire.stale_bits(now, armed, meas_ms, sp_ms, stale_after, sp, meas, err)
    both = wire.order_outputs(pump, vent, out_pump, out_vent, mid_pump, mid_vent)
    k = wire.read_line(ipoll, readinto, one, buf, cap, at_start)  # bound methods
    r = wire.stream_in(fw, src, k, now)     # a whole STREAM frame taken at once, or -1
    wire.pwm_write(duties, pump, vent, energised)  # pump PWMs' duty_u16, then valves'

The arrays are ``array('i')``: the viper code reads them as 32-bit words.
"""

from protocol import table

CLK_N = 16  # the host clock estimate's buckets: minima, then index, start, offset, flag
CLK_SIZE = CLK_N + 5  # ... and the count of frames from the future in a row
# A frame whose t_ms puts it more than FUTURE_MS earlier than the fastest recent frame
# (from the future, by the estimate) is refused and leaves the estimate alone; FUTURE_RUN
# of them in a row (the host clock stepped forward) rebuild it from the last.
FUTURE_MS = 50
FUTURE_RUN = 8
# A STREAM parsed (``parse_stream``) into ``sv``: seq, t_ms, valid, meas[], setpoint[],
# ff[], a refused value, the delay, the session, meas_age[], a refused age.
SV_VALUE = 3 + 3 * table.N_JOINTS
SV_DELAY = SV_VALUE + 1
SV_SESSION = SV_VALUE + 2
SV_AGE = SV_VALUE + 3
SV_OLD = SV_AGE + table.N_JOINTS
SV_SIZE = SV_OLD + 1

try:
    from device.wire_viper import (
        cobs_decode,
        cobs_encode,
        copy,
        crc16,
        find_zero,
        host_delay,
        order_outputs,
        pack_telemetry,
        parse_stream,
        pwm_write,
        read_line,
        stale_bits,
        stream_in,
        take_stream,
    )

    FAST = True
except (ImportError, SyntaxError):  # no native emitter here, or CPython
    from device.ticks import ticks_add, ticks_diff
    from protocol.cobs import decode_into as cobs_decode
    from protocol.cobs import encode_into as cobs_encode
    from protocol.codec import crc16

    FAST = False
    _NJ = table.N_JOINTS
    _NC = table.N_CHANNELS
    _M30 = 0x3FFFFFFF

    def copy(dst, d0, src, s0, k):
        for i in range(k):
            dst[d0 + i] = src[s0 + i]

    def find_zero(buf, i, n):
        while i < n:
            if buf[i] == 0:
                return i
            i += 1
        return n

    def _i16(b, o):
        v = b[o] | (b[o + 1] << 8)
        return v - 0x10000 if v & 0x8000 else v

    def parse_stream(dec, lay, out):
        out[0] = dec[2] | (dec[3] << 8)
        out[1] = dec[4] | (dec[5] << 8) | (dec[6] << 16) | ((dec[7] & 0x3F) << 24)
        out[2] = dec[lay[1]]
        for j in range(_NJ):  # (no tuple or enumerate: they would allocate)
            out[3 + j] = _i16(dec, lay[0] + 2 * j)
            out[3 + _NJ + j] = _i16(dec, lay[2] + 2 * j)
            out[3 + 2 * _NJ + j] = _i16(dec, lay[3] + 2 * j)
            out[SV_AGE + j] = dec[lay[10] + j]
        out[SV_SESSION] = dec[lay[9]] | (dec[lay[9] + 1] << 8)

    def host_delay(clk, now, ht):
        d = (now - ht) & _M30
        if clk[CLK_N + 3]:
            ahead = ticks_diff(d, clk[CLK_N + 2])
            if ahead < -FUTURE_MS:
                clk[CLK_N + 4] += 1
                if clk[CLK_N + 4] < FUTURE_RUN:
                    return ahead
                clk[CLK_N + 3] = 0  # a run of them: the host clock stepped; rebuild
            else:
                clk[CLK_N + 4] = 0
        if not clk[CLK_N + 3]:
            for i in range(CLK_N):
                clk[i] = d
            clk[CLK_N] = 0
            clk[CLK_N + 1] = now
            clk[CLK_N + 2] = d
            clk[CLK_N + 3] = 1
            clk[CLK_N + 4] = 0
            return 0
        el = ticks_diff(now, clk[CLK_N + 1])
        if el >= 4096 or el < 0:
            steps = el // 4096 if el >= 0 else CLK_N
            if steps >= CLK_N:
                steps = CLK_N
                clk[CLK_N + 1] = now
            else:
                clk[CLK_N + 1] = ticks_add(now, steps * 4096 - el)  # old start + steps
            i = clk[CLK_N]
            for _ in range(steps):
                i = (i + 1) & (CLK_N - 1)
                clk[i] = d
            clk[CLK_N] = i
            m = d
            for k in range(CLK_N):
                if ticks_diff(clk[k], m) < 0:
                    m = clk[k]
            clk[CLK_N + 2] = m
        elif ticks_diff(d, clk[clk[CLK_N]]) < 0:
            clk[clk[CLK_N]] = d
        if ticks_diff(d, clk[CLK_N + 2]) < 0:
            clk[CLK_N + 2] = d
        return ticks_diff(d, clk[CLK_N + 2])

    def _put(b, o, v):
        v &= 0xFFFF
        b[o] = v & 0xFF
        b[o + 1] = v >> 8

    def _sat(v):
        return v if v < 0xFFFF else 0xFFFF

    def pack_telemetry(fw, seq, now):
        b = fw.tel
        lay = fw.tel_lay
        b[0] = lay[16]
        b[1] = lay[17]
        _put(b, 2, seq)
        for k in range(4):
            b[4 + k] = (now >> (8 * k)) & 0xFF
        _put(b, lay[0], fw.last_seq)
        b[lay[1]] = fw.state
        _put(b, lay[2], fw.faults)
        b[lay[3]] = fw.armed
        for ch in range(_NC):
            _put(b, lay[4] + 2 * ch, fw.pump[ch])
            _put(b, lay[5] + 2 * ch, fw.vent[ch])
            _put(b, lay[6] + 2 * ch, _sat(fw.pres[ch]))
        sp_age = 0
        for j in range(_NJ):
            _put(b, lay[7] + 2 * j, fw.u[j])
            e = fw.err[j]
            _put(b, lay[8] + 2 * j, 32767 if e > 32767 else (-32768 if e < -32768 else e))
            _put(b, lay[9] + 2 * j, _sat(ticks_diff(now, fw.meas_ms[j]) & _M30))
            a = ticks_diff(now, fw.sp_ms[j]) & _M30
            if a > sp_age:
                sp_age = a
        _put(b, lay[10], _sat(sp_age))
        _put(b, lay[11], fw.rx_bad)
        _put(b, lay[12], fw.rx_refused)
        _put(b, lay[13], fw.overruns)
        _put(b, lay[14], _sat(fw.tick_us))
        n = lay[15]
        c = crc16(b, n - 2)
        b[n - 2] = c & 0xFF
        b[n - 1] = c >> 8
        w = fw.tel_wire
        m = cobs_encode(b, n, w)
        w[m] = 0
        return m + 1

    def take_stream(sv, jl, sp, ff, sp_ms, meas, meas_ms, armed, delay, stamp):
        if delay < 0:
            return 0x400  # from the future: nothing taken
        valid = sv[2]
        r = 0
        bad = 0
        beyond = False
        for j in range(_NJ):
            if delay >= jl[3 * _NJ + j]:
                r |= 0x10
                continue
            arm = (armed >> j) & 1
            amin = jl[j]
            amax = jl[_NJ + j]
            v = sv[3 + _NJ + j]
            f = sv[3 + 2 * _NJ + j]
            if v < jl[4 * _NJ + 2] or v > jl[4 * _NJ + 3] or (arm and (v < amin or v > amax)):
                if not bad:
                    bad = 1 | (j << 2)
                    sv[SV_VALUE] = v
            elif f < jl[4 * _NJ + 4] or f > jl[4 * _NJ + 5]:
                if not bad:
                    bad = 2 | (j << 2)
                    sv[SV_VALUE] = f
            else:
                sp[j] = v
                ff[j] = f
                sp_ms[j] = stamp
                r |= 1 << j
            if (valid >> j) & 1:
                m = sv[3 + j]
                margin = jl[2 * _NJ + j]
                lo = jl[4 * _NJ]
                if m < lo or m > jl[4 * _NJ + 1] or m < amin - margin or m > amax + margin:
                    if not bad or (arm and not beyond):
                        bad = 3 | (j << 2)
                        sv[SV_VALUE] = m
                    if arm:
                        beyond = True
                else:
                    age = delay + sv[SV_AGE + j]
                    if age >= jl[3 * _NJ + j]:
                        r |= 0x200  # the sample behind it is too old: not taken
                        sv[SV_OLD] = age
                    else:
                        meas[j] = m
                        meas_ms[j] = ticks_add(stamp, -sv[SV_AGE + j])
                        r |= 4 << j
        if beyond:
            r |= 0x20
        return r | (bad << 6)

    def stale_bits(now, armed, meas_ms, sp_ms, stale_after, sp, meas, err):
        bits = 0
        for j in range(_NJ):
            err[j] = sp[j] - meas[j]
            if (armed >> j) & 1:
                if ticks_diff(now, meas_ms[j]) > stale_after[j]:
                    bits |= 1
                if ticks_diff(now, sp_ms[j]) > stale_after[j]:
                    bits |= 2
        return bits

    def order_outputs(pump, vent, out_pump, out_vent, mid_pump, mid_vent):
        up = False
        down = False
        for ch in range(_NC):
            if pump[ch] > out_pump[ch] or vent[ch] < out_vent[ch]:
                up = True
            if pump[ch] < out_pump[ch] or vent[ch] > out_vent[ch]:
                down = True
        both = up and down
        for ch in range(_NC):
            if both:
                mid_pump[ch] = min(pump[ch], out_pump[ch])
                mid_vent[ch] = max(vent[ch], out_vent[ch])
            out_pump[ch] = pump[ch]
            out_vent[ch] = vent[ch]
        return 1 if both else 0

    def stream_in(fw, src, k, now):
        if k < 3:
            return -1
        z = k - 1
        if src[z] != 0 or fw.rx_n or fw.esc_pending or fw.rx_overflow:
            return -1
        if find_zero(src, 0, z) != z:
            return -1
        if src[1] == 0x03 and (src[0] == 0x03 or src[0] == 0x0D):
            return -1
        lay = fw.stream_lay
        dec = fw.dec
        m = lay[4]
        if z > len(fw.rx) or cobs_decode(src, z, dec) != m:
            return -1
        if dec[1] != lay[5] or dec[0] != lay[6]:
            return -1
        if crc16(dec, m - 2) != dec[m - 2] | (dec[m - 1] << 8):
            return -1
        if fw.state != lay[7] and fw.state != lay[8]:
            return -1
        sv = fw.sv
        parse_stream(dec, lay, sv)
        if sv[2] >= (1 << _NJ) or sv[SV_SESSION] != lay[11] or not lay[11]:
            return -1
        delay = host_delay(fw.clk, now, sv[1])
        sv[SV_DELAY] = delay
        stamp = ticks_add(now, -delay)
        return take_stream(
            sv, fw.jl, fw.sp, fw.ff, fw.sp_ms, fw.meas, fw.meas_ms, fw.armed, delay, stamp
        )

    def pwm_write(duties, pump, vent, energised):
        n = len(duties) >> 1
        for ch in range(n):
            duties[ch](pump[ch] * 65535 // 10000)
            v = vent[ch]
            duties[n + ch]((v if energised else 10000 - v) * 65535 // 10000)

    def read_line(ipoll, readinto, one, buf, cap, at_start):
        n = 0
        while n < cap:
            got = False
            for _ in ipoll(0):  # ipoll reuses its result: no allocation
                got = True
            if not got or readinto(one) != 1:
                break
            c = one[0]
            buf[n] = c
            n += 1
            if c == 0:
                break
            if n == 2 and at_start and c == 0x03 and (buf[0] == 0x03 or buf[0] == 0x0D):
                break
        return n


if table.N_JOINTS != 2 or table.N_CHANNELS != 4:
    raise ImportError("device.wire_viper is laid out for 2 joints and 4 channels")
