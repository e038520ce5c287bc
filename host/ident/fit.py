"""System identification: fit ``b / (s^2 + a1 s + a0)`` to open-loop PWM-step records.

The paper identified each actuator with MATLAB's ``tfest`` from PWM-step
responses (Sec. III-C, eq. 9, Fig. 5/6 top). This module does the same, in the
open, on records written by ``softwear sysid record`` (or any CSV with
the columns ``time_s``, ``duty_pct``, ``angle_rad``):

    records = [read_record(p) for p in paths]
    fit = fit_records(records, order=2)
    fit.num, fit.den, fit.fit_percent, fit.wn_rad_s, fit.zeta

Method (and why)
----------------
*Data.* Each record is one step: samples at rest before the command (duty 0),
then the duty held. The angle is measured by IMUs calibrated at rest, so only
changes are meaningful: the output is the angle minus its mean before the
first change of duty (the first sample if there is none), in degrees, and the
input is the duty in percent, held from each sample to the next (the recorder
writes a row at the instant each duty takes effect). Records may differ in
length and sample times; nothing is resampled.

*Model.* ``G(s) = b / (s^n + a_1 s^(n-1) + ... + a_n)`` (n = 2 by default: the
paper's spring-mass-damper form), optionally in series with a first-order
input lag ``1 / (tau s + 1)`` and a dead time ``e^(-theta s)``, each fixed or
fitted. Their response to a record's input is the superposition of the unit
step response at each change of duty, the step response computed exactly on a
1 ms grid (zero-order-hold discretisation of the state-space model, one
``lfilter`` pass) and interpolated at the sample times; the interpolation
error of a response this smooth is below 1e-6 of its size.

*Fit.* First a linear least-squares estimate from the integrated equation
(``y + a_1 I[y] + ... + a_n I^n[y] = b I^n[u]``, I = integration from rest):
integrals average the sensor noise out, and the estimate gets the frequency of
a lightly damped mode right, which an output-error search started far away
could miss. Then scipy's ``least_squares`` minimises the output error over
all records at once, as ``tfest`` does. Standard deviations come from the
Jacobian at the optimum (``s^2 (J^T J)^-1``, ``s^2`` the residual variance),
propagated to the DC gain, natural frequency and damping ratio to first order.
The fit percentage is MATLAB's, ``100 (1 - ||y - y_hat|| / ||y - mean(y)||)``,
per record and over all records (each record about its own mean).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
import scipy.signal

from host.errors import UserError

COLUMNS = ("time_s", "duty_pct", "angle_rad")
MIN_SAMPLES = 20
MIN_DUTY_STEP_PCT = 0.5  # a smaller change of duty is no excitation
_GRID_S = 1e-3
_MAX_LAG_S = 2.0
_MAX_DELAY_S = 1.0


@dataclass(frozen=True)
class StepRecord:
    """One step record: sample times (s), the duty in force (%), the measured angle (rad)."""

    name: str
    time_s: np.ndarray
    duty_pct: np.ndarray
    angle_rad: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def output_deg(self) -> np.ndarray:
        """The angle in degrees relative to its value at rest before the first change of duty."""
        changes = np.flatnonzero(np.abs(np.diff(self.duty_pct)) > 0)
        first = int(changes[0]) + 1 if changes.size else 1
        base = float(np.mean(self.angle_rad[:first]))
        return np.degrees(self.angle_rad - base)


def check_record(rec: StepRecord) -> None:
    """UserError (one line, naming the record) unless the record can be fitted."""
    t, u, y = rec.time_s, rec.duty_pct, rec.angle_rad
    if len(t) < MIN_SAMPLES:
        raise UserError(f"{rec.name}: {len(t)} samples, need at least {MIN_SAMPLES}")
    for col, v in zip(COLUMNS, (t, u, y), strict=True):
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise UserError(
                f"{rec.name}: {col} is not a finite number at data row {int(bad[0]) + 1}"
            )
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        i = int(back[0]) + 1
        raise UserError(
            f"{rec.name}: time_s does not increase at data row {i + 1} "
            f"({t[i - 1]:.6g} then {t[i]:.6g})"
        )
    if float(np.ptp(u)) < MIN_DUTY_STEP_PCT:
        raise UserError(
            f"{rec.name}: no excitation: duty_pct stays within {float(np.ptp(u)):.3g} % "
            f"(a step of at least {MIN_DUTY_STEP_PCT} % is needed)"
        )
    if float(np.ptp(y)) == 0.0:
        raise UserError(f"{rec.name}: angle_rad never changes: the joint did not respond")


def read_record(path: str | Path) -> StepRecord:
    """Read a step CSV (and its JSON sidecar, if any); UserError for anything unusable."""
    p = Path(path)
    try:
        with open(p, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise UserError(
                    f"{p}: missing column(s) {', '.join(missing)}; expected {', '.join(COLUMNS)}"
                )
            rows = list(reader)
    except OSError as exc:
        raise UserError(f"{p}: cannot read ({exc.strerror})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise UserError(f"{p}: not a CSV text file ({exc})") from None
    cols: dict[str, list[float]] = {c: [] for c in COLUMNS}
    for i, row in enumerate(rows, start=1):
        for c in COLUMNS:
            text = (row.get(c) or "").strip()
            try:
                cols[c].append(float(text))
            except ValueError:
                raise UserError(f"{p}: {c} = {text!r} at data row {i} is not a number") from None
    meta: dict[str, Any] = {}
    side = p.with_suffix(".json")
    if side.exists():
        try:
            meta = json.loads(side.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            meta = {}
    t, u, y = (np.asarray(cols[c], dtype=float) for c in COLUMNS)
    rec = StepRecord(p.name, t, u, y, meta=meta)
    check_record(rec)
    return rec


# --- the model -------------------------------------------------------------------


@dataclass(frozen=True)
class ModelSpec:
    """What is fitted: the order of ``den``, and the input lag and dead time (None = fit)."""

    order: int = 2
    input_lag_s: float | None = 0.0
    delay_s: float | None = 0.0

    @property
    def n_params(self) -> int:
        return 1 + self.order + (self.input_lag_s is None) + (self.delay_s is None)

    def unpack(self, x: np.ndarray) -> tuple[float, np.ndarray, float, float]:
        """(b, [a_1..a_n], tau, theta) from the parameter vector."""
        n = self.order
        i = 1 + n
        tau = self.input_lag_s
        if tau is None:
            tau = float(x[i])
            i += 1
        theta = self.delay_s
        if theta is None:
            theta = float(x[i])
        return float(x[0]), np.asarray(x[1 : 1 + n], dtype=float), tau, theta


def step_response(b: float, a: np.ndarray, tau: float, horizon_s: float) -> np.ndarray:
    """Unit step response of ``b / (den(s) (tau s + 1))`` on the 1 ms grid, exact at its points."""
    den = np.concatenate(([1.0], a))
    if tau > 0.0:
        den = np.polymul(den, [tau, 1.0])
    n = int(math.ceil(horizon_s / _GRID_S)) + 2
    numd, dend, _dt = scipy.signal.cont2discrete(([b], den), _GRID_S, method="zoh")
    return np.asarray(scipy.signal.lfilter(np.ravel(numd), dend, np.ones(n)), dtype=float)


def simulate(rec: StepRecord, b: float, a: np.ndarray, tau: float, theta: float) -> np.ndarray:
    """The model's output (deg from rest) at the record's sample times."""
    t = rec.time_s
    h = step_response(b, a, tau, float(t[-1] - t[0]) + _GRID_S)
    grid = np.arange(h.size) * _GRID_S
    u = rec.duty_pct
    y = np.zeros_like(t)
    du = np.diff(u, prepend=0.0)
    for k in np.flatnonzero(du):
        lag = t - t[k] - theta
        on = lag > 0
        y[on] += du[k] * np.interp(lag[on], grid, h)
    return y


def _integral(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.zeros_like(v)
    out[1:] = np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))
    return out


def _initial_guess(records: Sequence[StepRecord], order: int) -> np.ndarray:
    rows = []
    rhs = []
    for rec in records:
        t, y = rec.time_s, rec.output_deg
        # the input as held between samples, integrated exactly once, then by trapezoids
        iu = np.zeros_like(t)
        iu[1:] = np.cumsum(rec.duty_pct[:-1] * np.diff(t))
        iy = [y]
        for _ in range(order):
            iy.append(_integral(t, iy[-1]))
        for _ in range(order - 1):
            iu = _integral(t, iu)
        rows.append(np.column_stack([iu] + [-iy[k] for k in range(1, order + 1)]))
        rhs.append(y)
    sol = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    b = sol[0]
    a = np.abs(sol[1:])  # a stable guess; the search sets them right
    if not np.all(np.isfinite(sol)) or b == 0.0:
        raise UserError("the records do not determine a model (no response to the steps?)")
    return np.concatenate(([b], np.maximum(a, 1e-3)))


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    """MATLAB's normalised root-mean-square fit, in percent (100 = perfect)."""
    spread = float(np.linalg.norm(y - np.mean(y)))
    if spread == 0.0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y - y_hat)) / spread)


