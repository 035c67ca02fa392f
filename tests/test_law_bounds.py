"""The law bounds what it allocates and takes only real numbers, called directly (not only through
a scenario's budget)."""

import tracemalloc

import numpy as np
import pytest

from npgmv_robotics.errors import BadArgument
from npgmv_robotics.law.linear import as_gain, as_matrix, double_integrator
from npgmv_robotics.law.npgmv import MAX_DESIGN_BYTES, NPGMV, design_bytes


@pytest.mark.parametrize("joints, horizon", [(1, 19_999), (2, 9_999), (3, 6_000)])
def test_a_design_beyond_the_memory_limit_is_refused_before_it_is_allocated(joints, horizon):
    assert design_bytes(horizon + 1, joints * (horizon + 1), True, False) > MAX_DESIGN_BYTES
    tracemalloc.start()
    try:
        with pytest.raises(BadArgument) as info:
            NPGMV(double_integrator(joints, 0.01), horizon=horizon)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert info.value.argument == "horizon"
    assert "GiB" in info.value.message and "the limit is 2 GiB" in info.value.message
    assert peak < 64 * 1024**2  # the Markov parameters only, not a (N+1)^2 matrix


def test_a_design_within_the_limit_is_built():
    law = NPGMV(double_integrator(2, 0.01), horizon=200, lam=0.1)
    assert law.horizon == 200 and law.Y.shape == (402, 402)


@pytest.mark.parametrize(
    "call",
    [
        lambda: as_gain(np.array([1.0 + 1e-3j, 2.0]), 2, "Kp"),
        lambda: as_matrix([[1.0, 2.0j]], 1, 2, "A"),
    ],
)
def test_complex_numbers_are_refused_not_cast(call):
    with pytest.raises(BadArgument, match="must be real"):
        call()


def test_a_delay_beyond_the_bound_is_one_line_before_any_allocation():
    """A design's delay k (its fused step's matrices grow as k^2: 2.3 GB at k = 8341 on the
    two-link arm, found by the API fuzz at 300 examples) and the loop's actuation delay are
    bounded; the bound itself is built."""
    from npgmv_robotics.law.linear import MAX_DELAY, double_integrator
    from npgmv_robotics.loop.simulate import MAX_ACTUATION_DELAY, LoopOptions

    with pytest.raises(ValueError, match=rf"^delay: must be an integer in \[0, {MAX_DELAY}\]"):
        double_integrator(2, 0.002, delay=MAX_DELAY + 1)
    assert double_integrator(2, 0.002, delay=MAX_DELAY).delay == MAX_DELAY
    with pytest.raises(ValueError, match=r"^actuation_delay: must be at most 1000 samples"):
        LoopOptions(actuation_delay=MAX_ACTUATION_DELAY + 1)
    assert MAX_ACTUATION_DELAY == MAX_DELAY


@pytest.mark.parametrize("ts", [np.array([0], dtype=object), np.array([0.002]), 0, True, "2ms"])
def test_the_controllers_take_a_sample_time_or_refuse_it_in_one_line(ts):
    """ArmNPGMVController checked ts only after dividing by it (a ZeroDivisionError from an
    object array of 0, found by the API fuzz); every controller now checks it first."""
    from pathlib import Path

    import npgmv_robotics as npg

    arm = npg.Robot.load(str(Path(npg.__file__).parent / "data" / "urdf" / "two_link_planar.urdf"))
    for build in (
        lambda: npg.ArmNPGMVController(arm, ts),
        lambda: npg.PDController(100.0, 10.0, ts, n=2),
        lambda: npg.ComputedTorqueController(arm, 100.0, 10.0, ts),
    ):
        with pytest.raises(ValueError, match=r"^ts: must be "):
            build()


@pytest.mark.parametrize(
    "name, value",
    [
        ("x", [0.0, np.nan]),
        ("x", [0.0, 1j]),
        ("x", np.zeros(3)),
        ("refs", np.full((4, 1), np.inf)),
        ("refs", np.ones((5, 1))),
    ],
)
def test_the_law_refuses_a_state_or_reference_it_cannot_use_instead_of_returning_nan(name, value):
    """NPGMV.control with a NaN state returned a NaN control (found by the API fuzz at 1000
    examples): the state x^(t|t), the references and the past u0 are checked at the call."""
    law = NPGMV(double_integrator(1, 0.01), horizon=3, Fc=-np.eye(1))
    args = {"x": np.zeros(2), "refs": np.ones((4, 1))}
    assert np.all(np.isfinite(law.control(args["x"], args["refs"])))
    args[name] = value
    key = {"x": "x_hat", "refs": "references"}[name]
    with pytest.raises(BadArgument, match=rf"^{key}: must be "):
        law.control(args["x"], args["refs"])
    with pytest.raises(BadArgument, match=rf"^{key}: must be "):
        law.future_controls(args["x"], args["refs"])
