"""`--json` of workspace, singularities and demo say what their text says; Fig. 4's markers sit
where each panel's determinant vanishes (checked against the paper's forward kinematics)."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from host.cli import main
from host.geometry.kinematics import find_singularities
from host.geometry.plots import singularities_figure

D_SE = D_EW = 0.07  # the paper's links (m)
H = math.pi / 2
# The paper's Fig. 4 caption: arm extended (0, 0), (pi/2, 0); elbow flexed (0, pi/2), (pi/2, pi/2).
PAPER_CONFIGS = [(0.0, 0.0), (H, 0.0), (0.0, H), (H, H)]
PANELS = ("J1", "J2", "J3")
ROWS = {"J1": (0, 1), "J2": (0, 2), "J3": (1, 2)}  # J1..J3 drop the third, second, first row


def _fk(ts: float, te: float) -> np.ndarray:
    """The paper's forward kinematics (eq. 2), written out here."""
    reach = D_SE + D_EW * math.cos(te)
    return np.array([math.cos(ts) * reach, math.sin(ts) * reach, D_EW * math.sin(te)])


def _det_mm2(name: str, ts: float, te: float) -> float:
    """det of the sub-Jacobian, from central differences of the forward kinematics."""
    h = 1e-6
    j = np.column_stack(
        [
            (_fk(ts + h, te) - _fk(ts - h, te)) / (2 * h),
            (_fk(ts, te + h) - _fk(ts, te - h)) / (2 * h),
        ]
    )
    return float(np.linalg.det(j[list(ROWS[name])])) * 1e6


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    assert rc == 0, err
    return out, err


def test_each_panel_marks_the_configurations_where_its_determinant_vanishes():
    found = find_singularities(D_SE, D_EW, (0.0, H), (0.0, H))
    assert sorted((round(s.theta_s_rad, 6), round(s.theta_e_rad, 6)) for s in found) == sorted(
        (round(a, 6), round(b, 6)) for a, b in PAPER_CONFIGS
    )
    fig = singularities_figure(D_SE, D_EW, (0.0, H), (0.0, H), found)
    marked_anywhere = set()
    for name in PANELS:
        ax = next(a for a in fig.axes if a.get_title().startswith(f"det {name}"))
        marks = [
            ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith(f"singular:{name}:")
        ]
        got = sorted((round(ln.get_xdata()[0], 6), round(ln.get_ydata()[0], 6)) for ln in marks)
        want = sorted(
            (round(a, 6), round(b, 6)) for a, b in PAPER_CONFIGS if abs(_det_mm2(name, a, b)) < 1e-3
        )
        assert got == want and len(want) >= 2, name
        # the configurations left off this panel are far from singular for it (J1: 4900 mm^2)
        for a, b in PAPER_CONFIGS:
            if (round(a, 6), round(b, 6)) not in got:
                assert abs(_det_mm2(name, a, b)) > 4000, (name, a, b)
        marked_anywhere.update(got)
        # no marker of any other kind on the panel
        assert all(ln in marks for ln in ax.get_lines() if ln.get_marker() not in ("None", None))
    assert len(marked_anywhere) == 4
    # the legend names each configuration once, with the determinants that vanish there
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert len(legend) == 4 and all("= 0" in t for t in legend)
    assert any(r"(\pi/2, \pi/2)" in t and "det J2, J3" in t for t in legend)


