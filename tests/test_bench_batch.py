"""The bench's row for many runs at once (app/bench_batch.py, issue 22 target 4): the figures
are produced and agree with each other (no wall-clock asserts: the ratios are the row's own
quotients, and the verdict follows from them)."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("mujoco")

from npgmv_robotics.app import bench_batch  # noqa: E402

WAYS = {
    "mujoco": (["apply", "rollout1", "rollout2"], ["lockstep_rollout1", "lockstep_rollout2"]),
    "rk4": (["apply", "batched"], ["lockstep_batched"]),
}


@pytest.fixture(scope="module", params=["mujoco", "rk4"])
def row(request):
    """Two corners of the two-link arm, 40 samples, every way once: about 1 s per engine."""
    return bench_batch.measure_batch("two_link", "paper-two-link", [], 2, 40, 1, request.param)


@pytest.mark.slow
def test_each_way_has_consistent_figures_and_the_verdict_follows(row):
    plant_ways, batched = WAYS[row["engine"]]
    assert row["error"] is None
    assert (row["corners"], row["samples"], row["repeats"]) == (2, 40, 1)
    assert list(row["plants_us"]) == plant_ways
    assert list(row["loop_us"]) == ["simulate", "lockstep_apply", *batched]
    for group, base in (("plants", "apply"), ("loop", "simulate")):
        for kind in ("", "cpu_"):
            us, ratio = row[f"{group}_{kind}us"], row[f"{group}_{kind}ratio"]
            assert list(us) == list(ratio)
            assert all(v > 0 for v in us.values())
            assert ratio[base] == 1.0
            for label, value in us.items():
                assert ratio[label] == pytest.approx(us[base] / value, rel=1e-12)
    # the verdict's figure: the better batched way, by the smaller of its wall and CPU ratios
    both = {w: min(row["loop_ratio"][w], row["loop_cpu_ratio"][w]) for w in batched}
    assert row["best_way"] in both
    assert row["best_loop_ratio"] == both[row["best_way"]] == max(both.values())
    # without constraints each batch's runs are the simulate runs, bit for bit
    assert row["equal"] and row["largest_difference"] == 0.0
    assert row["pays"] == (row["best_loop_ratio"] >= bench_batch.PAYS_RATIO)
    assert len(row["load"]) == 2 and row["cores"] >= 1
    assert json.loads(json.dumps(row)) == row  # plain data, for bench --json


@pytest.mark.slow
def test_the_text_carries_the_figures_and_the_verdict(row):
    text = bench_batch.measurement_text(row)
    assert text.startswith(
        f"many runs at once (target 4): two_link, {row['engine']} plant, K = 2 corners, 40 samples"
    )
    assert f"{row['loop_us']['simulate']:9.1f}" in text
    assert f"{row['loop_cpu_us']['lockstep_apply']:9.1f}" in text
    assert f"{row['loop_ratio'][row['best_way']]:5.2f}x" in text
    assert f"{row['best_loop_ratio']:.2f}x in both wall and CPU time" in text
    assert ("does not pay" in text) == (not row["pays"])
    ways = len(row["plants_us"]) + len(row["loop_us"])
    assert len(text.splitlines()) == 4 + ways  # head, columns, the ways, check, verdict


def test_a_failed_measurement_says_why_and_the_row_joins_them():
    failed = {"robot": "panda", "corners": 4, "engine": "mujoco", "error": "no mujoco"}
    text = bench_batch.measurement_text(failed)
    assert text == (
        "many runs at once (target 4): panda, mujoco plant, K = 4 corners: not measured: no mujoco"
    )
    assert bench_batch.batch_text({"measurements": [failed, failed]}) == f"{text}\n{text}"


def test_the_quick_row_is_smaller_than_the_full_one():
    assert all(q <= f for q, f in zip(bench_batch.QUICK, bench_batch.FULL))
    assert bench_batch.BATCH_ROBOT[0] == "panda"
    assert bench_batch.BATCH_ENGINES == ("mujoco", "rk4")


def test_the_target_is_the_rk4_batch_and_names_mujocos_rollout_beside_it():
    """The bench target of target 4: rk4's batched state against K simulate runs (value = the
    inverse of its speed-up, at most 1 / PAYS_RATIO); MuJoCo's rollout only in the basis."""
    rk4 = {"engine": "rk4", "best_loop_ratio": 1.6, "pays": True, "samples": 80, "repeats": 3}
    mujoco = {"engine": "mujoco", "best_loop_ratio": 1.19, "pays": False}
    row = {"robot": "panda", "corners": 8, "measurements": [mujoco, rk4]}
    (target,) = bench_batch.batch_targets(row)
    assert target["value"] == pytest.approx(1 / 1.6) and target["met"]
    assert target["limit"] == pytest.approx(1 / bench_batch.PAYS_RATIO)
    assert "8 corners of the rk4 plant" in target["target"]
    assert "MuJoCo's rollout 1.19x: does not pay, not used" in target["basis"]
    slow = {**rk4, "best_loop_ratio": 1.1, "pays": False}
    assert not bench_batch.batch_targets({**row, "measurements": [slow]})[0]["met"]
    failed = {"engine": "rk4", "error": "no"}
    assert bench_batch.batch_targets({**row, "measurements": [failed]}) == []
    assert bench_batch.batch_targets(None) == []


def test_micro_seconds_only_where_us_is_the_unit():
    from npgmv_robotics.app.bench import _micro

    assert _micro("the targets use these: aba 2.4 us, step 7 us.") == (
        "the targets use these: aba 2.4 µs, step 7 µs."
    )
