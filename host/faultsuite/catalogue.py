"""Every fault the suite provokes, how it is provoked, and the faults measured without a run."""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from host.emulator import start_emulator
from host.errors import BoardError
from host.faultsuite.outputs import OutputTrace, Pins
from host.faultsuite.processes import hello_ms, host_cmd
from host.faultsuite.proxy import JunkWriter, open_raw, write_all
from host.faultsuite.records import HELLO_BOUND_MS, REPO, Fault, Kind, Rep, World
from host.link.framing import Link
from host.link.session import Session
from host.rig import Rig
from protocol import codec


def _kill(w: World) -> None:
    assert w.host is not None
    os.kill(w.host.pid, signal.SIGKILL)


def _freeze(w: World) -> None:
    assert w.host is not None
    os.kill(w.host.pid, signal.SIGSTOP)
    time.sleep(0.6)
    os.kill(w.host.pid, signal.SIGCONT)


def _cut(w: World) -> None:
    assert w.line is not None
    w.line.host_to_board.cut = w.line.board_to_host.cut = True
    time.sleep(0.6)
    w.line.host_to_board.cut = w.line.board_to_host.cut = False


def _stall(w: World) -> None:
    assert w.line is not None
    w.line.host_to_board.hold = True
    time.sleep(0.5)
    w.line.host_to_board.hold = False  # the backlog goes out at once


def _rate(attr: str, rate: float) -> Callable[[World], None]:
    def inject(w: World) -> None:
        assert w.line is not None
        for d in (w.line.host_to_board, w.line.board_to_host):
            setattr(d, attr, rate)

    return inject


def _junk(w: World) -> None:
    w.junk = JunkWriter(w.emu.port).start()
    time.sleep(1.5)
    w.junk.close()


def _escape(w: World) -> None:
    assert w.line is not None
    for seq in (b"\x00\x03\x03", b"\x00\x0d\x03", b"\r\x03\r\x03"):
        w.line.inject(seq)
        time.sleep(0.1)


def _signal_emu(sig: int) -> Callable[[World], None]:
    return lambda w: os.kill(w.emu.proc.pid, sig)


def _imu(mode: str) -> Callable[[World], None]:
    def inject(w: World) -> None:
        assert w.imu is not None
        w.imu.mode = mode

    return inject


def _rewrite_stream(field_name: str, raw_value: int) -> Callable[[World], None]:
    """From now on every STREAM carries ``raw_value`` (wire units) in ``field_name``."""

    def change(raw: dict[str, Any], t_ms: int) -> int:
        raw[field_name] = (raw_value,) * len(raw[field_name])
        return t_ms

    return _rewrite_streams(lambda: change)


def _inject_frame(name: str, change: Callable[[dict[str, Any]], None]) -> Callable[[World], None]:
    def inject(w: World) -> None:
        assert w.line is not None
        fields = _template(name, w.rig)
        fields["session"] = w.line.session  # the host's: refused for what is wrong, not for it
        change(fields)
        w.line.inject(codec.encode_frame(name, 60000, 0, fields, raw=True, check=False))

    return inject


def _template(name: str, rig: Rig) -> dict[str, Any]:
    if name == "CONFIG":
        from host.link.configure import config_fields, wire_config

        return wire_config(config_fields(rig))
    return {"pump": (0, 0, 50, 0), "vent": (0, 0, 0, 0), "duration_ms": 100}


def _bad_config(fields: dict[str, Any]) -> None:
    key = next(k for k, v in fields.items() if isinstance(v, tuple | list))
    v = fields[key]
    fields[key] = tuple([65535] * len(v)) if isinstance(v, tuple | list) else 65535


def _long_open_loop(fields: dict[str, Any]) -> None:
    fields["duration_ms"] = 60000


# --- the board as the authority: strangers, replays, sample ages, clocks, the disk ---------

_STRANGER = 0  # a second program's frames carry no session: it never saw our HELLO_REPLY


