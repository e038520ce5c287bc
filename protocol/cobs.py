"""Consistent Overhead Byte Stuffing, in the Python subset MicroPython runs.

``encode``/``decode`` have the API of the PyPI ``cobs`` package
(``cobs.cobs.encode``/``decode``, same bytes, same ``DecodeError``), so the
two are interchangeable: the host uses the C extension, the board uses this.
``encode_into``/``decode_into`` work on preallocated buffers and allocate
nothing, for the board's control tick; they return a length, or a negative
error code instead of raising.

    >>> encode(b"\\x11\\x00\\x22")
    b'\\x02\\x11\\x02\\x22'
"""

# Error codes returned by decode_into (never raised there, so no allocation).
ERR_ZERO = -1  # a zero byte inside the encoded data
ERR_SHORT = -2  # a length code points past the end of the input
ERR_OVERFLOW = -3  # the output buffer is too small


class DecodeError(ValueError):
    """Not a valid COBS encoding."""


def encoded_size(n):
    """Worst-case encoded length of ``n`` bytes (exact when ``n`` < 254)."""
    return n + 1 + n // 254


def encode_into(src, n, dst):
    """Encode ``src[:n]`` into ``dst``; return the encoded length."""
    code_i = 0
    out = 1
    code = 1
    full = False  # the last block was closed because it reached 254 bytes
    for i in range(n):
        b = src[i]
        full = False
        if b == 0:
            dst[code_i] = code
            code_i = out
            out += 1
            code = 1
        else:
            dst[out] = b
            out += 1
            code += 1
            if code == 0xFF:
                dst[code_i] = code
                code_i = out
                out += 1
                code = 1
                full = True
    if full:
        # A 254-byte block that ends the input needs no trailing code byte.
        return out - 1
    dst[code_i] = code
    return out


def decode_into(src, n, dst):
    """Decode ``src[:n]`` into ``dst``; return the length or a negative ERR_* code."""
    i = 0
    out = 0
    cap = len(dst)
    while i < n:
        code = src[i]
        if code == 0:
            return ERR_ZERO
        i += 1
        end = i + code - 1
        stop = end if end < n else n
        while i < stop:
            b = src[i]
            if b == 0:
                return ERR_ZERO
            if out >= cap:
                return ERR_OVERFLOW
            dst[out] = b
            out += 1
            i += 1
        if end > n:
            return ERR_SHORT
        if i < n and code < 0xFF:
            if out >= cap:
                return ERR_OVERFLOW
            dst[out] = 0
            out += 1
    return out


_MESSAGES = {
    ERR_ZERO: "zero byte found in input",
    ERR_SHORT: "not enough input bytes for length code",
}


def encode(data):
    """COBS-encode ``data`` (bytes-like); the result contains no zero byte."""
    n = len(data)
    dst = bytearray(encoded_size(n))
    m = encode_into(data, n, dst)
    return bytes(dst[:m])


def decode(data):
    """Decode COBS ``data`` (without the 0x00 delimiter); raise DecodeError if invalid."""
    n = len(data)
    dst = bytearray(n)
    m = decode_into(data, n, dst)
    if m < 0:
        raise DecodeError(_MESSAGES[m])
    return bytes(dst[:m])
