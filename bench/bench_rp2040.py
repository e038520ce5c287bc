"""The firmware's cost on its own processor: the emulated RP2040 (host.chip), per law and file kind.

For each control law (``paper``: the rig's PD, CONFIG ``ctl_kind`` 0; ``improved``:
``ctl_kind`` 1, both from ``config_fields`` of the paper rig) and each file set
(``.py``, which the board compiles at import, and ``.mpy``, what ``softwear flash``
installs), the committed MicroPython image boots on ``rp2040js`` with the
manifest's files and ``bench/rp2040_period.py``. Over its USB CDC the host sends
HELLO, CONFIG and ARM, then one STREAM every 10 ms of chip time; the board's side
times each period's parts as ``device/main.py``'s loop runs them: the receive of the
STREAM through ``hal.open_link``'s link (``receive_us``), the tick with the
TELEMETRY encode (``tick_us``) and the TELEMETRY written to the USB line as
packets. Printed per law and kind, as medians of the periods kept:

- ``per_period_us``: receive + tick + write, in us and as % of the 10 ms period;
- ``alloc_bytes_per_period``: ``gc.mem_alloc()`` over all periods (10,000 by default
  from ``.mpy``, 2,000 from ``.py``: the same bytecode, compiled on the board, and the
  whole bench then keeps to about 10 minutes);
- ``gc_collect_us``: the median of five ``gc.collect()`` with the firmware live;
- ``free_heap_bytes``: ``gc.mem_free()`` after the firmware's import, collected.

Then the real ``device/main.py`` boots (GP15 high, ``.mpy``): its HELLO_REPLY's
``tick_capacity_hz`` (the boot probe), and if its CONFIG takes the paper rig's
100 Hz, 2 s of streaming with TELEMETRY's own ``tick_us`` and spacing. Last,
pystone (``bench/pystone.py``) on a fresh chip of the same kind, next to the published
900 to 1,200 per second of a real RP2040 (MicroPython, 125 MHz): ``factor`` is the chip's
pystones over 900, the slow end, so that a figure times the factor is what a real
Pico would take at most (rp2040js counts no flash wait states, so it runs fast).

    python bench/bench_rp2040.py                 # the table (about 4 to 10 min)
    python bench/bench_rp2040.py --periods 1000  # quicker, fewer periods for allocation
    python bench/bench_rp2040.py --json          # {"pystone_per_s", "factor", "tick_capacity_hz", "laws"}
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from host.campaign.controllers import rig_for  # noqa: E402
from host.chip import Chip, ChipError, RawRepl, build_image, check_setup, manifest_files  # noqa: E402
from host.link.configure import config_fields  # noqa: E402
from host.rig import load_rig  # noqa: E402
from protocol import codec  # noqa: E402

PERIOD_US = 10_000  # the paper rig's 100 Hz
PUBLISHED_PYSTONES = (900, 1200)  # a real RP2040 under MicroPython at 125 MHz, per second
FIGURES = (
    "per_period_us",
    "receive_us",
    "tick_us",
    "alloc_bytes_per_period",
    "gc_collect_us",
    "free_heap_bytes",
)
LAWS = ("paper", "improved")  # controller names (host.campaign.controllers)
KINDS = ("py", "mpy")
_NS = 1_000_000  # ns per ms
_T0 = time.perf_counter()
_say_lock = threading.Lock()


def say(text: str) -> None:
    """A progress line on stderr, with the wall time so far."""
    with _say_lock:
        print(f"[{time.perf_counter() - _T0:6.1f} s] {text}", file=sys.stderr, flush=True)


class Wire:
    """A chip's USB line in frames: send them stamped with chip time, collect what comes back."""

    def __init__(self, chip: Chip) -> None:
        self.chip = chip
        self.seq = 0
        self.raw = bytearray()
        self.decoder = codec.FrameDecoder()
        self.frames: list[tuple[int, codec.Frame]] = []  # (chip ns at arrival, frame)
        self.telemetry = 0  # TELEMETRY frames received
        self.session = 0  # HELLO_REPLY's

    def send(self, name: str, fields: dict[str, Any]) -> int:
        self.seq = (self.seq + 1) & 0xFFFF
        t_ms = (self.chip.now_ns // _NS) & 0xFFFFFFFF  # the host's clock: the chip's, here
        names = {f.name for f in codec.BY_NAME[name].fields}
        if "session" in names:  # every command but HELLO, PING and DISARM: HELLO_REPLY's
            fields = {"session": self.session, **fields}
        if "meas_age" in names:
            fields = {"meas_age": (0,) * codec.table.N_JOINTS, **fields}
        self.chip.write(codec.encode_frame(name, self.seq, t_ms, fields))
        return self.seq

    def run_until_ns(self, t_ns: int) -> None:
        result = self.chip.run_until_ns(t_ns)
        self.chip.read()  # taken from the run's result instead
        self.raw += result.usb
        for item in self.decoder.feed(result.usb):
            if not isinstance(item, codec.ProtocolError):  # text, padding
                self.frames.append((result.t_ns, item))
                self.telemetry += item.msg == "TELEMETRY"
                if item.msg == "HELLO_REPLY" and item.fields["session"]:
                    self.session = item.fields["session"]

    def run_us(self, us: int) -> None:
        self.run_until_ns(self.chip.now_ns + us * 1000)

    def wait(self, pred: Any, timeout_us: int, step_us: int = 1000) -> codec.Frame | None:
        """Run until a frame after the present matches ``pred``; None after ``timeout_us``."""
        start = len(self.frames)
        end = self.chip.now_ns + timeout_us * 1000
        while True:
            for _t, f in self.frames[start:]:
                if pred(f):
                    return f
            start = len(self.frames)
            if self.chip.now_ns >= end:
                return None
            self.run_us(step_us)

    def wait_text(
        self,
        marker: bytes,
        timeout_us: int,
        step_us: int = 2000,
        start: int = 0,
        fail: bytes | None = None,
    ) -> int:
        """Run until ``marker`` is in the raw output (from ``start`` on); its offset.

        ChipError after ``timeout_us`` of chip time, or once ``fail`` is there instead."""
        end = self.chip.now_ns + timeout_us * 1000
        while (at := self.raw.find(marker, start)) < 0:
            if fail is not None and (bad := self.raw.find(fail, start)) >= 0:
                self.run_us(100_000)  # the rest of the traceback
                text = bytes(self.raw[bad:]).decode(errors="replace")
                raise ChipError(f"the board raised:\n{text}")
            if self.chip.now_ns >= end:
                tail = bytes(self.raw[-300:])
                raise ChipError(f"no {marker!r} within {timeout_us} us of chip time: {tail!r}")
            self.run_us(step_us)
        return at

    def reply(self, name: str, fields: dict[str, Any], expect: str) -> codec.Frame:
        """Send a command and wait (1 s of chip time) for ``expect`` or an ERROR about it."""
        seq = self.send(name, fields)
        type_id = codec.BY_NAME[name].type_id
        frame = self.wait(
            lambda f: (
                f.msg == expect
                or (
                    f.msg == "ERROR"
                    and f.fields["ref_seq"] == seq
                    and f.fields["ref_type"] == type_id
                )
            ),
            1_000_000,
        )
        if frame is None:
            raise ChipError(f"no {expect} to {name} within 1 s of chip time")
        if frame.msg == "ERROR":
            code = codec.ERROR_NAMES.get(frame.fields["code"], frame.fields["code"])
            raise ChipError(f"the board refused {name}: {code} (value {frame.fields['value']})")
        return frame


def hello_fields() -> dict[str, Any]:
    return {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}


def stream_fields(k: int) -> dict[str, Any]:
    """Period ``k``'s STREAM: a slow sine on both setpoints, the measurement lagging it."""
    s = 0.15 * math.sin(2 * math.pi * k / 300)
    m = 0.15 * math.sin(2 * math.pi * (k - 10) / 300)
    return {
        "meas": (0.8 + m, 0.6 + m),
        "valid": 3,
        "setpoint": (0.8 + s, 0.6 + s),
        "ff": (2.0, 1.0),
    }


def law_config(law: str) -> dict[str, Any]:
    """CONFIG for ``law`` on the paper rig, as the host sends it (physical units)."""
    return config_fields(rig_for(law, load_rig(None)))


def setup_board(wire: Wire, law: str) -> None:
    wire.reply("HELLO", hello_fields(), "HELLO_REPLY")
    wire.reply("CONFIG", law_config(law), "CONFIG_REPLY")
    wire.reply("ARM", {"joint_mask": 3}, "ACK")


def stream_periods(wire: Wire, n: int, label: str = "") -> int:
    """One STREAM per period for ``n`` periods, each once the board answered the last one.

    A STREAM goes out every 10 ms of chip time; when the board's TELEMETRY for the
    last one has not come by then, the next waits for it (up to 0.5 s), so that every
    period receives exactly one frame however long it takes. Returns how many waited.
    """
    t = wire.chip.now_ns
    late = 0
    last_say = time.perf_counter()
    for k in range(n):
        before = wire.telemetry
        wire.send("STREAM", stream_fields(k))
        t += PERIOD_US * 1000
        wire.run_until_ns(t)
        if wire.telemetry == before:
            deadline = t + 500 * _NS
            while wire.telemetry == before:
                if wire.chip.now_ns >= deadline:
                    raise ChipError(f"{label}: no TELEMETRY for the STREAM of period {k}")
                wire.run_us(1000)
            late += 1
            t = wire.chip.now_ns
        if len(wire.frames) > 2000:
            del wire.frames[:-100]
        if label and time.perf_counter() - last_say > 30:
            last_say = time.perf_counter()
            say(f"{label}: period {k + 1} of {n}")
    return late


# ------------------------------------------------------------------ the harness on the chip


def harness_image(kind: str, build: Path) -> bytes:
    extra = {"bench_period.py": (ROOT / "bench" / "rp2040_period.py").read_bytes()}
    return build_image(manifest_files(compiled=kind == "mpy", build=build, extra=extra))


def measure_law(wire: Wire, law: str, periods: int, keep: int, label: str) -> dict[str, Any]:
    """One law on a chip at the raw REPL: the harness's run(), driven period by period."""
    # gc.mem_alloc() walks the heap (about 8 ms here): once per 500 periods
    window = min(500, periods)
    wire.raw.clear()
    wire.frames.clear()
    wire.decoder = codec.FrameDecoder()
    wire.chip.write(
        f"import bench_period\nbench_period.run({periods}, {keep}, {window})\n".encode() + b"\x04"
    )
    # a .py set compiles the firmware first
    wire.wait_text(b"@@READY", 30_000_000, fail=b"Traceback (most recent call last)")
    setup_board(wire, law)
    late = stream_periods(wire, periods, label=label)
    # the result's text, then the raw REPL's end of output and of errors (\x04, \x04>);
    # TELEMETRY before it may hold those bytes too
    start = wire.wait_text(b"@@RESULT ", 10_000_000, fail=b"Traceback (most recent call last)")
    at = wire.wait_text(b"\x04>", 30_000_000, start=start)
    out = bytes(wire.raw[start:at])
    end = out.find(b"\x04")
    errors = out[end + 1 :].decode(errors="replace").strip()
    if errors:
        raise ChipError(f"{label}: the board raised:\n{errors}")
    lines = out[:end].decode().split("\r\n")
    result: dict[str, Any] = json.loads(lines[0].removeprefix("@@RESULT "))
    if result.get("error"):
        raise ChipError(f"{label}: {result['error']}")
    for line in lines[1:]:
        if line.startswith("@@") and line != "@@END":
            name, *values = line[2:].split()
            result[name] = [int(v) for v in values]
    result["late_periods"] = late
    return result


def at_repl(chip: Chip) -> RawRepl:
    """The raw REPL of a chip that boots into it (GP15 low, or no main.py).

    main.py imports the firmware before it reads the pin, with Ctrl-C off: from ``.py``
    that is seconds of compiling. The escape waits in the line meanwhile, and the REPL
    takes it when it starts."""
    repl = RawRepl(chip)
    repl.enter(timeout_us=60_000_000)
    return repl


def measure_run(kind: str, law: str, periods: int, keep: int) -> dict[str, Any]:
    """One law on a chip of its own, booted at the REPL with ``kind``'s file set."""
    with tempfile.TemporaryDirectory(prefix="bench-rp2040-") as tmp:
        image = harness_image(kind, Path(tmp))
    label = f"{law} {kind}"
    # GP15 low: main.py skips the firmware and leaves the REPL to the harness
    with Chip(fs_image=image, inputs={15: False}) as chip:
        at_repl(chip)
        say(f"{label}: {periods} periods at 100 Hz of chip time")
        w0 = time.perf_counter()
        try:
            result = measure_law(Wire(chip), law, periods, keep, label)
        except ChipError as exc:  # this law or file set cannot run: say why, measure the rest
            say(f"{label}: failed: {exc}")
            return {"error": _last_line(str(exc))}
        say(f"{label}: done in {time.perf_counter() - w0:.0f} s wall")
    return result


def measure_pystone(runs: int, loops: int) -> list[float]:
    """Pystones per second, ``runs`` times, on a fresh chip holding pystone alone.

    As published figures are taken: a board at its REPL, no firmware imported (its
    50 KB of live heap would slow every collection pystone's garbage causes)."""
    image = build_image({"pystone.py": (ROOT / "bench" / "pystone.py").read_bytes()})
    with Chip(fs_image=image) as chip:
        repl = at_repl(chip)
        say(f"pystone: {runs} x {loops} loops")
        code = f"import pystone\nprint(pystone.pystones({loops})[1])"
        return [float(repl.exec(code, timeout_us=60_000_000)) for _ in range(runs)]


# ------------------------------------------------------------------ the real main.py


def measure_main(stream_s: float) -> dict[str, Any]:
    """The real device/main.py (.mpy, GP15 high): the probe's capacity, then 100 Hz if CONFIG takes it."""
    with tempfile.TemporaryDirectory(prefix="bench-rp2040-main-") as tmp:
        image = build_image(manifest_files(compiled=True, build=Path(tmp)))
    out: dict[str, Any] = {}
    with Chip(fs_image=image) as chip:
        wire = Wire(chip)
        wire.wait_text(b"\x00", 10_000_000, step_us=10_000)  # main's first byte: the loop is up
        out["boot_ms"] = chip.now_ns / 1e6
        hello = wire.reply("HELLO", hello_fields(), "HELLO_REPLY")
        out["tick_capacity_hz"] = hello.fields["tick_capacity_hz"]
        say(
            f"main.py: HELLO_REPLY at {chip.now_ns / 1e9:.2f} s, tick_capacity_hz {out['tick_capacity_hz']}"
        )
        try:
            wire.reply("CONFIG", law_config("paper"), "CONFIG_REPLY")
            wire.reply("ARM", {"joint_mask": 3}, "ACK")
        except ChipError as exc:
            out["config_100hz"] = str(exc)
            return out
        out["config_100hz"] = "accepted"
        n0 = len(wire.frames)
        t = chip.now_ns
        for k in range(round(stream_s * 100)):
            wire.send("STREAM", stream_fields(k))
            t += PERIOD_US * 1000
            wire.run_until_ns(t)
        tel = [(ts, f) for ts, f in wire.frames[n0:] if f.msg == "TELEMETRY"]
        ticks = [f.fields["tick_us"] for _ts, f in tel[1:] if f.fields["tick_us"]]
        gaps = [(b[0] - a[0]) / 1e6 for a, b in zip(tel, tel[1:], strict=False)]
        out["telemetry"] = len(tel)
        out["tick_us"] = statistics.median(ticks) if ticks else None
        out["gap_ms"] = (min(gaps), statistics.median(gaps), max(gaps)) if gaps else None
        out["overruns"] = tel[-1][1].fields["overruns"] if tel else None
        # those counted by the first TELEMETRY: CONFIG and ARM's own periods, before the run
        out["overruns_at_first"] = tel[0][1].fields["overruns"] if tel else None
        out["state"] = codec.STATE_NAMES.get(tel[-1][1].fields["state"]) if tel else None
    return out


# ------------------------------------------------------------------ the figures


def summarise(run: dict[str, Any]) -> dict[str, Any]:
    """The issue's six figures of one law and kind, from the harness's samples (None, and
    the board's error, when it could not run)."""
    med = statistics.median
    if run.get("error"):
        return dict.fromkeys(FIGURES) | {"error": run["error"]}
    alloc = run["alloc_bytes"] / run["alloc_periods"] if run["alloc_periods"] else None
    return {
        "per_period_us": med(run["period_us"]),
        "receive_us": med(run["receive_us"]),
        "tick_us": med(run["tick_us"]),
        "alloc_bytes_per_period": alloc,
        "gc_collect_us": med(run["gc_collect_us"]),
        "free_heap_bytes": run["free_after_import"],
    }


def table(
    doc: dict[str, Any], raw: dict[tuple[str, str], dict[str, Any]], main: dict[str, Any]
) -> str:
    """The figures as a person reads them: per law and kind, then pystone and main.py."""
    lo, hi = doc["pystone_per_s"] / PUBLISHED_PYSTONES[1], doc["factor"]
    lines = [
        "The firmware on the emulated RP2040 (rp2040js, MicroPython v1.23.0), per 10 ms period",
        f"(medians; receive + tick + write = period; a real Pico: x {lo:.2f} to {hi:.2f}, "
        f"the last column x {hi:.2f}):",
        "",
        f"{'law':9s}{'files':6s}{'receive':>9s}{'tick':>8s}{'write':>8s}{'period':>9s}{'%':>6s}"
        f"{'worst':>8s}{'alloc B':>9s}{'periods':>8s}{'gc.collect':>11s}{'free heap':>10s}"
        f"{'live heap':>10s}{'real Pico':>11s}",
    ]
    for law, kinds in doc["laws"].items():
        for kind, s in kinds.items():
            r = raw[law, kind]
            if s.get("error"):
                lines.append(f"{law:9s}{kind:6s}could not run: {s['error']}")
                continue
            b = s["alloc_bytes_per_period"]
            lines.append(
                f"{law:9s}{kind:6s}{s['receive_us']:>7.0f}us{s['tick_us']:>6.0f}us"
                f"{statistics.median(r['pump_us']):>6.0f}us{s['per_period_us']:>7.0f}us"
                f"{100 * s['per_period_us'] / PERIOD_US:>5.1f}%{r['worst_us']:>6.0f}us"
                f"{'-' if b is None else format(b, '.1f'):>9s}{r['alloc_periods']:>8d}"
                f"{s['gc_collect_us'] / 1000:>9.1f}ms{s['free_heap_bytes']:>10d}"
                f"{r['free_live']:>10d}{s['per_period_us'] * hi / 1000:>9.2f}ms"
            )
    lines += [
        "",
        "write: the TELEMETRY queued by the tick written to the USB line (hal's pump); worst:",
        "the slowest period of all; alloc B: bytes per period by gc.mem_alloc() over that many",
        "periods; gc.collect: with the firmware live; free heap: after its import (live: built,",
        "configured, armed).",
    ]
    late = {f"{law} {k}": r["late_periods"] for (law, k), r in raw.items() if "late_periods" in r}
    lines.append(
        "periods the next STREAM waited for (the board answered after 10 ms; one in 500 is the"
        " harness's gc.mem_alloc()): " + ", ".join(f"{n} ({name})" for name, n in late.items())
    )
    ps = doc["pystone_per_s"]
    lines.append(
        f"pystone on the chip: {ps:.0f}/s against {PUBLISHED_PYSTONES[0]:,} to "
        f"{PUBLISHED_PYSTONES[1]:,}/s on a real RP2040: factor {lo:.2f} to {hi:.2f} "
        "(--json's factor: against the slow end)"
    )
    if main.get("error"):
        lines.append(f"the real device/main.py (.mpy) could not be measured: {main['error']}")
        return "\n".join(lines)
    lines.append(
        f"the real device/main.py (.mpy): first byte at {main['boot_ms']:.0f} ms of chip time, "
        f"HELLO_REPLY's tick_capacity_hz {main['tick_capacity_hz']}; CONFIG of the paper rig "
        f"(100 Hz): {main['config_100hz']}"
    )
    if main.get("telemetry"):
        gaps = main["gap_ms"]
        lines.append(
            f"  streaming at 100 Hz: {main['telemetry']} TELEMETRY, every {gaps[0]:.1f} / "
            f"{gaps[1]:.1f} / {gaps[2]:.1f} ms (min / median / max), their tick_us median "
            f"{main['tick_us']}, overruns {main['overruns']} ({main['overruns_at_first']} by the "
            f"first TELEMETRY), state {main['state']}"
        )
    return "\n".join(lines)


def _last_line(text: str) -> str:
    """What an error says in one line: a traceback's last line, the REPL's prompt left out."""
    lines = [ln.strip() for ln in text.replace("\x04", "").splitlines()]
    return next((ln for ln in reversed(lines) if ln and ln != ">"), text.strip())


def _or_error(measure: Any, *args: Any) -> dict[str, Any]:
    """``measure(*args)``, or what went wrong as ``{"error": ...}`` (the rest is still measured)."""
    try:
        result: dict[str, Any] = measure(*args)
    except ChipError as exc:
        say(f"{measure.__name__}: failed: {exc}")
        return {"error": _last_line(str(exc)), "tick_capacity_hz": None}
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--periods", type=int, default=10_000, help=".mpy periods per law (default 10000)"
    )
    ap.add_argument(
        "--py-periods",
        type=int,
        default=2_000,
        help=".py periods per law (default 2000: the same bytecode, compiled on the board)",
    )
    ap.add_argument("--keep", type=int, default=500, help="periods kept for the medians")
    ap.add_argument("--laws", default=",".join(LAWS), help="comma-separated (default all)")
    ap.add_argument("--kinds", default=",".join(KINDS), help="file sets: py,mpy (default both)")
    ap.add_argument("--pystone", type=int, nargs=2, default=(3, 500), metavar=("RUNS", "LOOPS"))
    ap.add_argument("--stream-s", type=float, default=2.0, help="main.py streaming at 100 Hz (s)")
    ap.add_argument("--jobs", type=int, default=2, help="chips at once (default 2)")
    ap.add_argument("--json", action="store_true", help="the figures as JSON on stdout")
    args = ap.parse_args()
    check_setup()
    laws = tuple(x.strip() for x in args.laws.split(",") if x.strip())
    kinds = tuple(x.strip() for x in args.kinds.split(",") if x.strip())
    if not laws or not kinds or not set(laws) <= set(LAWS) or not set(kinds) <= set(KINDS):
        ap.error(f"--laws from {','.join(LAWS)}, --kinds from {','.join(KINDS)}")
    periods = {"mpy": args.periods, "py": args.py_periods}
    runs = sorted(((law, k) for law in laws for k in kinds), key=lambda lk: -periods[lk[1]])
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = {
            lk: pool.submit(
                measure_run, lk[1], lk[0], periods[lk[1]], min(args.keep, periods[lk[1]])
            )
            for lk in runs
        }
        main_future = pool.submit(_or_error, measure_main, args.stream_s)
        pystone_future = pool.submit(measure_pystone, *args.pystone)
        raw = {lk: f.result() for lk, f in futures.items()}
        main_run = main_future.result()
        pystone = statistics.median(pystone_future.result())
    doc = {
        "pystone_per_s": round(pystone, 1),
        "factor": round(pystone / PUBLISHED_PYSTONES[0], 3),
        "tick_capacity_hz": main_run["tick_capacity_hz"],
        "laws": {law: {k: summarise(raw[law, k]) for k in kinds} for law in laws},
    }
    if args.json:
        print(json.dumps(doc, indent=1))
    else:
        print(table(doc, raw, main_run))
    say(f"done in {time.perf_counter() - _T0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