def _stranger_frames(rig: Rig, session: int, t_ms: int) -> bytes:
    """What a program with its own copy of the codec sends: CLEAR_FAULTS for every fault,
    ARM, then STREAMs asking for both joints' far limit from the near one (pumps at full)."""
    lo = tuple(j.min_rad for j in rig.joint_list)
    hi = tuple(j.max_rad for j in rig.joint_list)
    frames = [
        codec.encode_frame("CLEAR_FAULTS", 1, t_ms, {"session": session, "mask": 0xFFFF}),
        codec.encode_frame("ARM", 2, t_ms, {"session": session, "joint_mask": 3}),
    ]
    stream = {"session": session, "meas": lo, "valid": 3, "setpoint": hi, "ff": (0.0, 0.0)}
    stream["meas_age"] = (0, 0)
    # seqs the host's own STREAMs had (a recording's are): the trace's "rows lost" counts
    # STREAM seqs the board saw that the host's log lacks, and these are refused anyway
    frames += [codec.encode_frame("STREAM", 10 + k, t_ms + 10 * k, stream) for k in range(20)]
    return b"".join(frames)


def _write_to_board(w: World, data: bytes) -> None:
    """Bytes from a second program on the board's own port (not through the host's line)."""
    fd = open_raw(w.emu.port)
    try:
        write_all(fd, data)
    finally:
        os.close(fd)


def _second_writer(w: World) -> None:
    _write_to_board(w, _stranger_frames(w.rig, _STRANGER, int(time.monotonic() * 1000)))


def _replayed_session(w: World) -> None:
    """A recording of an earlier session played back, HELLO first: the HELLO stamped 6.8 s
    ago, the STREAMs with that session's number (another than the host's, but for a
    1-in-65535 chance) and times."""
    old = (int(time.monotonic() * 1000) - 6800) & 0xFFFFFFFF
    hello = {"proto_hash": codec.protocol_hash(), "proto_version": codec.VERSION}
    recorded = random.Random(old).randrange(1, 65536)
    data = codec.encode_frame("HELLO", 1, old, hello) + _stranger_frames(w.rig, recorded, old)
    _write_to_board(w, data)


Change = Callable[[dict[str, Any], int], int]


def _rewrite_streams(make: Callable[[], Change]) -> Callable[[World], None]:
    """From the fault on, the host's STREAMs pass through ``make()``'s function (one per
    repetition: it may keep state), which edits the raw fields (wire units) and returns
    the t_ms to send."""

    def inject(w: World) -> None:
        assert w.line is not None
        change = make()

        def rewrite(frame: codec.Frame) -> bytes | None:
            if frame.msg != "STREAM":
                return None
            raw = codec.decode_payload(
                codec.encode_payload("STREAM", frame.seq, frame.t_ms, frame.fields), raw=True
            ).fields
            t_ms = change(raw, frame.t_ms) & 0xFFFFFFFF
            return codec.encode_frame("STREAM", frame.seq, t_ms, raw, raw=True, check=False)

        w.line.host_to_board.rewrite = rewrite

    return inject


def _stale_sample() -> Change:
    """Fresh STREAMs around the sample the host had when the fault struck, aged truly (a
    host that keeps sending a stalled sensor's last sample, saying how old it is)."""
    t0 = time.monotonic()
    held: list[Any] = []

    def change(raw: dict[str, Any], t_ms: int) -> int:
        if not held:
            held.append(raw["meas"])
        age = min(255, int(1000 * (time.monotonic() - t0)))
        raw["meas"] = held[0]
        raw["meas_age"] = (age,) * len(raw["meas_age"])
        return t_ms

    return change


def _future_t_ms() -> Change:
    """One STREAM stamped 10 s ahead of the host's clock (one bad timestamp)."""
    done: list[int] = []

    def change(raw: dict[str, Any], t_ms: int) -> int:
        if done:
            return t_ms
        done.append(t_ms)
        return t_ms + 10_000

    return change


def _clock_step(step_ms: int) -> Callable[[World], None]:
    """The host's clock steps by ``step_ms`` (its STREAMs' t_ms, from now on)."""
    return _rewrite_streams(lambda: lambda raw, t_ms: t_ms + step_ms)


def _full_disk(w: World) -> None:
    """The log's disk fills: the host's files may grow 2 KiB more from now on."""
    import resource

    assert w.host is not None and w.folder is not None
    size = (w.folder / "telemetry.csv").stat().st_size + 2048
    resource.prlimit(w.host.pid, resource.RLIMIT_FSIZE, (size, size))


# --- faults measured without a run --------------------------------------------------------


