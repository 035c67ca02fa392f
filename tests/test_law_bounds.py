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
