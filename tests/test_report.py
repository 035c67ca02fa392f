"""Tests for npgmv_robotics.app.report: metrics of a hand-built run, and the PNG plots."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from npgmv_robotics.app import report
from npgmv_robotics.app.report import plot_compare, plot_run
from npgmv_robotics.errors import BadArgument, ConfigError
from npgmv_robotics.loop.metrics import METRIC_KEYS, metrics
from npgmv_robotics.loop.simulate import SimulationResult

T, TS = 500, 0.002
OFFSET = 0.01  # joint 1: q = q_ref - OFFSET, so the error is +OFFSET everywhere
NOISE = 0.002  # joint 2: q = q_ref + seeded white noise of this std
TAU_LIMIT = np.array([50.0, 20.0])
SAT_J1 = range(10, 30)  # tau_cmd[:, 0] = 60 > 50 here
SAT_J2 = range(20, 35)  # tau_cmd[:, 1] = -20 exactly at the limit here (overlaps 20..29)
NEAR_LIMIT = 300  # tau_cmd[300, 0] = 50 (1 - 1e-12): counts as saturated
BELOW_LIMIT = 301  # tau_cmd[301, 0] = 0.999 * 50: does not
N_SATURATED = len(set(SAT_J1) | set(SAT_J2) | {NEAR_LIMIT})  # 25 + 1
WALL_S = 0.25
# The step times, built so that their median and 99th percentile are known whatever the
# percentile's interpolation: sorted, samples 240..259 (around the median, 249.5 of 0..499) are
# 30 us and the ten slowest (490..499, around 494.01) 200 us.
STEP_TIMES_S = np.repeat([20e-6, 30e-6, 40e-6, 200e-6], [240, 20, 230, 10])
STEP_MEDIAN_US, STEP_P99_US = 30.0, 200.0


def make_result(
    offset: float = OFFSET, noise_seed: int = 1, name: str = "synthetic", torque_gain: float = 1.0
) -> tuple[SimulationResult, np.ndarray]:
    """A hand-built run; returns it and the noise put on joint 2."""
    rng = np.random.default_rng(noise_seed)
    t = np.arange(T) * TS
    q_ref = np.column_stack([0.5 * np.sin(2 * np.pi * t), 0.3 * np.cos(4 * np.pi * t)])
    noise = rng.normal(0.0, NOISE, T)
    q = q_ref.copy()
    q[:, 0] -= offset
    q[:, 1] += noise
    v = np.gradient(q, TS, axis=0)
    tau_cmd = torque_gain * np.column_stack(
        [30.0 * np.sin(2 * np.pi * t + 0.3), 10.0 * np.cos(4 * np.pi * t)]
    )
    tau_cmd[list(SAT_J1), 0] = 60.0
    tau_cmd[list(SAT_J2), 1] = -20.0
    tau_cmd[NEAR_LIMIT, 0] = 50.0 * (1 - 1e-12)
    tau_cmd[BELOW_LIMIT, 0] = 0.999 * 50.0
    tau = np.clip(tau_cmd, -TAU_LIMIT, TAU_LIMIT)
    steps = rng.permutation(STEP_TIMES_S)  # in no order: the percentiles must sort them
    res = SimulationResult(name, TS, t, q, v, q_ref, tau, tau_cmd, steps, WALL_S)
    return res, noise


@pytest.fixture(scope="module")
def run() -> tuple[SimulationResult, np.ndarray]:
    return make_result()


def test_metric_keys_and_json_round_trip(run):
    res, _ = run
    m = metrics(res, TAU_LIMIT, horizon=np.int64(10))
    assert tuple(m) == METRIC_KEYS
    back = json.loads(json.dumps(m, allow_nan=False))
    assert back == m
    assert m["controller"] == "synthetic" and m["horizon"] == 10 and type(m["horizon"]) is int
    for key in (
        "max_error_rad",
        "saturated_fraction",
        "step_time_us_median",
        "step_time_us_p99",
        "sim_wall_s",
        "duration_s",
        "real_time_factor",
    ):
        assert type(m[key]) is float, key
    assert all(type(x) is float for x in m["rms_error_rad"] + m["peak_torque_Nm"])


def test_error_metrics(run):
    res, noise = run
    m = metrics(res, TAU_LIMIT)
    assert m["horizon"] is None
    rms_noise = math.sqrt(math.fsum(float(n) ** 2 for n in noise) / T)  # independent of numpy
    assert m["rms_error_rad"] == pytest.approx([OFFSET, rms_noise], rel=1e-12)
    # the error of joint 2 is -noise
    assert m["max_error_rad"] == pytest.approx(max(OFFSET, max(abs(float(n)) for n in noise)))
    assert rms_noise == pytest.approx(NOISE, rel=0.1)  # sanity of the construction


def test_torque_and_saturation_metrics(run):
    res, _ = run
    m = metrics(res, TAU_LIMIT)
    assert m["peak_torque_Nm"] == pytest.approx([50.0, 20.0])
    assert m["saturated_fraction"] == pytest.approx(N_SATURATED / T)
    # a scalar limit broadcasts; raising it above every command clears saturation
    assert metrics(res, 1e4)["saturated_fraction"] == 0.0
    # with limit 20 on both joints, every sample with |tau_cmd[:, 0]| >= 20 also counts
    expected = np.mean(np.any(np.abs(res.tau_cmd) >= 20.0 * (1 - 1e-9), axis=1))
    assert metrics(res, 20.0)["saturated_fraction"] == pytest.approx(expected)


def test_timing_metrics(run):
    res, _ = run
    m = metrics(res, TAU_LIMIT)
    assert len(STEP_TIMES_S) == T
    assert m["step_time_us_median"] == pytest.approx(STEP_MEDIAN_US, rel=1e-12)
    assert m["step_time_us_p99"] == pytest.approx(STEP_P99_US, rel=1e-12)
    assert m["sim_wall_s"] == WALL_S
    assert m["duration_s"] == pytest.approx((T - 1) * TS)
    assert m["real_time_factor"] == pytest.approx((T - 1) * TS / WALL_S)


def test_extra_keys_and_errors(run):
    res, _ = run
    m = metrics(
        res,
        TAU_LIMIT,
        extra={"scenario": "paper-two-link", "rho": np.float64(0.1), "gains": np.array([1.0, 2.0])},
    )
    assert m["scenario"] == "paper-two-link" and m["rho"] == 0.1 and m["gains"] == [1.0, 2.0]
    json.dumps(m, allow_nan=False)
    with pytest.raises(BadArgument, match="extra"):
        metrics(res, TAU_LIMIT, extra={"controller": "x"})
    with pytest.raises(BadArgument, match="tau_limit"):
        metrics(res, np.array([50.0, 0.0]))
    with pytest.raises(BadArgument, match="tau_limit"):
        metrics(res, np.array([50.0, 20.0, 10.0]))
    bad = dataclasses.replace(res, q_ref=res.q_ref[:, :1])
    with pytest.raises(BadArgument, match="q_ref"):
        metrics(bad, TAU_LIMIT)
    zero_wall = dataclasses.replace(res, wall_s=0.0)
    assert metrics(zero_wall, TAU_LIMIT)["real_time_factor"] is None


def assert_png_not_blank(path: Path) -> None:
    assert path.exists()
    assert path.stat().st_size > 20_000
    img = mpimg.imread(path)
    rgb = img[..., :3]
    assert rgb.std() > 0.05
    non_white = np.any(rgb < 0.95, axis=-1)
    assert non_white.mean() > 0.02


def test_plot_run(run, tmp_path):
    res, _ = run
    out = plot_run(res, tmp_path / "run.png", title="synthetic run")
    assert out == tmp_path / "run.png"
    assert_png_not_blank(out)


def test_plot_compare(tmp_path):
    # PD's error 20x NPGMV's on joint 1: the error row's symlog branch is drawn too
    runs = [
        ("PD", make_result(offset=0.2, noise_seed=2, name="pd", torque_gain=1.2)[0]),
        ("N = 5", make_result(offset=0.02, noise_seed=3, name="npgmv")[0]),
        ("N = 10", make_result(offset=0.01, noise_seed=4, name="npgmv")[0]),
    ]
    out = plot_compare(runs, tmp_path / "compare.png", title="synthetic comparison")
    assert_png_not_blank(out)
    with pytest.raises(ConfigError):
        plot_compare([], tmp_path / "empty.png")


def compare_runs(horizons=(0, 1, 5, 10, 20)):
    """PD and NPGMV runs as `compare` labels them (its default horizons: 7 legend entries with
    the reference); N = 0 lies exactly on PD, as it can in a real comparison."""
    pd_run = make_result(offset=0.05, noise_seed=2, name="pd")[0]
    runs = [("PD", pd_run), ("N = 0", dataclasses.replace(pd_run, controller="npgmv"))]
    for k, n in enumerate(horizons[1:]):
        runs.append(
            (f"N = {n}", make_result(offset=0.04 / (k + 2), noise_seed=3 + k, name="npgmv")[0])
        )
    return runs


@pytest.mark.parametrize("horizons", [(0, 1, 5, 10, 20), (0, 1, 2, 5, 10, 20, 50, 100, 200)])
def test_plot_compare_draws_pd_apart_and_the_legend_on_one_row(horizons):
    runs = compare_runs(horizons)
    fig = report._compare_figure(runs, "synthetic comparison")
    data_axes = [ax for ax in fig.axes if ax.get_lines()]
    assert len(data_axes) == 3 * 2  # 3 rows, 2 joints
    for ax in data_axes:
        lines = {line.get_label(): line for line in ax.get_lines()}
        pd_line, n0 = lines["PD"], lines["N = 0"]
        # PD: grey, dashed (N = 0 is solid), thicker, and drawn over every NPGMV run
        assert pd_line.get_linestyle() == "--" and n0.get_linestyle() == "-"
        assert pd_line.get_color() == report.PD_COLOUR != n0.get_color()
        assert pd_line.get_linewidth() > n0.get_linewidth()
        npgmv = [line for label, line in lines.items() if label.startswith("N = ")]
        assert all(pd_line.get_zorder() > line.get_zorder() for line in npgmv)
        ref = lines.get("reference $q_d$")
        if ref is not None:  # the reference: dashed black, thinner, other dashes
            assert ref.get_color() == "k" and ref.get_linestyle() == "--"
            assert ref.get_linewidth() < pd_line.get_linewidth()
            assert ref._dash_pattern != pd_line._dash_pattern
        # the two coincide: PD's gaps let N = 0 show through
        assert np.array_equal(pd_line.get_ydata(), n0.get_ydata())
    # one legend, every run and the reference in it, on one row inside the figure
    assert len(fig.legends) == 1
    legend = fig.legends[0]
    names = [t.get_text() for t in legend.get_texts()]
    assert names == [label for label, _ in runs] + ["reference $q_d$"]
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [t.get_window_extent(renderer) for t in legend.get_texts()]
    centres = [0.5 * (b.y0 + b.y1) for b in boxes]
    assert max(centres) - min(centres) < 1.0, centres  # one row
    assert all(b.x1 > a.x1 for a, b in itertools.pairwise(boxes))  # left to right
    frame = legend.get_window_extent(renderer)
    assert frame.x0 >= 0 and frame.x1 <= fig.bbox.width, (frame, fig.bbox)
    # the legend lies below every panel (it hides no curve)
    assert frame.y1 <= min(ax.get_window_extent(renderer).y0 for ax in data_axes) + 1.0


@pytest.mark.parametrize(
    ("signal", "row", "joint"), [("q", 123, 1), ("v", 40, 0), ("tau", 7, 1), ("tau_cmd", 0, 0)]
)
def test_a_non_finite_signal_is_a_diverged_run_not_ok(run, signal, row, joint):
    """A plant whose state() returns NaN (or a NaN torque in the record) was status ok with
    RMS [nan, nan]: the run is diverged, its cause names the signal, and no number is NaN."""
    res, _ = run
    values = np.array(getattr(res, signal), dtype=float)
    values[row:, joint] = np.nan
    record = metrics(dataclasses.replace(res, **{signal: values}), TAU_LIMIT)
    assert record["status"] == "diverged"
    assert record["cause"] == f"non-finite {signal} at t = {row * TS:.4f} s (joint {joint + 1})"
    json.dumps(record, allow_nan=False)  # no NaN anywhere
    if row:  # the numbers of the samples before it
        before = metrics(
            dataclasses.replace(res, **{f.name: getattr(res, f.name)[:row] for f in _SIGNALS}),
            TAU_LIMIT,
        )
        assert record["rms_error_rad"] == before["rms_error_rad"]
    else:
        assert record["rms_error_rad"] is None and record["max_error_rad"] is None


_SIGNALS = [
    f
    for f in dataclasses.fields(SimulationResult)
    if f.name in ("t", "q", "v", "q_ref", "tau", "tau_cmd", "step_time_s")
]
