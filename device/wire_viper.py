"""The wire's byte loops in ``@micropython.viper``: native code over raw pointers.

Imported only through ``device.wire``, which falls back to the plain twins in
``device.wire_plain`` where MicroPython has no native emitter (the WebAssembly
port: ``SyntaxError: invalid micropython decorator``) or under CPython. Each
function has the twin's signature and gives the same result byte for byte
(``tests/test_wire.py`` compares them on golden vectors and fuzzed frames, on
the emulated RP2040 too). On the RP2040 a CRC over a STREAM costs about 13 us
here against 331 us through the table in Python (``bench/bench_rp2040.py``).

Viper ints are machine words: every value here is a byte, a 16-bit CRC or an
index below 256, so none can overflow. No division: the Cortex-M0+ has none.

    n = cobs_decode(rx, rx_n, dec)      # length, or a negative cobs.ERR_* code
    ok = crc16(dec, n - 2) == dec[n - 2] | dec[n - 1] << 8
"""

from array import array

import micropython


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
