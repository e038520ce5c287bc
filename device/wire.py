"""The wire's byte loops for the board: viper where MicroPython emits native code.

``device.wire_viper`` holds them as ``@micropython.viper`` functions (the RP2040,
and any port with a native emitter); where that module cannot be compiled (the
WebAssembly port has no native emitter) or under CPython, the plain twins of
``protocol.cobs`` and ``protocol.codec`` stand in, with the same signatures and
results. ``FAST`` says which were taken (the benchmark and the chip tests read it).

    from device import wire
    n = wire.cobs_decode(rx, rx_n, dec)     # length, or a negative cobs.ERR_* code
    c = wire.crc16(dec, n - 2)
    wire.copy(dst, 0, src, 4, 16)           # dst[0:16] = src[4:20], no slice
    z = wire.find_zero(buf, i, n)           # first 0x00 in buf[i:n], or n
"""

try:
    from device.wire_viper import cobs_decode, cobs_encode, copy, crc16, find_zero

    FAST = True
except (ImportError, SyntaxError):  # no native emitter here, or CPython
    from protocol.cobs import decode_into as cobs_decode  # noqa: F401 -- the twins
    from protocol.cobs import encode_into as cobs_encode  # noqa: F401
    from protocol.codec import crc16  # noqa: F401

    def copy(dst, d0, src, s0, k):
        for i in range(k):
            dst[d0 + i] = src[s0 + i]

    def find_zero(buf, i, n):
        while i < n:
            if buf[i] == 0:
                return i
            i += 1
        return n

    FAST = False
