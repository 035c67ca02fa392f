"""Where a tuning trial's time goes (analysis/tune.py, issue 22 target 3): each trial's setups,
analysis and runs, and the search's dispatcher and Optuna, are timed and add up. No wall-clock
asserts: only relations that hold by how the times are taken."""

from __future__ import annotations

import pytest

from npgmv_robotics.analysis.tune import tune


@pytest.fixture(scope="module")
def searched() -> dict:
    return tune("paper-two-link", trials=3, batch=2, serial=True, design=True)


@pytest.mark.slow
def test_each_trial_times_its_setups_analysis_and_runs(searched):
    """A serial robust design of the two-link arm, 3 trials: about 2 s."""
    for trial in searched["trials"]:
        t = trial["timing"]
        assert set(t) == {"build_s", "analysis_s", "sim_s"}
        assert t["build_s"] > 0 and t["analysis_s"] > 0  # every trial builds and analyses
        assert t["build_s"] + t["analysis_s"] + t["sim_s"] <= trial["wall_s"]
        if trial["feasible"]:  # the nominal run and the heaviest corner's
            assert t["sim_s"] > 0
        elif trial.get("why") == "margins":  # refused before any run
            assert t["sim_s"] == 0


@pytest.mark.slow
def test_the_search_times_its_batches_and_optuna(searched):
    clock = searched["timing"]
    assert set(clock) == {"start_s", "optuna_s", "dispatch_s", "batches"}
    assert clock["batches"] == 2  # 3 trials asked 2 at a time
    assert clock["optuna_s"] > 0
    # serial: the batches run the trials one after another
    assert clock["dispatch_s"] >= sum(t["wall_s"] for t in searched["trials"])
    assert clock["dispatch_s"] + clock["optuna_s"] + clock["start_s"] <= searched["wall_s"]


@pytest.mark.slow
def test_the_local_workers_run_without_the_statistical_profiler():
    """A local cluster of one worker: about 2 s."""
    import dask
    import distributed  # noqa: F401  (its config defaults, read below)

    from npgmv_robotics.analysis.sweep import LOCAL_WORKER_CONFIG, Dispatcher

    assert LOCAL_WORKER_CONFIG == {"distributed.worker.profile.enabled": False}
    before = dask.config.get("distributed.worker.profile.enabled")
    with Dispatcher(1) as dispatcher:
        assert dispatcher.client is not None
        seen = dispatcher.client.run(dask.config.get, "distributed.worker.profile.enabled")
    assert list(seen.values()) == [False]
    assert dask.config.get("distributed.worker.profile.enabled") == before  # this process's
