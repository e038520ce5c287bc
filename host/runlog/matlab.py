"""A run or a campaign as a MATLAB ``.mat`` file (what the paper's lab analysed with).

``softwear export RUN_DIR --mat run.mat`` writes the run's log as column
vectors named with their units, so ``load run.mat; plot(t_s, elbow_estimate_deg)``
works as it reads:

- ``t_s`` (host time since the run started), ``t_board_ms``, ``seq``...;
- per joint ``<joint>_setpoint_deg``, ``<joint>_estimate_deg`` (the IMU
  estimate the board saw, NaN where invalid), ``<joint>_valid`` and the
  controller output ``<joint>_u_pct``; in simulation the true arm on its own
  time base, ``true_t_s`` with ``<joint>_true_deg``;
- per channel ``pump<i>_duty_pct`` and ``vent<i>_open_pct``;
- ``state`` (a cell array of the board's state names), ``fault_bits`` (the
  sticky bits; ``fault_bit_values`` names them), ``rtt_ms``;
- ``meta``: what ``run.json`` says (target, exit reason, phases, rig...),
  and ``run_json``, the sidecar's text, so nothing is lost;
- ``description``: every variable's unit and meaning.

A campaign folder (``softwear campaign --out DIR``) becomes one struct per
run, named ``<controller>_<target>_rep<k>`` (``paper_P4_rep0``) with the
fields above (its ``meta`` also names the ``controller`` and ``rep``), plus
``metrics``: one row per judged run (``controller``, ``target``, ``rep``,
``variable`` naming the run's struct, then ``shoulder_rms_deg``,
``true_elbow_final_deg``...) as a struct of columns (``struct2table(metrics)``
makes it a MATLAB table), and ``campaign``: the campaign's settings and
``metrics_json``, the text of ``metrics.json``.

Every name is a valid MATLAB identifier: letters, digits and ``_``, a letter
first, at most 63 characters.

    export(Path("runs/compare"), Path("compare.mat"))
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

from host.errors import UserError
from host.rig import JOINT_NAMES, N_CHANNELS
from host.runlog.read import RunRecord, is_run_folder, read_run
from protocol import table

MAX_NAME = 63  # MATLAB's namelengthmax
_JOINT = dict(zip(("s", "e"), JOINT_NAMES, strict=True))

# Log column -> (MATLAB name, factor, unit and meaning). Angles go to degrees.
_RAD_TO_DEG = 180.0 / math.pi
_FIELDS: dict[str, tuple[str, float, str]] = {
    "t_host_s": ("t_s", 1.0, "s, host time since the run started (the log's clock)"),
    "t_board_ms": ("t_board_ms", 1.0, "ms, the board's ticks_ms in the freshest TELEMETRY"),
    "seq": ("seq", 1.0, "seq of the STREAM sent this tick"),
    "telemetry_seq": ("telemetry_seq", 1.0, "seq of the freshest TELEMETRY"),
    "last_seq": ("last_seq", 1.0, "the STREAM seq that TELEMETRY echoes"),
    "u_s_pct": ("shoulder_u_pct", 1.0, "%, the board's controller output, shoulder"),
    "u_e_pct": ("elbow_u_pct", 1.0, "%, the board's controller output, elbow"),
    "faults": ("fault_bits", 1.0, "sticky FAULTS bits (see fault_bit_values)"),
    "rtt_ms": ("rtt_ms", 1.0, "ms, STREAM to the first TELEMETRY echoing it"),
}
for _k, _j in _JOINT.items():
    _FIELDS[f"setpoint_{_k}_rad"] = (f"{_j}_setpoint_deg", _RAD_TO_DEG, f"deg, {_j} setpoint")
    _FIELDS[f"measured_{_k}_rad"] = (
        f"{_j}_estimate_deg",
        _RAD_TO_DEG,
        f"deg, {_j} angle the board saw (IMU estimate), NaN where invalid",
    )
    _FIELDS[f"valid_{_k}"] = (f"{_j}_valid", 1.0, f"1 where the {_j} estimate was valid")
for _c in range(N_CHANNELS):
    _FIELDS[f"pump{_c}_pct"] = (f"pump{_c}_duty_pct", 1.0, f"%, applied pump duty, channel {_c}")
    _FIELDS[f"vent{_c}_pct"] = (f"vent{_c}_open_pct", 1.0, f"%, vent valve opening, channel {_c}")
_BOOL_COLUMNS = {"valid_s", "valid_e"}


def identifier(name: str) -> str:
    """``name`` as a MATLAB identifier (``P4 rep 0`` -> ``P4_rep_0``, ``0x`` -> ``x0x``)."""
    s = re.sub(r"[^A-Za-z0-9_]", "_", name)
    if not s or not s[0].isalpha():
        s = "x" + s
    return s[:MAX_NAME]


def _unique(name: str, taken: set[str]) -> str:
    base, n = identifier(name), 1
    out = base
    while out in taken:
        n += 1
        tail = f"_{n}"
        out = base[: MAX_NAME - len(tail)] + tail
    taken.add(out)
    return out


def _mat(value: Any) -> Any:
    """A JSON-like value as savemat takes it: dicts to structs, None to [], text lists to cells."""
    if value is None:
        return np.zeros((0, 0))
    if isinstance(value, dict):
        taken: set[str] = set()
        return {_unique(str(k), taken): _mat(v) for k, v in value.items()}
    if isinstance(value, bool):
        return np.bool_(value)
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, list | tuple):
        if value and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            return np.asarray(value, dtype=float)
        cell = np.empty((len(value),), dtype=object)
        for i, v in enumerate(value):
            cell[i] = _mat(v)
        return cell
    return str(value)


def _cell(texts: list[str]) -> np.ndarray:
    out = np.empty((len(texts), 1), dtype=object)
    for i, t in enumerate(texts):
        out[i, 0] = t
    return out


def run_struct(rec: RunRecord) -> dict[str, Any]:
    """The MATLAB variables of one run (see the module's docstring)."""
    out: dict[str, Any] = {}
    desc: dict[str, str] = {}
    taken: set[str] = set()
    for col in rec.header:
        if col == "state":
            name = _unique("state", taken)
            out[name] = _cell(rec.text(col))
            desc[name] = "the board's state in the freshest TELEMETRY ('' before the first)"
            continue
        mat_name, factor, what = _FIELDS.get(col, (col, 1.0, f"log column {col}"))
        name = _unique(mat_name, taken)
        v = rec.column(col) * factor
        out[name] = (v == 1.0) if col in _BOOL_COLUMNS else v
        desc[name] = what
    if rec.truth is not None:
        tt, qq = rec.truth
        name = _unique("true_t_s", taken)
        out[name] = tt
        desc[name] = "s, time of each true sample, on the log's clock (simulation)"
        for j, joint in enumerate(JOINT_NAMES):
            name = _unique(f"{joint}_true_deg", taken)
            out[name] = qq[:, j] * _RAD_TO_DEG
            desc[name] = f"deg, the simulated arm's true {joint} angle at true_t_s"
    out["fault_bit_values"] = {name: float(bit) for bit, name, _doc in table.FAULTS}
    desc["fault_bit_values"] = "the value of each fault's bit in fault_bits"
    out["meta"] = _mat(_meta(rec))
    desc["meta"] = "from run.json: target, exit reason, phases, rig, versions"
    out["run_json"] = json.dumps(rec.meta, indent=1, default=str)
    desc["run_json"] = "the text of run.json (jsondecode(run_json) in MATLAB)"
    out["description"] = desc
    return out


def _meta(rec: RunRecord) -> dict[str, Any]:
    m = rec.meta
    keep = (
        "target",
        "controller",
        "exit_reason",
        "start_time",
        "end_time",
        "port",
        "imu",
        "stream_hz",
        "return_to_start_s",
        "settle_s",
        "trajectory_start_s",
        "trajectory_duration_s",
        "hold_s",
        "rows",
        "software_version",
        "git_commit",
        "protocol_hash",
        "rig_path",
        "summary",
        "rig",
    )
    out = {k: m[k] for k in keep if k in m}
    out["folder"] = str(rec.folder)
    out["cut_rows"] = rec.cut_rows
    return out


@dataclass(frozen=True)
class Exported:
    path: Path
    runs: int
    variables: list[str]
    metrics_rows: int = 0


def _flatten(rep: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A run's metrics as one row: ``{"rms_deg": {"elbow": x}}`` -> ``{"elbow_rms_deg": x}``."""
    row: dict[str, Any] = {}
    for key, v in rep.items():
        if key == "true" and isinstance(v, dict):
            row.update(_flatten(v, prefix + "true_"))
        elif isinstance(v, dict):
            for sub, x in v.items():
                row[f"{prefix}{sub}_{key}"] = x
        elif isinstance(v, list):
            row[prefix + key] = ", ".join(str(x) for x in v)
        else:
            row[prefix + key] = v
    return row


def metrics_table(
    metrics: dict[str, Any], names: dict[tuple[str, str, int], str]
) -> dict[str, Any]:
    """One row per judged run of ``metrics.json``, as a struct of equal-length columns."""
    rows: list[dict[str, Any]] = []
    for ctrl, per in metrics.get("controllers", {}).items():
        for target, agg in per.get("targets", {}).items():
            for rep in agg.get("reps", []):
                k = int(rep["rep"])
                head = {
                    "controller": ctrl,
                    "target": target,
                    "rep": k,
                    "variable": names.get((ctrl, target, k), ""),
                }
                rows.append(head | _flatten({x: y for x, y in rep.items() if x != "rep"}))
    columns: list[str] = []
    for r in rows:
        columns += [c for c in r if c not in columns]
    table_: dict[str, Any] = {}
    taken: set[str] = set()
    for c in columns:
        vals = [r.get(c) for r in rows]
        texts = [v for v in vals if v is not None and not isinstance(v, bool | int | float)]
        name = _unique(c, taken)
        if texts:
            table_[name] = _cell(["" if v is None else str(v) for v in vals])
        elif vals and all(isinstance(v, bool) for v in vals):
            table_[name] = np.array(vals, dtype=bool).reshape(-1, 1)
        else:
            table_[name] = np.array(
                [math.nan if v is None else float(v) for v in vals], dtype=float
            ).reshape(-1, 1)
    return table_


def _save(path: Path, variables: dict[str, Any]) -> None:
    if path.suffix.lower() != ".mat":
        raise UserError(f"--mat {path}: expected a file name ending in .mat")
    if path.is_dir():
        raise UserError(f"--mat {path}: is a folder")
    if not path.parent.resolve().is_dir():
        raise UserError(f"--mat {path}: the folder {path.parent} does not exist")
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            scipy.io.savemat(f, variables, oned_as="column", long_field_names=True)
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UserError(f"cannot write {path}: {exc.strerror or exc}") from None


def export_run(folder: Path, path: Path) -> Exported:
    """One run folder to ``path``: its variables at the top level of the file."""
    return export_record(read_run(folder), path)


def export_record(rec: RunRecord, path: Path) -> Exported:
    """A run already read (with its true arm from elsewhere, say) to ``path``."""
    variables = run_struct(rec)
    _save(path, variables)
    return Exported(path, 1, list(variables))


def campaign_runs(folder: Path) -> list[tuple[str, str, int, Path]]:
    """(controller, target, rep, folder) of every run folder under ``folder/runs``."""
    found = []
    for d in (folder / "runs").glob("*/*/rep*"):
        m = re.fullmatch(r"rep(\d+)", d.name)
        if m and is_run_folder(d):
            found.append((d.parent.parent.name, d.parent.name, int(m.group(1)), d))
    return sorted(found, key=lambda x: (x[0], x[1], x[2]))


def export_campaign(folder: Path, path: Path) -> Exported:
    """A campaign folder to ``path``: a struct per run, the metrics table, the settings."""
    try:
        text = (folder / "metrics.json").read_text(encoding="utf-8")
        metrics = json.loads(text)
    except OSError as exc:
        raise UserError(f"{folder}: cannot read metrics.json ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise UserError(f"{folder}: metrics.json is not valid JSON ({exc})") from None
    runs = campaign_runs(folder)
    if not runs:
        raise UserError(
            f"{folder}: a campaign folder without runs (runs/<controller>/<target>/rep<k>)"
        )
    taken = {"metrics", "campaign"}
    variables: dict[str, Any] = {}
    names: dict[tuple[str, str, int], str] = {}
    for ctrl, target, rep, d in runs:
        name = _unique(f"{ctrl}_{target}_rep{rep}", taken)
        names[(ctrl, target, rep)] = name
        variables[name] = run_struct(read_run(d))
        # the campaign's own record of the run (run.json's rig text names the file's law)
        variables[name]["meta"] |= {"controller": ctrl, "rep": float(rep)}
    variables["metrics"] = metrics_table(metrics, names)
    settings = {k: v for k, v in metrics.items() if k != "controllers"}
    variables["campaign"] = _mat(settings) | {"metrics_json": text, "folder": str(folder)}
    _save(path, variables)
    rows = len(next(iter(variables["metrics"].values()), []))
    return Exported(path, len(runs), list(variables), rows)


def export(folder: str | Path, path: str | Path) -> Exported:
    """A run folder or a campaign folder to a ``.mat`` file."""
    folder, path = Path(folder), Path(path)
    if folder.is_dir() and (folder / "metrics.json").exists() and (folder / "runs").is_dir():
        return export_campaign(folder, path)
    return export_run(folder, path)