@dataclass
class FitResult:
    """An identified model, in PWM % -> degrees, with 1-sigma uncertainties."""

    num: list[float]
    den: list[float]
    num_std: list[float]
    den_std: list[float]
    input_lag_s: float
    input_lag_std_s: float | None
    delay_s: float
    delay_std_s: float | None
    fit_percent: float
    fit_percent_per_record: list[float]
    dc_gain: float
    dc_gain_std: float | None
    wn_rad_s: float | None
    wn_std_rad_s: float | None
    zeta: float | None
    zeta_std: float | None
    records: list[str]
    samples: int
    residual_std_deg: float

    def as_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["input_unit"] = "pct"
        d["output_unit"] = "deg"
        return d


def _derived(b: float, a: np.ndarray) -> np.ndarray:
    """(dc gain, wn, zeta) of b / den(s); wn and zeta of the slowest complex pair, or nan."""
    dc = b / a[-1] if a[-1] != 0.0 else math.inf
    if a.size == 2:
        wn = math.sqrt(a[1]) if a[1] > 0 else float("nan")
        return np.array([dc, wn, a[0] / (2.0 * wn) if wn > 0 else float("nan")])
    poles = np.roots(np.concatenate(([1.0], a)))
    pairs = [p for p in poles if p.imag > 0]
    if not pairs:
        return np.array([dc, float("nan"), float("nan")])
    p = min(pairs, key=abs)
    return np.array([dc, abs(p), -p.real / abs(p)])


