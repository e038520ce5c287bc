"""Codec figures: host encode/decode time, bytes per frame, UART frame-rate ceilings, board cost.

Prints one table; not a test. Times are medians of several runs of N
iterations each (per-frame time = run time / N), so one noisy run does not
move them. The host codec is timed twice: the shared ``protocol.codec`` (what
the board runs; the host used it until ``host.link.fastcodec``) and the
host's precompiled ``host.link.fastcodec``, which gives the same bytes.

    python bench/bench_codec.py
    python bench/bench_codec.py --iterations 5000 --runs 9
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from host.link import fastcodec
from protocol import cobs as pure_cobs
from protocol import codec, table
from tests.golden.make_frames import SAMPLES

BITS_PER_BYTE = 10  # UART 8N1: start bit, 8 data bits, stop bit
BAUDS = (115200, 921600)

# One control tick's data, physical units (what the host hands the codec).
STREAM_FIELDS = {
    "session": 0xA5C3,
    "meas": (1.2345, 0.6789),
    "valid": 3,
    "setpoint": (1.3, 0.7),
    "ff": (0.0, 0.0),
    "meas_age": (12, 12),
}
# A busy TELEMETRY frame in wire units (what the board fills in): the golden vector's.
TELEMETRY_RAW = SAMPLES["TELEMETRY"]


def per_call_us(fn: Callable[[], Any], iterations: int, runs: int) -> float:
    """Median over ``runs`` of the mean time of one ``fn()`` call, in microseconds."""
    fn()  # warm caches and lazy imports outside the timing
    samples = []
    for _ in range(runs):
        t0 = time.perf_counter_ns()
        for _ in range(iterations):
            fn()
        samples.append((time.perf_counter_ns() - t0) / iterations / 1000.0)
    return statistics.median(samples)


def host_codec_us(impl: Any, iterations: int, runs: int) -> dict[str, float]:
    """Encode, decode and both for one STREAM frame, and decode of one TELEMETRY, in µs.

    ``impl`` is a module with ``encode_frame`` and ``decode_frame``.
    """
    wire = codec.encode_frame("STREAM", 1, 0, STREAM_FIELDS)
    tel = codec.encode_frame("TELEMETRY", 1, 0, TELEMETRY_RAW, raw=True)
    encode_frame, decode_frame = impl.encode_frame, impl.decode_frame
    if encode_frame("STREAM", 1, 0, STREAM_FIELDS) != wire or decode_frame(
        tel[:-1]
    ) != codec.decode_frame(tel[:-1]):
        raise SystemExit("%s disagrees with protocol.codec" % impl.__name__)

    def encode() -> bytes:
        return encode_frame("STREAM", 1, 0, STREAM_FIELDS)

    def decode() -> codec.Frame:
        return decode_frame(wire[:-1])

    def both() -> codec.Frame:
        return decode_frame(encode_frame("STREAM", 1, 0, STREAM_FIELDS)[:-1])

    def decode_tel() -> codec.Frame:
        return decode_frame(tel[:-1])

    return {
        "STREAM encode_frame": per_call_us(encode, iterations, runs),
        "STREAM decode_frame": per_call_us(decode, iterations, runs),
        "STREAM encode + decode": per_call_us(both, iterations, runs),
        "TELEMETRY decode_frame": per_call_us(decode_tel, iterations, runs),
    }


def board_proxy_us(iterations: int, runs: int) -> dict[str, float]:
    """The board's pure-Python hot paths, timed under CPython (a relative cost, not rp2 µs)."""
    tel = codec.BY_NAME["TELEMETRY"]
    buf = bytearray(codec.encode_payload("TELEMETRY", 1, 0, TELEMETRY_RAW, raw=True))
    out = bytearray(tel.size + 2)
    stream = codec.encode_frame("STREAM", 1, 0, STREAM_FIELDS)[:-1]
    dec = bytearray(codec.MAX_FRAME)

    def seal() -> None:
        codec.seal(buf, tel.size)

    def encode_into() -> int:
        return pure_cobs.encode_into(buf, tel.size, out)

    def both() -> int:
        codec.seal(buf, tel.size)
        return pure_cobs.encode_into(buf, tel.size, out)

    def receive() -> int:
        n = pure_cobs.decode_into(stream, len(stream), dec)
        return codec.frame_error(dec, n)

    return {
        "TELEMETRY crc16 (codec.seal)": per_call_us(seal, iterations, runs),
        "TELEMETRY cobs.encode_into": per_call_us(encode_into, iterations, runs),
        "TELEMETRY crc16 + encode_into": per_call_us(both, iterations, runs),
        "STREAM cobs.decode_into + frame_error": per_call_us(receive, iterations, runs),
    }