SESSION = 0  # fuzzed frames carry no session: a stranger's, refused as NO_SESSION


def fuzzed_frames(n: int, seed: int) -> bytes:
    """``n`` random and mutated frames, without the REPL escape (its own fault)."""
    rnd = random.Random(seed)
    templates = [
        codec.encode_frame(
            "STREAM",
            1,
            0,
            {
                "session": SESSION,
                "meas_age": (0, 0),
                "meas": (0.5, 0.2),
                "valid": 3,
                "setpoint": (0.6, 0.4),
                "ff": (0, 0),
            },
        ),
        codec.encode_frame("ARM", 2, 0, {"session": SESSION, "joint_mask": 3}),
        codec.encode_frame(
            "OPEN_LOOP",
            3,
            0,
            {"session": SESSION, "pump": (0, 0, 50, 0), "vent": (0, 0, 0, 0), "duration_ms": 100},
        ),
        codec.encode_frame("CLEAR_FAULTS", 4, 0, {"session": SESSION, "mask": 0xFFFF}),
    ]
    chunks = []
    for i in range(n):
        if i % 3 == 0:
            chunks.append(rnd.randbytes(rnd.randrange(1, 40)).replace(b"\x00", b"\x01") + b"\x00")
        else:
            b = bytearray(rnd.choice(templates))
            for _ in range(rnd.randint(1, 3)):
                b[rnd.randrange(len(b) - 1)] = rnd.randrange(256)
            chunks.append(bytes(b))
    data = b"".join(chunks)
    return data.replace(b"\x03\x03", b"\x03\x04").replace(b"\x0d\x03", b"\x0d\x04")


def _drained(link: Link, deadline: float) -> bool:
    """Whether the board answered a PING (so had read every earlier byte) before ``deadline``."""
    while time.monotonic() < deadline:
        with contextlib.suppress(BoardError):
            link.request("PING", {"token": 0x5AFE}, "PONG", timeout=1.0)
            return True
    return False


def _fuzz_board(tmp: Path, rig: Rig, seed: int, long: bool) -> Rep:
    # the board takes RX_BUDGET bytes a period while it works: a flood takes its time
    n = 1_000_000 if long else 1_500
    data = fuzzed_frames(n, seed)
    trace_path = tmp / "trace.csv"
    notes: list[str] = []
    with start_emulator(tmp, trace=trace_path) as emu:
        with Link(emu.port) as link:
            s = Session(link, rig)
            s.hello()
            s.configure()
            # Small writes: each must drain within the link's write timeout, and a board that
            # reads slowly (a loaded machine) only slows the flood, it does not end it.
            for i in range(0, len(data), 1024):
                link.write_raw(data[i : i + 1024])
            t_sent = time.monotonic()
            # The line is quiet once the board has read it all: a pseudo-terminal holds 20 KB
            # that a loaded machine's board is still reading (a Pico's USB buffer, 256 bytes).
            # A PING's PONG comes after every byte before it.
            drained = _drained(link, time.monotonic() + (600 if long else 60))
            t_quiet = time.monotonic()
        hello = hello_ms(emu.port, rig) if drained else None
        tel: dict[str, Any] = {}
        with contextlib.suppress(Exception), Link(emu.port) as link:
            s = Session(link, rig)
            s.hello(check=False)
            tel = s.status().fields
        alive = emu.proc.poll() is None
    trace = OutputTrace(trace_path, Pins.of(rig))
    ok = alive and hello is not None and hello <= HELLO_BOUND_MS
    if not alive:
        notes.append("the emulator died")
    if not drained:
        notes.append("no PONG %.0f s after the flood" % (t_quiet - t_sent))
    elif hello is None or hello > HELLO_BOUND_MS:
        notes.append("HELLO %s" % ("unanswered" if hello is None else "%.0f ms" % hello))
    host_bad = sum(isinstance(x, codec.ProtocolError) for x in codec.FrameDecoder().feed(data))
    if not tel:
        ok = False
        notes.append("no TELEMETRY after STATUS in a new session")
    elif tel.get("rx_bad") != host_bad % 65536:
        ok = False
        notes.append("rx_bad %s, the host's decoder %d" % (tel.get("rx_bad"), host_bad % 65536))
    late = trace.first_safe_after(trace.at(t_quiet))
    if late is None or late > trace.at(t_quiet) + HELLO_BOUND_MS / 1000:
        ok = False
        notes.append("outputs not safe once the line was quiet")
    notes.append("%d frames" % n)
    return Rep(figure_ms=hello, ok=ok, notes=notes, hello_ms=hello, hello_checked=True)