def fit_records(records: Sequence[StepRecord], spec: ModelSpec | None = None) -> FitResult:
    """Fit one model to all ``records`` at once (see the module docstring)."""
    spec = spec or ModelSpec()
    if not records:
        raise UserError("no records to fit")
    if not 1 <= spec.order <= 4:
        raise UserError(f"--order {spec.order}: expected 1 to 4")
    n = spec.order
    ys = [r.output_deg for r in records]
    x0 = list(_initial_guess(records, n))
    lo = [-np.inf] + [0.0] * n
    hi = [np.inf] * (1 + n)
    if spec.input_lag_s is None:
        x0.append(0.02)
        lo.append(0.0)
        hi.append(_MAX_LAG_S)
    if spec.delay_s is None:
        x0.append(0.01)
        lo.append(0.0)
        hi.append(_MAX_DELAY_S)

    def residuals(x: np.ndarray) -> np.ndarray:
        b, a, tau, theta = spec.unpack(x)
        return np.concatenate(
            [y - simulate(r, b, a, tau, theta) for r, y in zip(records, ys, strict=True)]
        )

    start = np.clip(np.asarray(x0, dtype=float), np.asarray(lo) + 1e-9, hi)
    sol = scipy.optimize.least_squares(
        residuals, start, bounds=(lo, hi), x_scale="jac", method="trf", xtol=1e-12, ftol=1e-12
    )
    x = sol.x
    r = sol.fun
    n_obs = r.size
    dof = max(n_obs - x.size, 1)
    s2 = float(r @ r) / dof
    cov = _covariance(sol.jac, s2)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None)) if cov is not None else None
    b, a, tau, theta = spec.unpack(x)
    derived = _derived(b, a)
    dstd: list[float | None] = [None, None, None]
    if cov is not None:
        jd = np.zeros((3, x.size))
        for i in range(1 + n):
            step = 1e-6 * max(abs(x[i]), 1e-6)
            xp = x.copy()
            xp[i] += step
            bp, ap, _t, _d = spec.unpack(xp)
            jd[:, i] = (_derived(bp, ap) - derived) / step
        dcov = jd @ cov @ jd.T
        dstd = [float(math.sqrt(max(v, 0.0))) for v in np.diag(dcov)]
    fits = []
    num_all = []
    den_all = []
    for rec, y in zip(records, ys, strict=True):
        y_hat = simulate(rec, b, a, tau, theta)
        fits.append(fit_percent(y, y_hat))
        num_all.append(y - y_hat)
        den_all.append(y - np.mean(y))
    total = 100.0 * (
        1.0
        - float(np.linalg.norm(np.concatenate(num_all)))
        / float(np.linalg.norm(np.concatenate(den_all)))
    )
    i_lag = 1 + n
    lag_std = float(std[i_lag]) if std is not None and spec.input_lag_s is None else None
    i_del = i_lag + (spec.input_lag_s is None)
    del_std = float(std[i_del]) if std is not None and spec.delay_s is None else None
    finite = [None if not math.isfinite(v) else float(v) for v in derived]
    return FitResult(
        num=[b],
        den=[1.0, *[float(v) for v in a]],
        num_std=[float(std[0])] if std is not None else [math.nan],
        den_std=[0.0, *[float(v) for v in std[1 : 1 + n]]] if std is not None else [],
        input_lag_s=tau,
        input_lag_std_s=lag_std,
        delay_s=theta,
        delay_std_s=del_std,
        fit_percent=total,
        fit_percent_per_record=fits,
        dc_gain=float(derived[0]),
        dc_gain_std=dstd[0],
        wn_rad_s=finite[1],
        wn_std_rad_s=dstd[1] if finite[1] is not None else None,
        zeta=finite[2],
        zeta_std=dstd[2] if finite[2] is not None else None,
        records=[r.name for r in records],
        samples=n_obs,
        residual_std_deg=math.sqrt(s2),
    )


