"""ArmNPGMVController's arguments: each bad one refused as a BadArgument naming it (the scenario
layer maps the name to the user's key), never as a config key or as another argument."""

import numpy as np
import pytest

import npgmv_robotics as npg
from npgmv_robotics.errors import BadArgument
from npgmv_robotics.law.linear import Weighting


@pytest.fixture(scope="module")
def ur5():
    return npg.Robot.load("ur5")


def _build(robot, **kwargs):
    return npg.ArmNPGMVController(robot, 0.002, Kp=2000.0, Kd=100.0, horizon=3, **kwargs)


@pytest.mark.parametrize(
    "kwargs, argument, message",
    [
        # issue 26: a vector torque_scale of the wrong shape was refused as "controller.Fc"
        (dict(torque_scale=np.ones(5)), "torque_scale", "must be 6 finite values > 0"),
        (dict(torque_scale=-np.ones(6)), "torque_scale", "got shape (6, 6)"),
        (dict(torque_scale=np.ones((6, 6))), "torque_scale", "a diagonal 6 x 6 matrix"),
        (dict(torque_scale="big"), "torque_scale", "must be numbers"),
        # issue 26: NaN and negative limits were applied as given
        (dict(tau_limit=np.nan), "tau_limit", "must be 6 values > 0"),
        (dict(tau_limit=-5.0), "tau_limit", "got -5.0"),
        (dict(tau_limit=np.ones(3)), "tau_limit", "must be 6 values > 0"),
        (dict(rho=0.0), "rho", "must be > 0 (F_ck = -rho I), got 0.0"),
        (dict(stability_check="maybe"), "stability_check", "must be error, warn or off"),
        (dict(horizon=-1), "horizon", "must be an integer >= 0, got -1"),
        (dict(lam=[0.1, 0.2]), "lam", "must be a finite scalar or 4 values"),
        (
            dict(
                Pc=Weighting(
                    Aw=np.zeros((0, 0)),
                    Bw=np.zeros((0, 6)),
                    Cw=np.zeros((2, 0)),
                    Dw=np.ones((2, 6)),
                )
            ),
            "Pc",
            "its D must be 6 x 6",
        ),
    ],
)
def test_each_bad_argument_is_named(ur5, kwargs, argument, message):
    arguments = {"horizon": 3, **kwargs}
    with pytest.raises(BadArgument) as caught:
        npg.ArmNPGMVController(ur5, 0.002, Kp=2000.0, Kd=100.0, **arguments)
    assert caught.value.argument == argument
    assert message in caught.value.message, caught.value.message


def test_a_scalar_limit_and_a_vector_scale_are_per_joint(ur5):
    """tau_limit 50 is 50 on every joint (the compiled step and the NumPy one alike); a
    torque_scale vector is the diagonal S: the same controller as the matrix."""
    q = ur5.coordinates(ur5.reference_pose())
    taus = []
    for scale in (np.full(6, 2.0), np.diag(np.full(6, 2.0))):
        c = _build(ur5, tau_limit=50.0, torque_scale=scale)
        np.testing.assert_array_equal(c.tau_limit, np.full(6, 50.0))
        preview = npg.Preview(
            0, 0.0, np.tile(q + 0.01, (c.preview_samples + 1, 1)), np.zeros(6), np.zeros(6)
        )
        taus.append(c.step(q, preview))
    np.testing.assert_array_equal(taus[0], taus[1])