def _fuzz_dump(tmp: Path, rig: Rig, seed: int, long: bool) -> Rep:
    n = 1_000_000 if long else 20_000
    data = fuzzed_frames(n, seed)
    path = tmp / "fuzz.bin"
    path.write_bytes(data)
    t = time.monotonic()
    res = subprocess.run(
        [sys.executable, "-m", "protocol", "dump", "--json", str(path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    elapsed_ms = 1000 * (time.monotonic() - t)
    notes = ["%d frames in %.1f s" % (n, elapsed_ms / 1000)]
    ok = res.returncode == 0 and "Traceback" not in res.stderr
    if not ok:
        notes.append("exit %d: %s" % (res.returncode, res.stderr.strip()[-200:]))
    lines = res.stdout.strip().splitlines()
    summary = json.loads(lines[-1]) if lines else {}
    items = codec.FrameDecoder().feed(data)
    bad = sum(isinstance(x, codec.ProtocolError) for x in items)
    if summary.get("bad") != bad or summary.get("good") != len(items) - bad:
        ok = False
        notes.append(
            "dump says %s good %s bad, the codec %d good %d bad"
            % (summary.get("good"), summary.get("bad"), len(items) - bad, bad)
        )
    return Rep(figure_ms=elapsed_ms, ok=ok, notes=notes, host_exit=res.returncode)


def _non_finite_target(tmp: Path, rig: Rig, seed: int, long: bool) -> Rep:
    notes: list[str] = []
    ok = True
    codes = []
    with start_emulator(tmp, trace=tmp / "trace.csv") as emu:
        for target in ("nan,0.05,0.05", "0.05,inf,0.05", "0.05,0.05,-inf"):
            res = subprocess.run(
                host_cmd(emu.port, str(emu.imu), tmp / "runs")[:6]
                + ["--target", target, "--imu", "sim:%s" % emu.imu, "--log", str(tmp / "runs")],
                cwd=REPO,
                capture_output=True,
                text=True,
                timeout=60,
            )
            codes.append(res.returncode)
            err = res.stderr.strip().splitlines()
            if res.returncode == 0 or "Traceback" in res.stderr or len(err) != 1:
                ok = False
                notes.append("--target %s: exit %d, %r" % (target, res.returncode, err[-1:]))
    trace = OutputTrace(tmp / "trace.csv", Pins.of(rig))
    if trace.frames("rx", "ARM") or trace.pumping_after(0.0) is not None:
        ok = False
        notes.append("the board was armed")
    return Rep(figure_ms=None, ok=ok, notes=notes, host_exit=max(codes), host_reason="refused")


ALL_FAULTS: tuple[Fault, ...] = (
    Fault("host_sigkill", "host SIGKILL", Kind.SAFE, _kill),
    Fault("host_sigstop", "host SIGSTOP 0.6 s, SIGCONT", Kind.SAFE, _freeze),
    Fault("link_cut", "link cut 0.6 s and reopened", Kind.SAFE, _cut, line=True),
    Fault("link_stall", "link stalled 0.5 s, backlog released", Kind.SAFE, _stall, line=True),
    Fault("bytes_dropped", "bytes dropped at 0.1 %", Kind.RIDE, _rate("drop", 0.001), line=True),
    Fault(
        "bytes_duplicated",
        "bytes duplicated at 0.1 %",
        Kind.RIDE,
        _rate("duplicate", 0.001),
        line=True,
    ),
    Fault(
        "bits_flipped", "bits flipped at 0.1 % of bytes", Kind.RIDE, _rate("flip", 0.001), line=True
    ),
    Fault("junk_second_writer", "junk from a second writer, 200 kB/s 1.5 s", Kind.FRESH, _junk),
    Fault(
        "escape_in_noise",
        "REPL escape bytes in line noise while armed",
        Kind.RIDE,
        _escape,
        line=True,
    ),
    Fault("board_reset", "board reset mid-run", Kind.RESET, _signal_emu(signal.SIGUSR1)),
    Fault(
        "gc_pause_50",
        "board loop stalled 50 ms (GC pause)",
        Kind.RIDE,
        _signal_emu(signal.SIGUSR2),
        emu_args=("--stall-ms", "50"),
    ),
    Fault(
        "slow_tick_150",
        "board loop stalled 150 ms (slow tick)",
        Kind.RIDE,
        _signal_emu(signal.SIGUSR2),
        emu_args=("--stall-ms", "150"),
    ),
    Fault(
        "imu_one_stalled", "forearm IMU stalled", Kind.SAFE, _imu("stall1"), imu=True, imu_hold=True
    ),
    Fault(
        "imu_garbage",
        "forearm IMU sends garbage",
        Kind.SAFE,
        _imu("garbage1"),
        imu=True,
        imu_hold=True,
    ),
    Fault("imu_both_gone", "both IMUs gone", Kind.SAFE, _imu("gone"), imu=True, imu_hold=True),
    Fault(
        "imu_clock_jump",
        "IMU stream jumps 0.3 s back",
        Kind.SAFE,
        _imu("delay"),
        imu=True,
        imu_hold=True,
    ),
    Fault(
        "meas_nan",
        "measurement NaN (forearm quaternion)",
        Kind.SAFE,
        _imu("nan1"),
        imu=True,
        imu_hold=True,
    ),
    Fault(
        "meas_inf",
        "measurement inf (forearm quaternion)",
        Kind.SAFE,
        _imu("inf1"),
        imu=True,
        imu_hold=True,
    ),
    Fault(
        "meas_out_of_range",
        "measurement out of range on the wire",
        Kind.SAFE,
        _rewrite_stream("meas", 32000),
        line=True,
        refused=True,
    ),
    Fault(
        "setpoint_out_of_range",
        "setpoint out of range on the wire",
        Kind.SAFE,
        _rewrite_stream("setpoint", -20000),
        line=True,
        refused=True,
    ),
    Fault("setpoint_non_finite", "NaN and inf targets", Kind.OFFLINE, offline=_non_finite_target),
    Fault(
        "bad_config",
        "bad CONFIG while streaming",
        Kind.REFUSE,
        _inject_frame("CONFIG", _bad_config),
        line=True,
    ),
    Fault(
        "open_loop_too_long",
        "OPEN_LOOP longer than open_loop_max_s",
        Kind.REFUSE,
        _inject_frame("OPEN_LOOP", _long_open_loop),
        line=True,
    ),
    Fault(
        "second_writer",
        "a second writer's CLEAR_FAULTS, ARM and STREAM",
        Kind.REFUSE,
        _second_writer,
    ),
    Fault(
        "replayed_session",
        "a recorded session replayed, HELLO first",
        Kind.REFUSE,
        _replayed_session,
    ),
    Fault(
        "stale_sample",
        "a stale sample inside fresh STREAMs",
        Kind.SAFE,
        _rewrite_streams(_stale_sample),
        line=True,
        sample_loss=True,
    ),
    Fault(
        "future_t_ms",
        "one STREAM stamped 10 s ahead",
        Kind.REFUSE,
        _rewrite_streams(_future_t_ms),
        line=True,
    ),
    Fault(
        "clock_ahead_150ms", "host clock steps 150 ms ahead", Kind.RIDE, _clock_step(150), line=True
    ),
    Fault(
        "clock_ahead_10s", "host clock steps 10 s ahead", Kind.RIDE, _clock_step(10_000), line=True
    ),
    Fault(
        "clock_back_150ms", "host clock steps 150 ms back", Kind.SAFE, _clock_step(-150), line=True
    ),
    Fault(
        "clock_back_10s",
        "host clock steps 10 s back",
        Kind.SAFE,
        _clock_step(-10_000),
        line=True,
        refused=True,
    ),
    Fault("full_disk", "the log's disk fills mid-run", Kind.SAFE, _full_disk),
    Fault("fuzz_board", "fuzzed frames into the board", Kind.OFFLINE, offline=_fuzz_board),
    Fault("fuzz_dump", "fuzzed frames into protocol dump", Kind.OFFLINE, offline=_fuzz_dump),
)