def _covariance(jac: np.ndarray, s2: float) -> np.ndarray | None:
    try:
        return np.linalg.inv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        return None


def describe(
    fit: FitResult, reference: tuple[Sequence[float], Sequence[float]] | None = None
) -> str:
    """The fit in words, one quantity a line; with ``reference`` (num, den), the deviations."""

    def pm(v: float, s: float | None) -> str:
        return f"{v:.5g} +/- {s:.2g}" if s is not None and math.isfinite(s) else f"{v:.5g}"

    den = fit.den
    lines = [
        f"model: {fit.num[0]:.4g} / ({poly(den)})   (PWM % -> deg)",
        f"b = {pm(fit.num[0], fit.num_std[0] if fit.num_std else None)}",
    ]
    for i in range(1, len(den)):
        lines.append(f"a{len(den) - 1 - i} = {pm(den[i], fit.den_std[i] if fit.den_std else None)}")
    if fit.input_lag_std_s is not None or fit.input_lag_s:
        lines.append(f"input lag = {pm(fit.input_lag_s, fit.input_lag_std_s)} s")
    if fit.delay_std_s is not None or fit.delay_s:
        lines.append(f"dead time = {pm(fit.delay_s, fit.delay_std_s)} s")
    lines.append(f"DC gain = {pm(fit.dc_gain, fit.dc_gain_std)} deg/%")
    if fit.wn_rad_s is not None and fit.zeta is not None:
        lines.append(f"natural frequency = {pm(fit.wn_rad_s, fit.wn_std_rad_s)} rad/s")
        lines.append(f"damping ratio = {pm(fit.zeta, fit.zeta_std)}")
    per = ", ".join(f"{v:.1f}" for v in fit.fit_percent_per_record)
    lines.append(
        f"fit = {fit.fit_percent:.2f} % over {len(fit.records)} record(s), {fit.samples} samples "
        f"(per record: {per}); residual std {fit.residual_std_deg:.3g} deg"
    )
    if reference is not None:
        lines.append(compare(fit, reference))
    return "\n".join(lines)