def wire_sizes() -> dict[str, int]:
    """Bytes on the wire per frame: COBS-encoded, delimiter included."""
    return {
        "STREAM": len(codec.encode_frame("STREAM", 1, 0, STREAM_FIELDS)),
        "TELEMETRY": len(codec.encode_frame("TELEMETRY", 1, 0, TELEMETRY_RAW, raw=True)),
    }


def max_rate_hz(frame_bytes: int, baud: int) -> float:
    """Frames per second a UART at ``baud`` can carry in one direction."""
    return baud / BITS_PER_BYTE / frame_bytes


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--iterations", type=int, default=2000, help="calls per run (default 2000)")
    p.add_argument("--runs", type=int, default=7, help="runs; the median is printed (default 7)")
    args = p.parse_args(argv)
    n, runs = args.iterations, args.runs

    default_cobs = codec._cobs
    c_name = getattr(default_cobs, "__name__", "?")
    host_fast = host_codec_us(fastcodec, n, runs)
    host_c = host_codec_us(codec, n, runs)
    codec._cobs = pure_cobs  # the shared codec with the board's pure-Python COBS
    try:
        host_pure = host_codec_us(codec, n, runs)
    finally:
        codec._cobs = default_cobs
    board = board_proxy_us(n, runs)
    sizes = wire_sizes()

    print(
        "protocol v%d, hash 0x%08x; %s %s; median of %d runs x %d calls"
        % (
            table.PROTOCOL_VERSION,
            codec.protocol_hash(),
            platform.python_implementation(),
            platform.python_version(),
            runs,
            n,
        )
    )
    print()
    print(
        "%-42s %14s %14s %14s"
        % ("host codec, per frame", "fastcodec", "codec, C cobs", "codec, py cobs")
    )
    if c_name == pure_cobs.__name__:
        print("  (the cobs C extension is not installed: every column uses protocol.cobs)")
    for k in host_c:
        print("  %-40s %11.2f us %11.2f us %11.2f us" % (k, host_fast[k], host_c[k], host_pure[k]))
    print()
    print("%-42s %14s" % ("bytes on the wire (COBS + 0x00)", "bytes"))
    for k, v in sizes.items():
        print("  %-40s %14d" % (k, v))
    print()
    s, t = sizes["STREAM"], sizes["TELEMETRY"]
    rows = [
        ("STREAM alone (host -> board)", s),
        ("TELEMETRY alone (board -> host)", t),
        ("one of each per tick, full duplex", max(s, t)),
        ("one of each per tick, one shared line", s + t),
    ]
    print(
        "%-42s %14s %14s"
        % (
            "max frame rate, UART %d bits/byte" % BITS_PER_BYTE,
            "%d baud" % BAUDS[0],
            "%d baud" % BAUDS[1],
        )
    )
    for label, nbytes in rows:
        print(
            "  %-40s %12.0f/s %12.0f/s"
            % (label, max_rate_hz(nbytes, BAUDS[0]), max_rate_hz(nbytes, BAUDS[1]))
        )
    print()
    print("%-42s %14s" % ("board-side proxy, pure Python on CPython", "per frame"))
    for k, us in board.items():
        print("  %-40s %11.2f us" % (k, us))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
