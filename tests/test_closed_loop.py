"""Acceptance on the paper's example (section V): NGMV ~ PD, tracking improves with N, and the
predictor makes NPGMV insensitive to an actuation delay that destabilises PD."""

import numpy as np
import pytest

from npgmv_robotics.loop.simulate import SimulationError, simulate
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup


def rms(result):
    return np.sqrt(np.mean((result.q_ref - result.q) ** 2, axis=0))


@pytest.fixture(scope="module")
def paper():
    return Setup.from_config(load_config("paper-two-link"))


@pytest.fixture(scope="module")
def paper_runs(paper):
    runs = {"pd": paper.run("pd")}
    for n in (0, 1, 5, 10):
        runs[n] = paper.run("npgmv", n)
    return runs


def test_ngmv_with_rho_1_tracks_like_the_pd_it_was_designed_from(paper_runs):
    pd, ngmv = rms(paper_runs["pd"]), rms(paper_runs[0])
    np.testing.assert_allclose(ngmv, pd, rtol=0.10)


def test_tracking_improves_with_the_horizon(paper_runs):
    pd = rms(paper_runs["pd"])
    errors = [rms(paper_runs[n]) for n in (0, 1, 5, 10)]
    for shorter, longer in zip(errors, errors[1:]):
        assert np.all(longer < shorter)
    assert np.all(errors[-1] <= pd / 5)


def test_reference_is_the_papers_move_and_torques_stay_in_limits(paper_runs):
    r = paper_runs[10]
    np.testing.assert_allclose(r.q_ref.max(axis=0), np.radians([60.0, 90.0]), atol=1e-9)
    assert np.abs(r.tau).max() < 1e4
    assert r.q.shape == r.q_ref.shape and np.all(np.isfinite(r.q))


def test_actuation_delay_breaks_pd_but_not_npgmv_with_the_matching_model(paper, paper_runs):
    delayed = Setup.from_config(load_config("paper-two-link", ["plant.delay=5"]))
    assert delayed.config.controller.delay == 5
    pd = rms(delayed.run("pd"))
    npgmv = rms(delayed.run("npgmv", 10))
    assert np.all(pd > 10 * rms(paper_runs["pd"]))
    assert np.all(npgmv <= 1.2 * rms(paper_runs[10]))


def test_a_non_finite_torque_stops_the_run_with_the_time(paper):
    class Broken:
        name, preview_samples = "broken", 0

        def reset(self):
            pass

        def step(self, q, preview):
            return np.full(2, np.nan) if preview.index == 7 else np.zeros(2)

    with pytest.raises(SimulationError, match=r"t = 0\.0140 s"):
        simulate(paper.plant, Broken(), paper.reference, paper.loop)


def test_the_loop_holds_blas_to_one_thread(paper):
    """Inside the loop every BLAS library runs one thread (threadpoolctl), whatever the
    process's default."""
    from threadpoolctl import threadpool_info

    seen = []

    class Probe:
        name, preview_samples = "probe", 0

        def reset(self):
            pass

        def step(self, q, preview):
            if not seen:
                seen.append(
                    [
                        lib["num_threads"]
                        for lib in threadpool_info()
                        if lib.get("user_api") == "blas"
                    ]
                )
            return np.zeros(2)

    simulate(paper.plant, Probe(), paper.reference, paper.loop)
    assert seen and seen[0] and all(n == 1 for n in seen[0]), seen
