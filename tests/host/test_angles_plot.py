"""``softwear angles --plot``: the figure shows the computed angles, in degrees, with the gaps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread
from matplotlib.patches import Rectangle

from host.cli import main
from host.imu.plot import angles_figure, invalid_spans
from host.imu.replay import angles_from_recordings, load_metabase
from host.rig import DEFAULT_RIG
from tests.host.test_replay import _synthesise, _write_android
from tests.support.rigs import start_calibrated_rig


@pytest.fixture()
def recording(tmp_path: Path) -> tuple[Path, Path, np.ndarray]:
    """A synthesised reach with the forearm silent 1.0-1.3 s and the upper arm 2.0-2.25 s."""
    rig = start_calibrated_rig()
    t, _theta, q_upper, q_fore = _synthesise(rig)
    keep_u, keep_f = np.ones(t.shape, bool), np.ones(t.shape, bool)
    keep_f[(t > 1.0) & (t < 1.3)] = False
    keep_u[(t > 2.0) & (t < 2.25)] = False
    _write_android(tmp_path / "u.csv", t, q_upper, keep_u)
    _write_android(tmp_path / "f.csv", t, q_fore, keep_f)
    return tmp_path / "u.csv", tmp_path / "f.csv", t


def _computed(upper: Path, forearm: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return angles_from_recordings(
        load_metabase(upper), load_metabase(forearm), start_calibrated_rig()
    )


def test_lines_are_the_computed_angles_in_degrees(recording: tuple[Path, Path, np.ndarray]) -> None:
    t_s, theta, valid = _computed(*recording[:2])
    assert (~valid).any(axis=0).all()  # both joints have a gap to show
    fig = angles_figure(t_s, theta, valid, start_calibrated_rig(), "title")
    axes = fig.get_axes()
    assert len(axes) == 2
    for k, (ax, joint) in enumerate(zip(axes, ("shoulder", "elbow"), strict=True)):
        (line,) = [ln for ln in ax.get_lines() if ln.get_label() == joint]
        np.testing.assert_array_equal(line.get_xdata(), t_s)
        y = np.asarray(line.get_ydata(), float)
        # NaN exactly where the estimate is invalid: matplotlib breaks the line there.
        np.testing.assert_array_equal(np.isnan(y), ~valid[:, k])
        np.testing.assert_allclose(y[valid[:, k]], theta[valid[:, k], k] * 180.0 / np.pi)
        assert "(deg)" in ax.get_ylabel() and joint in ax.get_ylabel()
        # The rig's joint range, dashed, in degrees.
        limits = sorted(
            float(ln.get_ydata()[0]) for ln in ax.get_lines() if ln.get_linestyle() == "--"
        )
        assert limits == pytest.approx([0.0, 90.0])
    assert axes[1].get_xlabel() == "time since calibration (s)"


def test_gaps_are_shaded_where_samples_are_invalid(
    recording: tuple[Path, Path, np.ndarray],
) -> None:
    t_s, theta, valid = _computed(*recording[:2])
    fig = angles_figure(t_s, theta, valid, start_calibrated_rig())
    for k, ax in enumerate(fig.get_axes()):
        # Every patch on the axes is a shaded span (axvspan: a Rectangle since matplotlib 3.9).
        assert ax.patches and all(isinstance(p, Rectangle) for p in ax.patches)
        spans = [(p.get_x(), p.get_x() + p.get_width()) for p in ax.patches]
        # Independent of how the spans were made: a sample lies in a span iff it is invalid.
        inside = np.array([any(a - 1e-9 <= t < b - 1e-9 for a, b in spans) for t in t_s])
        np.testing.assert_array_equal(inside, ~valid[:, k])
    # Elbow: two gaps (forearm, then upper arm); shoulder: one (upper arm).
    assert [len(invalid_spans(t_s, valid[:, k])) for k in (0, 1)] == [1, 2]


def test_one_lost_sample_is_a_span_one_period_wide() -> None:
    t = np.arange(10) * 0.01
    ok = np.ones(10, bool)
    ok[4] = False
    ok[8:] = False
    assert invalid_spans(t, ok) == [pytest.approx((0.04, 0.05)), pytest.approx((0.08, 0.10))]
    assert invalid_spans(t, np.ones(10, bool)) == []


def test_cli_writes_the_png(
    recording: tuple[Path, Path, np.ndarray], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    upper, forearm, t = recording
    rig = tmp_path / "rig.toml"
    text = DEFAULT_RIG.read_text(encoding="utf-8")
    rig.write_text(
        text.replace('calibration_pose = "rest"', 'calibration_pose = "start"').replace(
            "calibration_samples = 10", "calibration_samples = 1"
        )
    )
    png, csv = tmp_path / "a.png", tmp_path / "a.csv"
    spec = f"replay:{upper},{forearm}"
    rc = main(["angles", "--rig", str(rig), "--imu", spec, "--plot", str(png), "--out", str(csv)])
    assert rc == 0
    image = imread(png)
    assert image.shape[:2] == (660, 1080)  # 9 x 5.5 in at 120 dpi
    assert image[..., :3].std() > 0.05  # not blank
    out = capsys.readouterr().out
    assert f"{csv} and {png}: {t.shape[0]} samples" in out


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ([], "give --out FILE.csv, --plot FILE.png, or both"),
        (["--plot", "a.nope"], "unknown image type 'nope'"),
        (["--plot", "/no/such/dir/a.png"], "folder /no/such/dir does not exist"),
    ],
)
def test_bad_plot_options_are_one_line(
    extra: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # The recordings do not exist: the option is refused before they are read.
    rc = main(["angles", "--imu", "replay:/missing/u.csv,/missing/f.csv", *extra])
    assert rc == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
