"""The bench's closed-loop and start-up rows (app/bench_floor.py, issue 22): the figures are
produced and agree with each other. No wall-clock asserts: only relations that hold by how the
times are taken (a sample's interval holds its step and its apply; the first sample comes before
the end of the run)."""

from __future__ import annotations

import numpy as np
import pytest

from npgmv_robotics.app import bench, bench_floor
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup


@pytest.fixture(scope="module")
def paper() -> Setup:
    return Setup.from_config(load_config("paper-two-link"))


@pytest.fixture(scope="module")
def loop_report(paper):
    messages: list[str] = []
    return bench_floor.loop_rows("two_link", paper, messages.append), messages, paper


@pytest.mark.slow
def test_each_plant_gets_a_loop_row_with_consistent_figures(loop_report):
    """Two closed loops of the two-link arm, MuJoCo and rk4: about 2 s."""
    rows, messages, setup = loop_report
    assert [r["engine"] for r in rows] == list(bench_floor.LOOP_ENGINES)
    for r in rows:
        assert r["error"] is None
        assert r["samples"] == setup.reference.n_samples
        sample, step, apply = r["sample_us_median"], r["step_us_median"], r["apply_us_median"]
        assert step > 0 and apply > 0
        # every sample's interval holds its step and its apply, so its median is above theirs
        assert sample >= max(step, apply)
        assert r["ratio"] == pytest.approx(sample / (step + apply), rel=1e-12)
    assert any("rk4 loop: sample" in m for m in messages)


def _loop_row(engine: str, sample: float, step: float, apply: float) -> dict:
    return {
        "robot": "two_link",
        "engine": engine,
        "controller": "NPGMV N=10",
        "samples": 100,
        "sample_us_median": sample,
        "step_us_median": step,
        "apply_us_median": apply,
        "ratio": sample / (step + apply),
        "error": None,
    }


def test_the_targets_and_tables_carry_the_rows():
    rows = [_loop_row("mujoco", 45.0, 10.0, 26.0), _loop_row("rk4", 72.0, 10.0, 55.0)]
    start = {
        "scenario": "paper-two-link",
        "baseline": bench_floor.BASELINE_CODE,
        "repeats": 3,
        "baseline_s_median": 0.4,
        "floor": bench_floor.FLOOR_CODE,
        "floor_s_median": 0.6,
        "floor_ratio": 0.8 / 0.6,
        "first_sample_s_median": 0.8,
        "run_s_median": 1.2,
        "ratio": 2.0,
        "plotting_imported": [],
        "error": None,
    }
    report = {"loop": rows, "startup": start}
    targets = bench_floor.floor_targets(report)
    assert [t["value"] for t in targets] == [r["ratio"] for r in rows] + [2.0, 0.0]
    assert [t["limit"] for t in targets] == [1.3, 1.3, 1.5, 0.0]
    assert [t["met"] for t in targets[:2]] == [True, True]
    assert [t["met"] for t in targets[2:]] == [False, True]
    text = "\n".join(bench_floor.floor_text(report))
    assert "sample/(step+apply)" in text and "ratio 2.00" in text
    markdown = "\n".join(bench_floor.floor_markdown(report))
    assert (
        markdown.count("| two_link |") == 2
        and "| ratio first sample / baseline | 2.00 |" in markdown
        and "| ratio first sample / that | 1.33 |" in markdown
    )
    # the floor beside the target: scipy.linalg alone 1.5x the basis, the run 1.33x that
    assert "alone is 1.50 x the basis, the run 1.33 x that" in targets[2]["basis"]
    assert bench_floor.floor_targets({"loop": [], "startup": None}) == []


def test_a_plant_that_cannot_be_built_is_a_row_with_its_error(paper):
    bad = paper.replace(config=paper.config.with_values(**{"plant.substeps": 10**9}))
    rows = bench_floor.loop_rows("two_link", bad)
    assert all(r["error"] and r["ratio"] is None for r in rows)
    assert bench_floor.floor_targets({"loop": rows}) == []


@pytest.mark.slow
def test_the_bench_report_has_the_loop_rows_only_on_its_side_by_side_arm():
    """A short bench of the two-link arm alone: about 2 s."""
    report = bench.run_bench(robots=["two_link"], horizons=[2], steps=40, aba_calls=200, nmpc=False)
    assert report["loop"] == [] and report["startup"] is None


@pytest.mark.slow
def test_a_run_without_plot_imports_no_plotting_library():
    """A fresh interpreter runs `npgmv-robotics run paper-two-link --quiet` (about 2 s)."""
    assert bench_floor.plotting_modules_after_run() == []


@pytest.mark.slow
def test_the_startup_row_is_measured_and_consistent():
    """Six fresh interpreters and one more for the plotting check: about 10 s."""
    row = bench_floor.startup_row(repeats=2)
    assert row["error"] is None, row["error"]
    assert 0 < row["first_sample_s_median"] <= row["run_s_median"]
    assert row["ratio"] == pytest.approx(
        row["first_sample_s_median"] / row["baseline_s_median"], rel=1e-12
    )
    assert row["plotting_imported"] == []
    assert np.isfinite(row["baseline_s_median"])
    assert row["floor"] == "import pinocchio, scipy.linalg"
    assert row["floor_ratio"] == pytest.approx(
        row["first_sample_s_median"] / row["floor_s_median"], rel=1e-12
    )


def test_the_commands_that_build_and_run_hold_blas_to_one_thread():
    from threadpoolctl import threadpool_info

    from npgmv_robotics.app import cli

    assert cli.BLAS_HELD == ("run", "compare")
    with cli._blas_held("run"):
        assert {pool["num_threads"] for pool in threadpool_info()} == {1}
    before = [pool["num_threads"] for pool in threadpool_info()]
    with cli._blas_held("analyze"):  # analyze holds it itself, around its own computation
        assert [pool["num_threads"] for pool in threadpool_info()] == before


@pytest.mark.slow
def test_the_analysis_row_counts_and_times_the_eigenvalue_problems(paper):
    """Two analyses of the two-link arm's design and their eigenvalue problems: about 1 s."""
    eigvals = np.linalg.eigvals
    row = bench_floor.analysis_row("two_link", paper, repeats=1)
    assert np.linalg.eigvals is eigvals  # the recording is undone
    assert row["error"] is None
    assert row["eigen_problems"] > 100 and row["largest_size"] >= 2 * paper.robot.nv
    assert row["analysis_s_median"] > 0 and row["eigvals_s_median"] > 0
    assert row["ratio"] == pytest.approx(row["analysis_s_median"] / row["eigvals_s_median"])
    targets = bench_floor.floor_targets({"analysis": [row]})
    assert [t["limit"] for t in targets] == [bench_floor.ANALYSIS_RATIO_LIMIT]
    assert "analysis of two_link" in "\n".join(bench_floor.floor_text({"analysis": [row]}))
    assert "| two_link, NPGMV N=10 |" in "\n".join(bench_floor.floor_markdown({"analysis": [row]}))


def test_the_eigen_problems_are_recorded_in_order_and_the_functions_put_back():
    a, b = np.diag([0.5, 0.2]), np.eye(3)
    recorded = bench_floor._eigen_problems(lambda: (np.linalg.eigvals(a), np.linalg.eig(b)))
    assert [m.shape for m in recorded] == [(2, 2), (3, 3)] and np.array_equal(recorded[0], a)
    assert np.linalg.eigvals.__module__.startswith("numpy")
