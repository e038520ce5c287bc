"""The paper's campaign: every controller x target x repetition, measured and reported.

For each run the host returns the arm to the start pose P0, lets it settle,
runs the quintic to the target and holds it (:func:`host.run.supervisor.run`,
the same code for every engine); the campaign judges the run
(:mod:`host.campaign.metrics`), writes it to the campaign folder as it
goes, and at the end (or at Ctrl-C) writes ``metrics.json`` and the report.

Engines, one host code path:

- ``lockstep``: the firmware, the plant and the simulated IMUs in process on
  a virtual clock (:mod:`host.run.lockstep`), one process per run,
  ``jobs`` at a time; deterministic for a seed.
- ``rp2040``: as ``lockstep``, with the board on the emulated RP2040
  (:mod:`host.run.chip_lockstep`): stock MicroPython running the ``.mpy``
  files ``flash`` installs, its USB CDC the link, its PWM registers the plant's
  inputs, on the chip's clock; deterministic for a seed, about 5 to 10 times
  slower than the runs' duration.
- ``emulator``: real time through ``softwear emulate``, its
  pseudo-terminal and its IMU socket; the true arm comes from its trace.
- ``board``: a real board and real sensors; the operator puts the arm back
  to rest between runs.

Repetition ``k`` of every target and controller runs with the seed
``seed * 1000 + k`` (lockstep, rp2040), so controllers meet the same sensor noise.

    summary = run_campaign(CampaignOptions(engine="lockstep", out="runs/campaign"))

Layout of ``out``::

    metrics.json  report.md  report.html  figures/*.png
    runs/<controller>/<target>/rep<k>/{telemetry.csv, run.json, truth.csv}
"""

from __future__ import annotations

import concurrent.futures
import csv
import json
import math
import os
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from host import __version__
from host.campaign.controllers import rig_for
from host.campaign.metrics import (
    RunSeries,
    aggregate,
    load_series,
    reachable_ranges,
    run_metrics,
)
from host.campaign.report import write_report
from host.emulator.trace import TraceError, read_trace
from host.errors import UserError, command_hint
from host.geometry.targets import get_target
from host.provenance import git_commit
from host.rig import Rig, load_rig
from host.runlog.read import TRUTH_COLUMNS, read_truth

ENGINES = ("lockstep", "rp2040", "emulator", "board")
_SIGNALLED = (130, 143)  # run()'s exit codes after SIGINT / SIGTERM
INTERRUPTED = "interrupted"  # metrics["stopped"] after Ctrl-C (else why the runs stopped)
REPO = Path(__file__).resolve().parents[2]


@dataclass
class CampaignOptions:
    out: str
    engine: str = "lockstep"
    targets: tuple[str, ...] = ("P1", "P2", "P3", "P4", "P5", "P6", "P7", "P8")
    reps: int = 8
    controllers: tuple[str, ...] = ("paper",)
    rig: str | None = None
    seed: int = 1
    jobs: int = 0  # 0: one per core
    port: str | None = None
    imu: str | None = None
    settle_s: float = 1.0
    hold_s: float = 2.0
    plant_error: tuple[float, float] = (0.0, 0.0)  # lockstep: the arm's (gain, damping) error
    progress: bool = True
    prompt: Callable[[str], str] = input  # the board engine's pause between runs


@dataclass(frozen=True)
class RunKey:
    controller: str
    target: str
    rep: int

    def folder(self, out: Path) -> Path:
        return out / "runs" / self.controller / self.target / f"rep{self.rep}"


@dataclass
class RunOutcome:
    key: RunKey
    exit_reason: str
    exit_code: int
    metrics: dict[str, Any] | None = None  # None: the run gave nothing to judge


@dataclass
class CampaignResult:
    metrics: dict[str, Any]
    out: Path
    report_md: Path | None
    report_html: Path | None
    outcomes: list[RunOutcome] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        if self.metrics.get("stopped") == INTERRUPTED:
            return 130
        if not self.metrics["complete"]:
            return 1  # stopped by a run that could not start (a board in FAULT...)
        return 0 if all(o.exit_code == 0 for o in self.outcomes) else 1