def test_singularities_json_says_what_the_text_says(capsys, tmp_path):
    text, _ = _run(capsys, "singularities")
    png = tmp_path / "s.png"
    out, _ = _run(capsys, "singularities", "--json", "--plot", str(png))
    doc = json.loads(out)
    assert doc["rig"] == "paper-rig" and doc["plot"] == str(png) and png.stat().st_size > 20_000
    lines = re.findall(
        r"\(([-0-9.]+), ([-0-9.]+)\) rad = \(([-0-9.]+), ([-0-9.]+)\) deg: det ([J0-9, ]+) = 0 "
        r"\((\w+)\); wrist \(([-+0-9., ]+)\) m",
        text,
    )
    assert len(lines) == len(doc["singularities"]) == 4
    for (ts, te, ds, de, dets, kind, wrist), s in zip(lines, doc["singularities"], strict=True):
        assert s["theta_s_rad"] == pytest.approx(float(ts), abs=1e-4)
        assert s["theta_e_rad"] == pytest.approx(float(te), abs=1e-4)
        assert s["theta_s_deg"] == pytest.approx(float(ds), abs=0.05)
        assert s["theta_e_deg"] == pytest.approx(float(de), abs=0.05)
        assert s["vanishing"] == dets.split(", ") and s["kind"] == kind
        assert s["wrist_m"] == pytest.approx([float(v) for v in wrist.split(", ")], abs=1e-4)
        # and the determinants named are those that vanish there, by the paper's FK
        zero = [n for n in PANELS if abs(_det_mm2(n, s["theta_s_rad"], s["theta_e_rad"])) < 1e-3]
        assert s["vanishing"] == zero
    mu = float(re.search(r"min sqrt\(det\(J\^T J\)\) = ([0-9.]+) mm\^2", text).group(1))
    assert doc["min_manipulability_mm2"] == pytest.approx(mu, abs=0.05)
    assert "wrote" not in out  # stdout is the JSON alone


def test_workspace_json_says_what_the_text_says(capsys):
    text, _ = _run(capsys, "workspace")
    doc = json.loads(_run(capsys, "workspace", "--json")[0])
    m = re.search(
        r"(\d+) wrist samples, (\d+) triangles .*alpha = ([0-9.]+) rad.* area ([0-9.]+)", text
    )
    assert (doc["samples"], doc["triangles"]) == (int(m.group(1)), int(m.group(2)))
    assert doc["alpha_rad"] == pytest.approx(float(m.group(3)), abs=1e-4)
    assert doc["area_cm2"] == pytest.approx(float(m.group(4)), abs=0.005)
    ext = re.search(r"extent x \[(.*?)\] m, y \[(.*?)\] m, z \[(.*?)\] m", text)
    for axis, span in zip("xyz", ext.groups(), strict=True):
        assert doc["extent_m"][axis] == pytest.approx(
            [float(v) for v in span.split(", ")], abs=1e-4
        )
    assert doc["theta_s_range_rad"] == pytest.approx([0.0, H])
    names = re.findall(r"^  (P\d): FK point (inside|OUTSIDE)", text, re.M)
    assert [(t["name"], "inside" if t["fk_inside"] else "OUTSIDE") for t in doc["targets"]] == names
    # P0 as printed in Table III is off the surface: the text says so, and so does the JSON
    p0 = doc["targets"][0]
    assert p0["name"] == "P0" and p0["paper_inside"] is False
    assert p0["paper_reason"] in text
    assert all(t["paper_inside"] for t in doc["targets"][1:])
    assert doc["plot"] is None


def test_demo_json_is_the_campaigns_it_ran(capsys, tmp_path):
    out, err = _run(
        capsys,
        "demo",
        "--reps",
        "1",
        "--targets",
        "P4",
        "--no-emulator",
        "--jobs",
        "1",
        "--log",
        str(tmp_path),
        "--json",
    )
    doc = json.loads(out)  # stdout holds the JSON document only
    lock = doc["lockstep"]
    from pathlib import Path

    folder = Path(lock["folder"])
    assert folder.parent == Path(doc["folder"]) and folder.parent.parent == tmp_path
    assert lock["metrics"] == json.loads((folder / "metrics.json").read_text())
    assert Path(lock["report_html"]).exists() and Path(lock["report_md"]).exists()
    assert doc["emulator"] is None and doc["exit_code"] == lock["exit_code"] == 0
    # the table the text prints went to stderr, from the same figures
    row = next(ln for ln in err.splitlines() if ln.strip().startswith("P4"))
    rms = lock["metrics"]["controllers"]["paper"]["targets"]["P4"]["true"]["rms_deg"]
    assert f"{rms['shoulder']:5.1f}/{rms['elbow']:5.1f}" in row
