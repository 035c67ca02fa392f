"""The Python API's defaults are the scenario's: `ArmNPGMVController(robot, ts)` is the
controller `Setup.from_config(load_config("arm", ...))` builds (controller.design = "given"),
torque for torque; an explicit None still means none."""

from __future__ import annotations

import numpy as np
import pytest

import npgmv_robotics as npg
from npgmv_robotics.loop.interfaces import Preview
from npgmv_robotics.scenario.setup import build_controller

SAMPLES = 300  # of the scenario's reference, 0.6 s


@pytest.fixture(scope="module")
def setup():
    return npg.Setup.from_config(
        npg.load_config("arm", ["robot.model=ur5", "controller.design=given"])
    )


def _torques(controller, reference) -> np.ndarray:
    """The controller's torques along the reference, measuring it with a small offset."""
    controller.reset()
    taus = []
    for i in range(SAMPLES):
        q = reference.q[i] + 0.01 * np.sin(0.05 * i + np.arange(reference.q.shape[1]))
        preview = Preview(
            i,
            i * reference.ts,
            reference.window(i, controller.preview_samples),
            reference.v[i],
            reference.a[i],
        )
        taus.append(controller.step(q, preview))
    return np.array(taus)


def test_the_api_defaults_build_the_scenarios_controller(setup):
    robot = npg.Robot.load("ur5")
    ours = npg.ArmNPGMVController(robot, setup.config.controller.ts)
    scenario = build_controller(setup.config, setup.robot)
    assert ours.horizon == scenario.horizon == 10
    mine, theirs = _torques(ours, setup.reference), _torques(scenario, setup.reference)
    assert np.abs(theirs).max() > 1.0  # gravity held: the comparison is not of zeros
    np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-12)  # 0.0 seen
    np.testing.assert_array_equal(ours.tau_limit, robot.effort_limit)


def test_an_explicit_none_still_means_none(setup):
    """torque_scale=None is S = I (the paper's), damping=None and tau_limit=None model none:
    another controller than the default's."""
    robot = npg.Robot.load("ur5")
    plain = npg.ArmNPGMVController(
        robot, 0.002, torque_scale=None, damping=None, coulomb_friction=None, tau_limit=None
    )
    assert plain.tau_limit is None
    default = npg.ArmNPGMVController(robot, 0.002)
    a, b = _torques(plain, setup.reference), _torques(default, setup.reference)
    assert np.abs(a - b).max() > 1.0


def test_metrics_take_the_horizon_from_the_result(setup):
    """metrics() without horizon reports the NPGMV run's N (SimulationResult.horizon), a
    baseline's None; a horizon given still wins."""
    r = setup.reference
    short = npg.Reference(r.ts, r.q[:40], r.v[:40], r.a[:40])
    robot = npg.Robot.load("ur5")
    run = npg.simulate(
        setup.plant, npg.ArmNPGMVController(robot, r.ts, horizon=4), short, setup.loop
    )
    assert run.horizon == 4
    assert npg.metrics(run, setup.loop.tau_limit)["horizon"] == 4
    assert npg.metrics(run, setup.loop.tau_limit, horizon=7)["horizon"] == 7
    pd = npg.simulate(
        setup.plant, build_controller(setup.config, setup.robot, "pd"), short, setup.loop
    )
    assert pd.horizon is None and npg.metrics(pd, setup.loop.tau_limit)["horizon"] is None


def test_reference_pose_is_a_configuration_and_the_docs_say_so():
    """Robot.reference_pose() is Pinocchio's nq configuration (its callers pass it to
    mass_matrix, coordinates); docs/api.md says so and how to get joint coordinates."""
    from pathlib import Path

    arm = npg.Robot.load("double_pendulum_continuous")
    assert (arm.model.nq, arm.nv) == (4, 2)
    assert arm.reference_pose().shape == (4,)
    assert arm.coordinates(arm.reference_pose()).shape == (2,)
    docs = " ".join((Path(__file__).parents[1] / "docs" / "api.md").read_text().split())
    assert "`Robot.reference_pose()` and `Robot.configuration(theta)` return it" in docs
    assert "`robot.coordinates(robot.reference_pose())` is the reference pose in joint" in docs


def test_computed_torque_models_the_urdfs_friction_by_default():
    """ComputedTorqueController's damping and Coulomb friction default to the URDF's, as the
    scenario passes them (controller.model_friction = true); None models none."""
    from pathlib import Path

    import npgmv_robotics

    urdf = Path(npgmv_robotics.__file__).parent / "data" / "urdf" / "friction_arm.urdf"
    arm = npg.Robot.load(str(urdf))
    assert np.any(arm.damping > 0) and np.any(arm.coulomb_friction > 0)
    default = npg.ComputedTorqueController(arm, 100.0, 20.0, 0.002)
    np.testing.assert_array_equal(default.damping, arm.damping)
    np.testing.assert_array_equal(default.coulomb, arm.coulomb_friction)
    none = npg.ComputedTorqueController(
        arm, 100.0, 20.0, 0.002, damping=None, coulomb_friction=None
    )
    assert none.damping is None and none.coulomb is None


@pytest.mark.parametrize("overrides", [[], ["controller.fc_scaling=none"]], ids=["inertia", "none"])
def test_pd_for_arm_is_the_scenarios_pd(overrides):
    """PDController.for_arm(robot, ts) is the PD the scenario builds (tau = S C_PD e, S = diag
    W_1k^-1 at the reference pose with the URDF's damping; torque_scale=None: S = I), gain for
    gain, on an arm with damping (friction_arm) and on ur5."""
    from pathlib import Path

    import npgmv_robotics

    urdf = Path(npgmv_robotics.__file__).parent / "data" / "urdf" / "friction_arm.urdf"
    for spec in (["robot.model=ur5"], [f"robot.urdf={urdf}"]):
        config = npg.load_config("arm", [*spec, "controller.design=given", *overrides])
        robot = npg.Setup.from_config(config).robot
        scenario = build_controller(config, robot, "pd")
        scale = None if overrides else "inertia"
        ours = npg.PDController.for_arm(robot, config.controller.ts, torque_scale=scale)
        np.testing.assert_allclose(ours.Kp, scenario.Kp, rtol=1e-13, atol=0)
        np.testing.assert_allclose(ours.Kd, scenario.Kd, rtol=1e-13, atol=0)
        if not overrides:  # the scaling is the arm's inertia, not I: joints get different gains
            assert np.ptp(np.diag(ours.Kp)) > 0.1 * np.diag(ours.Kp).max()
    with pytest.raises(ValueError, match="torque_scale: must be 6 finite values > 0"):
        npg.PDController.for_arm(robot, 0.002, torque_scale=[1.0] * 5 + [-1.0])
