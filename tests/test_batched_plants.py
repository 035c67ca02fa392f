"""K corners' plants stepped together (issue 22 target 4): plants/rk4_batch.py's RK4Batch (the
product piece) and app/bench_batch.py's RolloutBatch (MuJoCo's rollout, measured by the bench),
run by loop/together.py's simulate_together. Each corner's run equals its own `simulate` run bit
for bit; what a batch cannot take is refused, naming the corner; an unstable corner stops the
batch with PlantStopped."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from npgmv_robotics.app.bench_batch import corner_errors, corner_setup
from npgmv_robotics.errors import BadArgument
from npgmv_robotics.loop.simulate import simulate
from npgmv_robotics.loop.together import simulate_together
from npgmv_robotics.plants.base import PlantStopped
from npgmv_robotics.plants.rk4 import RK4Plant
from npgmv_robotics.plants.rk4_batch import RK4Batch

SAMPLES = 60


@pytest.fixture(scope="module")
def rk4_corners():
    """The two-link arm's reference cut at SAMPLES and 3 corner plants (rk4)."""
    return corner_setup("paper-two-link", [], 3, SAMPLES, engine="rk4")


def _assert_same_runs(got, runs):
    # the corners differ from each other (the batch did not step one model K times) ...
    assert np.abs(runs[-1].q - runs[0].q).max() > 1e-6
    # ... and each equals its own run exactly
    for g, run in zip(got, runs):
        np.testing.assert_array_equal(g.q, run.q)
        np.testing.assert_array_equal(g.v, run.v)
        np.testing.assert_array_equal(g.tau, run.tau)
        np.testing.assert_array_equal(g.tau_cmd, run.tau_cmd)


def test_corner_errors_span_the_set_and_all_carry_a_payload(rk4_corners):
    errors = corner_errors(rk4_corners[0].robot, 4)
    assert [e["mass_scale"] for e in errors] == pytest.approx([0.8, 0.95, 1.1, 1.25])
    assert all(e["payload_kg"] > 0 for e in errors)
    assert errors[-1]["payload_kg"] == pytest.approx(5 * errors[0]["payload_kg"])


def test_rk4_corners_together_equal_their_own_simulate_runs(rk4_corners):
    setup, ref, plants, make = rk4_corners
    # each corner its own loop options: an extra actuation delay is the loop's, not the plant's
    options = [dataclasses.replace(setup.loop, actuation_delay=d) for d in (0, 1, 0)]
    runs = [simulate(p, make(), ref, o) for p, o in zip(plants, options)]
    got = simulate_together(RK4Batch(plants, ref.ts), [make() for _ in plants], ref, options)
    _assert_same_runs(got, runs)
    assert all(g.plant_time_s is None and g.wall_s == got[0].wall_s for g in got)


def test_panda_with_its_urdf_damping_equals_too():
    """Panda's 0.003 N·m·s/rad stays inside the RK4 stages, as RK4Plant keeps it."""
    setup, ref, plants, make = corner_setup("arm", ["robot.model=panda"], 2, 30, engine="rk4")
    assert all(np.all(p.viscous > 0) for p in plants)
    runs = [simulate(p, make(), ref, setup.loop) for p in plants]
    _assert_same_runs(simulate_together(RK4Batch(plants, ref.ts), [make(), make()], ref), runs)


def test_what_rk4batch_cannot_take_is_refused(rk4_corners):
    setup, ref, plants, _ = rk4_corners
    robot = plants[1].robot
    with pytest.raises(BadArgument, match=r"corner 1 .*Coulomb friction"):
        RK4Batch([plants[0], RK4Plant(robot, coulomb_friction=0.5)], ref.ts)
    with pytest.raises(BadArgument, match=r"different substeps per sample \(\[2, 3\]\)"):
        RK4Batch([plants[0], RK4Plant(robot, substeps=3)], ref.ts)
    with pytest.raises(BadArgument, match="RK4Plants"):
        RK4Batch([], ref.ts)
    batch = RK4Batch(plants, ref.ts)
    with pytest.raises(BadArgument, match="batch's control sample"):
        batch.plants[0].apply(np.zeros(2), 2 * ref.ts)
    with pytest.raises(BadArgument, match="NaN or infinite"):
        batch.plants[0].apply(np.array([np.nan, 0.0]), ref.ts)
    with pytest.raises(BadArgument, match="one per corner: 3 plants, 2 controllers"):
        simulate_together(batch, [None, None], ref)  # type: ignore[list-item]


def test_an_unstable_rk4_corner_stops_the_batch(rk4_corners):
    _, ref, plants, _ = rk4_corners
    batch = RK4Batch(plants, ref.ts)
    for view in batch.plants:
        view.reset(ref.q[0], np.zeros(2))
    batch.plants[2].apply(np.array([1e308, 0.0]), ref.ts)
    with pytest.raises(PlantStopped, match=r"corner\(s\) \[2\]"):
        batch.step()


# ------------------------------------------------------------------ MuJoCo's rollout (the bench's)


@pytest.fixture(scope="module")
def mujoco_corners():
    pytest.importorskip("mujoco")
    return corner_setup("paper-two-link", [], 3, SAMPLES)


@pytest.mark.parametrize("threads", [0, 2])
def test_mujoco_corners_rolled_out_equal_their_own_simulate_runs(mujoco_corners, threads):
    from npgmv_robotics.app.bench_batch import RolloutBatch

    setup, ref, plants, make = mujoco_corners
    runs = [simulate(p, make(), ref, setup.loop) for p in plants]
    batch = RolloutBatch(plants, ref.ts, threads=threads)
    try:
        got = simulate_together(batch, [make() for _ in plants], ref, setup.loop)
    finally:
        batch.close()
    _assert_same_runs(got, runs)


def test_mujoco_models_of_different_sizes_are_refused(mujoco_corners):
    from npgmv_robotics.app.bench_batch import RolloutBatch
    from npgmv_robotics.scenario.setup import build_plant

    setup, ref, plants, _ = mujoco_corners
    bare = build_plant(setup.config, setup.robot)  # no payload: one body fewer
    with pytest.raises(BadArgument, match="nbody"):
        RolloutBatch([plants[0], bare], ref.ts)


def test_an_unstable_mujoco_corner_stops_the_batch(mujoco_corners):
    from npgmv_robotics.app.bench_batch import RolloutBatch

    _, ref, plants, _ = mujoco_corners
    batch = RolloutBatch(plants, ref.ts)
    try:
        for view in batch.plants:
            view.reset(ref.q[0], np.zeros(2))
        batch.plants[1].apply(np.array([np.inf, 0.0]), ref.ts)
        with pytest.raises(PlantStopped, match=r"corner\(s\) \[1\]"):
            batch.step()
    finally:
        batch.close()
