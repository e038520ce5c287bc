"""The fault suite: what the emulated board survives, measured from the board's side.

Each fault is one :class:`Fault`: how to provoke it while ``host run`` tracks
a trajectory on the emulated board (plant and simulated IMUs through the real
pseudo-terminal), and what it must do. Line faults go through
:class:`~host.faultsuite.proxy.LineProxy`, IMU faults through
:class:`~host.faultsuite.proxy.ImuProxy`; SIGKILL and SIGSTOP hit the
real host process; a board reset and a slow tick use the emulator's own hooks
(SIGUSR1, SIGUSR2 of ``host emulate``). The ground truth is the emulator's
trace: its clock, every PWM change, every frame it received.

The bounds come from the rig file. Where valid data stops (the host killed,
frozen or cut off, frames refused), every pump must be off and every vent
open within the joint timeout plus one board tick of the last valid frame,
and stay so (a fault is sticky); IMU data may be held by the host for
``[imu] stall_timeout_s`` first, by design. Where the design rides through (a
byte lost now and then, a short pause of the board's loop), the board must
stay STREAMING with no gap in accepted frames near the timeout. In every
case: the two chambers of a bidirectional actuator never inflate together; a
quiet line gets a HELLO answered within 100 ms; the host's exit status agrees
with the board (non-zero when the board went safe, zero when it rode through);
and the run log holds a row for every STREAM the board received.

    report = run_suite(Path("build/faults"), quick=True)
    print(report.markdown)

``softwear faults --quick --out DIR`` writes ``DIR/reliability.md`` and
``DIR/reliability.json``.

The package: ``catalogue`` (the faults, how each is provoked, the offline
ones), ``proxy`` (the line and IMU proxies), ``processes`` (the host and
emulator of a repetition), ``outputs`` (the trace's safe and unsafe spans),
``judge`` (a judge per :class:`~host.faultsuite.records.Kind`), ``report``
(the table), ``records`` (the dataclasses and bounds); this module runs them.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from host.emulator import start_emulator
from host.faultsuite.catalogue import ALL_FAULTS
from host.faultsuite.judge import judge
from host.faultsuite.outputs import OutputTrace, Pins
from host.faultsuite.processes import hello_ms, host_cmd, reap, wait_streaming
from host.faultsuite.proxy import ImuProxy, LineProxy
from host.faultsuite.records import REPO, Fault, Kind, Rep, World
from host.faultsuite.report import Report, Row, across_runs
from host.rig import Rig, load_rig


def run_rep(fault: Fault, tmp: Path, rig: Rig, seed: int, long: bool) -> Rep:
    """One repetition of a fault; never raises (an error is a failed repetition)."""
    try:
        tmp.mkdir(parents=True, exist_ok=True)
        if fault.offline is not None:
            return fault.offline(tmp, rig, seed, long)
        rep = _run_host_rep(fault, tmp, rig, seed)
        if not rep.ok and fault.kind in (Kind.RIDE, Kind.REFUSE):
            # on a loaded machine the host or the emulator may starve past the timeout: the
            # board is then right to go safe and the ride-through went untested; once more
            again = _run_host_rep(fault, tmp.with_name(tmp.name + "-again"), rig, seed + 100)
            again.notes.append(
                "retried (first: %s; host tick gap %.0f ms)"
                % ("; ".join(rep.notes) or "fail", rep.host_stall_ms)
            )
            return again
        return rep
    except Exception as exc:
        return Rep(
            figure_ms=None, ok=False, notes=["suite error: %s: %s" % (type(exc).__name__, exc)]
        )


def _run_host_rep(fault: Fault, tmp: Path, rig: Rig, seed: int) -> Rep:
    trace_path = tmp / "trace.csv"
    log_dir = tmp / "runs"
    pins = Pins.of(rig)
    with contextlib.ExitStack() as stack:
        emu = stack.enter_context(start_emulator(tmp, trace=trace_path, extra_args=fault.emu_args))
        line = LineProxy(emu.port, seed).start() if fault.line else None
        if line is not None:
            stack.callback(line.close)
        imu = ImuProxy(str(emu.imu)).start() if fault.imu else None
        if imu is not None:
            stack.callback(imu.close)
        port = line.path if line is not None else emu.port
        out = open(tmp / "host.err", "wb")
        stack.callback(out.close)
        host = subprocess.Popen(
            host_cmd(port, imu.address if imu else str(emu.imu), log_dir),
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=out,
        )
        stack.callback(reap, host)
        folder = wait_streaming(log_dir, host)
        time.sleep(0.3)
        world = World(emu, host, line, imu, rig, folder=folder)
        t_fault = time.monotonic()
        fault.inject(world)
        with contextlib.suppress(ProcessLookupError):
            os.kill(host.pid, signal.SIGCONT)  # a stopped host must not hang the suite
        try:
            host.wait(timeout=15)
        except subprocess.TimeoutExpired:
            host.kill()
            host.wait()
        if world.junk is not None:
            world.junk.close()
        time.sleep(0.5)  # past the board's timeout: a killed host's board goes safe now
        if line is not None:
            line.close()  # it reads the board's port too: the HELLO reply must reach us
        hello = hello_ms(emu.port, rig)
        emu.stop()
    trace = OutputTrace(trace_path, pins)
    return judge(fault, trace, t_fault, host.returncode, folder, hello, rig)


def run_suite(
    out: Path,
    quick: bool = True,
    reps: int | None = None,
    only: list[str] | None = None,
    jobs: int = 2,
    rig: Rig | None = None,
    progress: Callable[[str], None] | None = None,
) -> Report:
    """Run every fault ``reps`` times (quick: once) and write the table into ``out``."""
    rig = rig or load_rig()
    n = reps if reps is not None else (1 if quick else 5)
    faults = [f for f in ALL_FAULTS if not only or f.key in only]
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="faults-", dir=out))
    t0 = time.monotonic()
    results: dict[str, list[Rep]] = {f.key: [] for f in faults}
    tasks = [(f, k) for k in range(n) for f in faults]
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {
            pool.submit(run_rep, f, work / ("%s-%d" % (f.key, k)), rig, k + 1, not quick): f
            for f, k in tasks
        }
        for fut in concurrent.futures.as_completed(futures):
            f = futures[fut]
            rep = fut.result()
            results[f.key].append(rep)
            if progress is not None:
                progress(
                    "%-22s %s %s" % (f.key, "pass" if rep.ok else "FAIL", "; ".join(rep.notes))
                )
    rows = [
        Row(key=f.key, what=f.what, bound=f.bound_text(rig), reps=results[f.key]) for f in faults
    ]
    rows += across_runs([r for f in faults for r in results[f.key]])
    report = Report(rows, quick, time.monotonic() - t0, reps=n)
    (out / "reliability.json").write_text(json.dumps(report.as_dict(), indent=2) + "\n")
    (out / "reliability.md").write_text(report.markdown)
    return report