def run_seed(seed: int, rep: int) -> int:
    return seed * 1000 + rep


# --- one run, per engine -------------------------------------------------------


def _write_truth(folder: Path, t: np.ndarray, q: np.ndarray) -> None:
    """The true joint angles on the run log's clock (``t_host_s``)."""
    with open(folder / "truth.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRUTH_COLUMNS)
        for ti, (a, b) in zip(t, q, strict=True):
            w.writerow([f"{ti:.6f}", f"{a:.7f}", f"{b:.7f}"])


def _judge(key: RunKey, folder: Path, rig: Rig, reason: str, code: int) -> RunOutcome:
    try:
        series = load_series(folder, truth=read_truth(folder))
    except UserError:
        return RunOutcome(key, reason, code or 1)
    m = run_metrics(series, rig, reachable_ranges(rig))
    m["exit_reason"] = reason
    return RunOutcome(key, reason, code, m)


def _lockstep_job(
    key: RunKey,
    out: str,
    rig_path: str | None,
    seed: int,
    settle_s: float,
    hold_s: float,
    plant_error: tuple[float, float] = (0.0, 0.0),
    engine: str = "lockstep",
) -> RunOutcome:
    """One lockstep (or rp2040) run in a worker process; everything it needs travels as
    plain values."""
    from host.run.lockstep import perturbed_plant, run_lockstep

    folder = key.folder(Path(out))
    rig = rig_for(key.controller, load_rig(rig_path))
    arm = perturbed_plant(rig, *plant_error) if any(plant_error) else rig
    seed_k = run_seed(seed, key.rep)
    run_one: Callable[..., Any] = run_lockstep
    if engine == "rp2040":
        from host.run.chip_lockstep import run_chip

        run_one = run_chip  # the same signature and result: the board on the emulated chip
    res = run_one(
        key.target, rig, seed_k, log_folder=folder, settle_s=settle_s, hold_s=hold_s, plant_rig=arm
    )
    if res.run.log_folder is None:
        return RunOutcome(key, res.run.exit_reason, res.run.exit_code or 1)
    _write_truth(folder, res.t_s - (res.t0_s or 0.0), res.theta_rad)
    # judged on what the simulated arm can reach, not what the controller's model says
    return _judge(key, folder, arm, res.run.exit_reason, res.run.exit_code)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the campaign


def _lockstep(opts: CampaignOptions, keys: list[RunKey], out: Path) -> Iterator[RunOutcome]:
    jobs = opts.jobs or os.cpu_count() or 1
    if opts.engine == "rp2040":
        from host.run.chip_lockstep import check_engine

        check_engine()
    args = (opts.rig, opts.seed, opts.settle_s, opts.hold_s, opts.plant_error, opts.engine)
    if jobs == 1:
        for k in keys:
            yield _lockstep_job(k, str(out), *args)
        return
    pool = concurrent.futures.ProcessPoolExecutor(max_workers=jobs, initializer=_ignore_sigint)
    try:
        futures = [pool.submit(_lockstep_job, k, str(out), *args) for k in keys]
        for fut in concurrent.futures.as_completed(futures):
            yield fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _emulator(opts: CampaignOptions, keys: list[RunKey], out: Path) -> Iterator[RunOutcome]:
    from host.emulator import start_emulator
    from host.run.sources import open_source
    from host.run.supervisor import RunOptions, run

    base = load_rig(opts.rig)
    trace = out / "emulator-trace.csv"
    done: list[RunKey] = []
    try:
        with tempfile.TemporaryDirectory(prefix="campaign-emu-") as tmp:
            extra = ["--rig", opts.rig] if opts.rig else []
            with start_emulator(tmp, trace=trace, extra_args=extra) as emu:
                time.sleep(1.5)  # the board boots vented: let the arm come to rest to calibrate
                source = open_source(f"sim:{emu.imu}", base)
                source.start()
                try:
                    for k in keys:
                        res = run(
                            RunOptions(
                                port=emu.port,
                                target=k.target,
                                imu=f"sim:{emu.imu}",
                                rig=rig_for(k.controller, base),
                                log_folder=str(k.folder(out)),
                                settle_s=opts.settle_s,
                                hold_s=opts.hold_s,
                                status_line=False,
                            ),
                            source=source,
                        )
                        if res.exit_code in _SIGNALLED:
                            raise KeyboardInterrupt  # the run stopped at Ctrl-C, board disarmed
                        done.append(k)
                        # judged on the estimate now, on the true arm once the trace is complete
                        yield _judge(k, k.folder(out), base, res.exit_reason, res.exit_code)
                        if res.exit_code and res.log_folder is None:
                            break
                finally:
                    source.close()
    finally:
        if done and trace.exists():
            times, angles = truth_from_trace(trace)
            for k in done:
                meta_path = k.folder(out) / "run.json"
                if meta_path.exists():
                    t0 = json.loads(meta_path.read_text()).get("t0_monotonic")
                    if t0 is not None:
                        _write_truth(k.folder(out), times - t0, angles)


def truth_from_trace(trace: Path) -> tuple[np.ndarray, np.ndarray]:
    """(monotonic time (N,), joint angles (N, 2)) of the emulated arm, from the trace."""
    try:
        rec = read_trace(trace)
    except TraceError as exc:
        raise UserError(str(exc)) from None
    rows = rec.events("plant")
    if not rows:
        raise UserError(f"{trace}: no simulated joint angles in the trace")
    times = np.array([rec.t0 + float(r["t_s"]) for r in rows])
    angles = np.array([tuple(map(float, r["value"].split())) for r in rows])
    return times, angles


def _board(opts: CampaignOptions, keys: list[RunKey], out: Path) -> Iterator[RunOutcome]:
    from host.run.sources import open_source
    from host.run.supervisor import RunOptions, run

    if not opts.port or not opts.imu:
        raise UserError("--engine board needs --port PORT and --imu SRC (e.g. metawear:)")
    base = load_rig(opts.rig)
    source = open_source(opts.imu, base)
    source.start()
    try:
        for i, k in enumerate(keys):
            answer = opts.prompt(
                f"[{i + 1}/{len(keys)}] {k.controller} {k.target} rep {k.rep}: put the arm at "
                "rest and clear of the operator, then press Enter (q + Enter stops) "
            )
            if answer.strip().lower().startswith("q"):
                raise KeyboardInterrupt
            res = run(
                RunOptions(
                    port=opts.port,
                    target=k.target,
                    imu=opts.imu,
                    rig=rig_for(k.controller, base),
                    log_folder=str(k.folder(out)),
                    settle_s=opts.settle_s,
                    hold_s=opts.hold_s,
                ),
                source=source,
            )
            if res.exit_code in _SIGNALLED:
                raise KeyboardInterrupt  # the run stopped at Ctrl-C, board disarmed
            yield _judge(k, k.folder(out), base, res.exit_reason, res.exit_code)
    finally:
        source.close()


# --- the campaign --------------------------------------------------------------


def _finite(x: Any) -> Any:
    """JSON without NaN: NaN and inf become null."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, np.floating | np.integer):
        return _finite(x.item())
    return x


def _check(opts: CampaignOptions) -> None:
    if opts.engine not in ENGINES:
        raise UserError(f"--engine {opts.engine!r}: expected one of {', '.join(ENGINES)}")
    if not 1 <= opts.reps <= 100:
        raise UserError(f"--reps {opts.reps}: expected 1 to 100")
    if not opts.targets:
        raise UserError("--targets: name at least one of P1..P8")
    for t in opts.targets:
        if get_target(t).name == "P0":
            raise UserError("--targets: P0 is the start pose of every run, not a target")
    if not 0 <= opts.jobs <= 64:
        raise UserError(f"--jobs {opts.jobs}: expected 0 (one per core) to 64")
    if any(opts.plant_error) and opts.engine not in ("lockstep", "rp2040"):
        raise UserError(
            "--plant-error: the lockstep and rp2040 engines only (their arm is simulated "
            "in process)"
        )
    if not all(-0.9 <= e <= 2.0 for e in opts.plant_error):
        raise UserError(f"--plant-error {opts.plant_error}: expected fractions from -0.9 to 2")


def _metrics(
    opts: CampaignOptions,
    rig: Rig,
    outcomes: list[RunOutcome],
    planned: int,
    wall_s: float,
    complete: bool,
    stopped: str | None = None,
) -> dict[str, Any]:
    ctrls: dict[str, Any] = {}
    for c in opts.controllers:
        per: dict[str, Any] = {}
        for t in opts.targets:
            reps = sorted(
                (o for o in outcomes if o.key.controller == c and o.key.target == t),
                key=lambda o: o.key.rep,
            )
            judged = [dict(o.metrics, rep=o.key.rep) for o in reps if o.metrics is not None]
            if judged:
                per[get_target(t).name] = aggregate(judged)
        ctrls[c] = {"targets": per}
    return _finite(
        {
            "engine": opts.engine,
            "wall_s": wall_s,
            "seed": opts.seed,
            "reps": opts.reps,
            "targets": [get_target(t).name for t in opts.targets],
            "settle_s": opts.settle_s,
            "hold_s": opts.hold_s,
            "plant_error": {"gain": opts.plant_error[0], "damping": opts.plant_error[1]},
            "rig": {"name": rig.name, "path": rig.path},
            "software_version": __version__,
            "git_commit": git_commit(REPO),
            "runs_planned": planned,
            "runs_done": len(outcomes),
            "runs_failed": [
                {
                    "controller": o.key.controller,
                    "target": o.key.target,
                    "rep": o.key.rep,
                    "exit_reason": o.exit_reason,
                }
                for o in sorted(outcomes, key=lambda o: (o.key.controller, o.key.target, o.key.rep))
                if o.exit_code
            ],
            "complete": complete,
            "stopped": stopped,  # None, INTERRUPTED, or the exit reason of the run that stopped it
            "controllers": ctrls,
        }
    )


def load_runs(out: Path, metrics: dict[str, Any]) -> dict[str, dict[str, list[RunSeries]]]:
    """The judged runs of a campaign folder, as the report draws them."""
    runs: dict[str, dict[str, list[RunSeries]]] = {}
    for c, per in metrics["controllers"].items():
        runs[c] = {}
        for t, agg in per["targets"].items():
            group = []
            for r in agg["reps"]:
                folder = RunKey(c, t, r["rep"]).folder(out)
                group.append(load_series(folder, truth=read_truth(folder)))
            runs[c][t] = group
    return runs


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    tmp.replace(path)


def run_campaign(opts: CampaignOptions, err: Any = None) -> CampaignResult:
    """Run the campaign; Ctrl-C stops it and still leaves the finished runs and their report."""
    _check(opts)
    err = err or sys.stderr
    rig = load_rig(opts.rig)
    for c in opts.controllers:
        rig_for(c, rig)  # a controller that cannot configure this rig fails before any run
    out = Path(opts.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: is a file, not a folder")
    if (out / "runs").exists() and any((out / "runs").iterdir()):
        raise UserError(f"--out {out}: already holds a campaign; choose an empty folder")
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create it ({exc.strerror})") from None
    keys = [
        RunKey(c, get_target(t).name, k)
        for c in opts.controllers
        for t in opts.targets
        for k in range(opts.reps)
    ]
    engine = {"lockstep": _lockstep, "rp2040": _lockstep, "emulator": _emulator, "board": _board}[
        opts.engine
    ]
    outcomes: list[RunOutcome] = []
    t0 = time.perf_counter()
    complete = False
    stopped: str | None = None
    bar = tqdm(
        total=len(keys),
        unit="run",
        desc=f"campaign ({opts.engine})",
        file=err,
        disable=not opts.progress,
        dynamic_ncols=True,
    )
    try:
        for o in engine(opts, keys, out):
            outcomes.append(o)
            bar.update(1)
            errs = [
                v
                for x in outcomes
                if x.metrics
                for v in x.metrics.get("true", x.metrics)["rms_achievable_deg"].values()
            ]
            if errs:
                bar.set_postfix_str(f"mean achievable RMS {np.nanmean(errs):.2f} deg")
        complete = len(outcomes) == len(keys)
        if not complete:  # an engine stops at a run that could not start: every next would not
            stopped = outcomes[-1].exit_reason if outcomes else "no run started"
    except KeyboardInterrupt:
        stopped = INTERRUPTED
        bar.write("interrupted: writing the report of the finished runs", file=err)
    finally:
        bar.close()
    # the emulator's true arm is known once its trace is complete: judge those runs again
    for i, o in enumerate(outcomes):
        folder = o.key.folder(out)
        if o.metrics is not None and "true" not in o.metrics and (folder / "truth.csv").exists():
            outcomes[i] = _judge(o.key, folder, rig, o.exit_reason, o.exit_code)
    metrics = _metrics(opts, rig, outcomes, len(keys), time.perf_counter() - t0, complete, stopped)
    _write_json(out / "metrics.json", metrics)
    md = page = None
    if any(per["targets"] for per in metrics["controllers"].values()):
        runs = load_runs(out, metrics)
        try:
            md, page = write_report(out, metrics, runs, rig)
        except KeyboardInterrupt:
            # Ctrl-C while the figures were drawn: the runs are all kept, and the report
            # (its text at once) says the campaign was stopped
            metrics["complete"] = False
            metrics["stopped"] = INTERRUPTED
            _write_json(out / "metrics.json", metrics)
            md, page = write_report(out, metrics, runs, rig, with_figures=False)
            err.write(
                f"interrupted while the figures were drawn: the report has none; "
                f"{command_hint('report')} {out} draws them\n"
            )
    return CampaignResult(metrics, out, md, page, outcomes)


def rebuild_report(out: Path, rig_path: str | None = None) -> tuple[Path, Path]:
    """``report.md``, ``report.html`` and the figures again, from a campaign folder's
    ``metrics.json`` and run folders (the campaign's own rig file unless ``rig_path``)."""
    path = out / "metrics.json"
    try:
        metrics = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{out}: no metrics.json (is it a campaign folder?)") from None
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read it ({exc})") from None
    if not isinstance(metrics, dict) or not isinstance(metrics.get("controllers"), dict):
        raise UserError(f"{path}: not a campaign's metrics (no controllers)")
    rig = load_rig(rig_path if rig_path is not None else metrics.get("rig", {}).get("path"))
    try:
        runs = load_runs(out, metrics)
    except UserError as exc:
        raise UserError(f"{out}: a run's folder cannot be read: {exc}") from None
    if not any(per["targets"] for per in metrics["controllers"].values()):
        raise UserError(f"{out}: no run was judged, so there is nothing to report")
    return write_report(out, metrics, runs, rig)


def summary_lines(metrics: dict[str, Any]) -> list[str]:
    """The table ``campaign`` prints: per controller and target, the headline figures."""
    lines = []
    src = "true arm" if metrics["engine"] != "board" else "IMU estimate"
    for c, per in metrics["controllers"].items():
        lines.append(
            f"{c} ({metrics['engine']}, {metrics['reps']} reps, errors in deg from the {src}):"
        )
        lines.append(
            f"  {'target':6s} {'type':4s} {'reach s/e':9s} {'RMS s/e':>13s} "
            f"{'achievable s/e':>15s} {'final s/e':>13s} {'wrist mm':>8s} {'switches':>8s}"
        )
        for t, agg in per["targets"].items():
            a = agg.get("true", agg)
            reach = "/".join("y" if agg["reachable"][j] else "n" for j in ("shoulder", "elbow"))

            def pair(d: dict[str, Any], fmt: str = "5.1f") -> str:
                return "/".join("-" if d[j] is None else format(d[j], fmt) for j in d)

            lines.append(
                f"  {t:6s} {get_target(t).type:4s} {reach:9s} {pair(a['rms_deg']):>13s} "
                f"{pair(a['rms_achievable_deg']):>15s} {pair(a['final_deg'], '+5.1f'):>13s} "
                f"{_num(a['wrist_rms_mm']):>8s} {_num(agg['switches'], 0):>8s}"
            )
    return lines


def _num(x: Any, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"
