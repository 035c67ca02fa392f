"""The controller's state estimate in a run (issue 24: "the estimate" among what a saved run
holds): NPGMV's Kalman filter x^(t|t) (eqs. 9-10), the baselines' measurement and backward
difference, recorded by the loop as `SimulationResult.q_hat`, `v_hat`."""

from __future__ import annotations

import numpy as np
import pytest

import npgmv_robotics as npg
from npgmv_robotics.errors import BadArgument
from npgmv_robotics.law.compiled import available as kernel_available
from npgmv_robotics.scenario.setup import build_controller

SAMPLES = 400


@pytest.fixture(scope="module")
def ur5():
    setup = npg.Setup.from_config(
        npg.load_config("arm", ["robot.model=ur5", "controller.design=given"])
    )
    r = setup.reference
    short = npg.Reference(r.ts, r.q[:SAMPLES], r.v[:SAMPLES], r.a[:SAMPLES])
    return setup, short


def _run(setup, reference, controller, noise: float = 0.0):
    options = npg.LoopOptions(tau_limit=setup.loop.tau_limit, meas_noise_std=noise, seed=3)
    return npg.simulate(setup.plant, controller, reference, options)


@pytest.mark.parametrize(
    "paths",
    [dict(fused=False), dict(compiled=False)],
    ids=["operation by operation", "fused, NumPy"],
)
def test_every_step_path_gives_the_same_kalman_estimate(ur5, paths):
    """The fused product (compiled kernel or NumPy) and the step operation by operation keep
    the same x^(t|t): the estimates agree to round-off, with measurement noise."""
    setup, reference = ur5
    robot = setup.robot
    ts = setup.config.controller.ts
    main = npg.ArmNPGMVController(robot, ts)
    if not paths.get("compiled", True) or kernel_available():
        assert main.step_path != npg.ArmNPGMVController(robot, ts, **paths).step_path
    a = _run(setup, reference, main, noise=1e-5)
    b = _run(setup, reference, npg.ArmNPGMVController(robot, ts, **paths), noise=1e-5)
    assert a.q_hat is not None and a.q_hat.shape == a.v_hat.shape == (SAMPLES, robot.nv)
    np.testing.assert_allclose(a.q_hat, b.q_hat, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.v_hat, b.v_hat, rtol=0, atol=1e-6)


def test_the_kalman_estimate_follows_the_true_state(ur5):
    """Noise-free, x^(t|t) is the arm's state to 1e-7 rad and 1e-4 rad/s (RMS, after the
    first 0.1 s) while it moves at over 1 rad/s; with the 1e-5 rad of noise the filter is
    designed for, q^ is no further from q than the measurement is, and v^ no noisier than
    the measurement's backward difference would be (sqrt(2) 1e-5 / Ts), within 25 %."""
    setup, reference = ur5
    controller = build_controller(setup.config, setup.robot)

    def rms(x):
        return float(np.sqrt(np.mean(x[50:] ** 2)))

    clean = _run(setup, reference, controller)
    assert np.abs(clean.v).max() > 1.0  # the reference moves: the comparison is not of zeros
    assert rms(clean.q_hat - clean.q) < 1e-7 and rms(clean.v_hat - clean.v) < 1e-4
    noisy = _run(setup, reference, controller, noise=1e-5)
    assert rms(noisy.q_hat - noisy.q) < 1e-5
    assert rms(noisy.v_hat - noisy.v) < 1.25 * np.sqrt(2) * 1e-5 / reference.ts


def test_the_baselines_record_what_they_act_on(ur5):
    """Computed torque's estimate is the measurement and its backward difference; PD offers
    none (it differentiates the error), and its run has no estimate."""
    setup, reference = ur5
    ct = _run(setup, reference, build_controller(setup.config, setup.robot, "computed_torque"))
    np.testing.assert_array_equal(ct.q_hat, ct.q)  # noise-free: the measurement is q
    np.testing.assert_allclose(ct.v_hat[1:], np.diff(ct.q, axis=0) / reference.ts, atol=1e-12)
    pd = _run(setup, reference, build_controller(setup.config, setup.robot, "pd"))
    assert pd.q_hat is None and pd.v_hat is None


def test_an_estimate_of_the_wrong_shape_is_one_line_naming_the_controller(ur5):
    setup, reference = ur5

    class Wrong:
        name, preview_samples = "mine", 0

        def reset(self):
            pass

        def step(self, q, preview):
            return np.zeros(q.shape[0])

        def estimate(self):
            return np.zeros(3)

    with pytest.raises(
        BadArgument, match=r"mine: estimate\(\) returned shape \(3,\), expected \(12,\)"
    ):
        _run(setup, reference, Wrong())