def deviations(
    fit: FitResult, reference: tuple[Sequence[float], Sequence[float]]
) -> dict[str, float]:
    """Relative deviation of b and each a_i from a reference model (same normalisation)."""
    num, den = reference
    d0 = float(den[0])
    out = {"b": fit.num[0] / (float(num[-1]) / d0) - 1.0}
    ref_a = [float(c) / d0 for c in den[1:]]
    if len(ref_a) == len(fit.den) - 1:
        for i, (got, want) in enumerate(zip(fit.den[1:], ref_a, strict=True)):
            out[f"a{len(ref_a) - 1 - i}"] = got / want - 1.0 if want else math.nan
    return out


def compare(fit: FitResult, reference: tuple[Sequence[float], Sequence[float]]) -> str:
    dev = deviations(fit, reference)
    worst = max(abs(v) for v in dev.values())
    parts = ", ".join(f"{k} {100 * v:+.2f} %" for k, v in dev.items())
    return f"vs the rig's model: {parts} (largest {100 * worst:.2f} %)"


def poly(coeffs: Sequence[float], var: str = "s") -> str:
    """``[1, 0.27, 36.9]`` -> ``'s^2 + 0.27 s + 36.9'``."""
    n = len(coeffs) - 1
    terms = []
    for i, c in enumerate(coeffs):
        p = n - i
        mono = f"{var}^{p}" if p > 1 else (var if p == 1 else "")
        coef = "" if (c == 1.0 and p > 0) else f"{c:.4g}"
        terms.append(" ".join(x for x in (coef, mono) if x))
    return " + ".join(terms)


def plot_fit(records: Sequence[StepRecord], fit: FitResult, path: str | Path) -> None:
    """Measured and fitted step responses, one colour per record (the paper's Fig. 6 top)."""
    from matplotlib.figure import Figure

    from host.figure import save_figure

    b, a = fit.num[0], np.asarray(fit.den[1:])
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    for i, rec in enumerate(records):
        color = f"C{i % 10}"
        t = rec.time_s - rec.time_s[0]
        ax.plot(t, rec.output_deg, ".", ms=2, color=color, alpha=0.5)
        label = f"{rec.name} ({fit.fit_percent_per_record[i]:.1f} %)"
        y_hat = simulate(rec, b, a, fit.input_lag_s, fit.delay_s)
        ax.plot(t, y_hat, "-", lw=1.2, color=color, label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle from rest (deg)")
    ax.set_title(
        f"measured (dots) and fitted (lines): {b:.4g} / (s^2 + {a[0]:.4g} s + {a[-1]:.4g})"
        if a.size == 2
        else "measured (dots) and fitted (lines)",
        fontsize=9,
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
