"""The bench's robust-design trial row (app/bench_floor.py `trial_row`, issue 22 target 3): the
figures are produced and agree with each other. No wall-clock asserts: only relations that hold
by how the times are taken (a worker's one thread runs its trials one after another inside the
batches' wall time, so a trial slot holds at least its simulation and its analysis)."""

from __future__ import annotations

import pytest

from npgmv_robotics.app import bench_floor


def _trial_row(robot: str = "two_link", error: str | None = None) -> dict:
    row = {
        "robot": robot,
        "scenario": "paper-two-link",
        "trials": 8,
        "workers": 2,
        "batches": 2,
        "search_s": 1.6,
        "trial_s": 0.4,
        "sim_s_mean": 0.15,
        "analysis_s_mean": 0.15,
        "build_s_mean": 0.01,
        "optuna_s": 0.02,
        "start_s": 0.5,
        "ratio": 0.4 / 0.3,
        "task_round_trip_s": 0.011,
        "error": error,
    }
    if error:
        row.update({k: None for k in ("batches", "search_s", "trial_s", "ratio")})
    return row


def test_the_targets_and_tables_carry_the_trial_rows():
    report = {"trial": [_trial_row(), _trial_row("panda", error="no optuna")]}
    targets = bench_floor.floor_targets(report)
    assert len(targets) == 1  # the row that could not run has no target
    (target,) = targets
    assert target["limit"] == bench_floor.TRIAL_RATIO_LIMIT == 1.5
    assert target["value"] == pytest.approx(4 / 3) and target["met"]
    assert "8 trials on 2 Dask workers" in target["basis"] and "11.0 ms" in target["basis"]
    text = bench_floor.floor_text(report)
    assert all(len(line) <= 100 for line in text)
    joined = "\n".join(text)
    assert "trial 0.400 s, sim 0.150 s + analysis 0.150 s: ratio 1.33" in joined
    assert "panda     skipped: no optuna" in joined
    markdown = "\n".join(bench_floor.floor_markdown(report))
    assert "| `paper-two-link` | 8 on 2 | 0.400 | 0.150 | 0.150 | 0.010 | 1.33 | 11.0 | 0.50 |" in (
        markdown
    )
    assert "panda" not in markdown
    assert bench_floor.floor_targets({"trial": []}) == []


def test_a_slow_trial_misses_the_target():
    row = _trial_row()
    row.update(trial_s=0.6, ratio=2.0)
    (target,) = bench_floor.floor_targets({"trial": [row]})
    assert not target["met"]


@pytest.mark.slow
def test_the_trial_row_is_measured_and_consistent(monkeypatch):
    """A robust design of the two-link arm, one batch of 4 trials on 2 Dask workers, and an
    empty task's round trips: about 10 s."""
    monkeypatch.setitem(bench_floor.TRIAL_SCENARIOS, "two_link", ("paper-two-link", (), (4, 4)))
    messages: list[str] = []
    row = bench_floor.trial_row("two_link", quick=True, say=messages.append)
    assert row["error"] is None
    assert (row["trials"], row["workers"], row["batches"]) == (4, bench_floor.TRIAL_WORKERS, 1)
    assert row["sim_s_mean"] > 0 and row["analysis_s_mean"] > 0 and row["build_s_mean"] > 0
    assert row["task_round_trip_s"] > 0 and row["start_s"] >= 0
    assert 0 < row["optuna_s"] < row["search_s"]
    assert row["trial_s"] == pytest.approx(row["workers"] * row["search_s"] / row["trials"])
    assert row["ratio"] == pytest.approx(
        row["trial_s"] / (row["sim_s_mean"] + row["analysis_s_mean"])
    )
    # each worker runs its trials one after another inside the batches' wall time
    assert row["ratio"] >= 1.0
    assert any("trial" in m and "empty Dask task" in m for m in messages)
    (target,) = bench_floor.floor_targets({"trial": [row]})
    assert target["value"] == row["ratio"]


def test_the_trial_rows_are_left_out_unless_every_arm_is_benched(monkeypatch):
    from npgmv_robotics.app import bench

    def refused(*args, **kwargs):
        raise AssertionError("trial_row called")

    monkeypatch.setattr(bench_floor, "trial_row", refused)
    report = bench.run_bench(robots=["two_link"], horizons=[2], steps=40, aba_calls=200, nmpc=False)
    assert report["trial"] == []


def test_a_cluster_that_does_not_start_is_a_row_with_its_error(monkeypatch):
    from npgmv_robotics.analysis import tune

    def no_cluster(*args, **kwargs):
        raise RuntimeError("Nanny failed to start.")

    monkeypatch.setattr(tune, "tune", no_cluster)
    messages: list[str] = []
    row = bench_floor.trial_row("two_link", quick=True, say=messages.append)
    assert row["error"] == "Nanny failed to start."
    assert row["ratio"] is None and row["trial_s"] is None
    assert messages[-1] == "two_link: trial timing skipped: Nanny failed to start."
    assert bench_floor.floor_targets({"trial": [row]}) == []
