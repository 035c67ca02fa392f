"""urdf/chain24.urdf, the bench's large arm: a 24-joint chain whose NPGMV design keeps the
single-channel structure, holds little memory and tracks its reference."""

import tracemalloc

import numpy as np

from npgmv_robotics.loop.simulate import simulate
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller

OVERRIDES = ["robot.urdf=urdf/chain24.urdf", "controller.rho=0.1", "controller.horizon=50"]


def test_the_chain_is_24_joints_built_per_joint():
    setup = Setup.from_config(load_config("arm", OVERRIDES))
    assert setup.robot.nv == setup.robot.nq == 24
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        ctrl = build_controller(setup.config, setup.robot)
        held = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert ctrl.fused.channels == 24 and ctrl.filter.channels == 24
    assert ctrl.law.solve_path == "structured: 24 triangular systems of size 51"
    # nothing of size (m (N+1))^2 = 1224^2 (11.4 MiB) is held: the bound is 5 MiB
    assert held < 5 * 2**20, held / 2**20
    assert ctrl.law._dense == {}


def test_the_chain_tracks_its_reference_at_n_50():
    config = load_config("arm", [*OVERRIDES, "trajectory.settle_s=0.1"])
    setup = Setup.from_config(config)
    ref = setup.reference
    short = type(ref)(ts=ref.ts, q=ref.q[:400], v=ref.v[:400], a=ref.a[:400])
    result = simulate(setup.plant, build_controller(config, setup.robot), short, setup.loop)
    err = np.abs(result.q_ref - result.q).max()
    assert err < 0.05, err
    assert np.all(np.isfinite(result.tau))
