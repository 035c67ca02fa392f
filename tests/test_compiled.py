"""The compiled step (law/compiled.py, npgmv_robotics/_armstep.c) against the same step in
NumPy, on the branches the kernel has: the torque limit clipping (its own Cholesky solve), no
gravity offset, the largest sizes, the inputs a caller may pass, and no allocation.

The NumPy step is itself held to the step operation by operation in tests/test_fused.py (both
paths, 14 designs). The kernel is an optional part of the install: these tests are skipped where
it was not built, unless NPGMV_REQUIRE_KERNEL is set (as .ci/run does), where they fail.
"""

import os
import tracemalloc

import numpy as np
import pytest

from npgmv_robotics.errors import RunStopped
from npgmv_robotics.law import compiled
from npgmv_robotics.loop.interfaces import Preview
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller

if not compiled.available():
    if os.environ.get("NPGMV_REQUIRE_KERNEL"):
        raise RuntimeError("NPGMV_REQUIRE_KERNEL is set but npgmv_robotics._armstep was not built")
    pytest.skip("the compiled kernel was not built with this install", allow_module_level=True)


def _pair(scenario, overrides):
    """The controller of a scenario twice: with the compiled step, and in NumPy."""
    setup = Setup.from_config(load_config(scenario, overrides))
    fast = build_controller(setup.config, setup.robot)
    slow = build_controller(setup.config, setup.robot)
    assert fast.compiled is not None, fast.step_path
    slow.compiled = None
    return setup, fast, slow


def _run_both(setup, fast, slow, steps, noise_std=1e-3, seed=0, torque_clip=None):
    """Both controllers fed the measurements of one closed loop (driven by the NumPy one, with
    noise); the worst relative torque difference, and the torques of each (NumPy, compiled)."""
    rng = np.random.default_rng(seed)
    ref, plant, ts, n = setup.reference, setup.plant, fast.ts, fast.n
    plant.reset(np.array(ref.q[0]), np.zeros(n))
    fast.reset(), slow.reset()
    worst, taus, fast_taus = 0.0, [], []
    for i in range(steps):
        _, v_d, a_d = ref.sample(min(i, ref.n_samples - 1))
        q = plant.measure() + noise_std * rng.standard_normal(n)
        preview = Preview(i, i * ts, ref.window(i, fast.preview_samples), v_d, a_d)
        tau_slow = slow.step(q, preview)
        tau_fast = fast.step(q, preview)
        scale = max(1.0, float(np.abs(tau_slow).max()))
        worst = max(worst, float(np.abs(tau_fast - tau_slow).max()) / scale)
        taus.append(tau_slow)
        fast_taus.append(tau_fast)
        applied = tau_slow if torque_clip is None else np.clip(tau_slow, -torque_clip, torque_clip)
        plant.apply(applied, ts)
    np.testing.assert_allclose(fast.prediction(), slow.prediction(), rtol=1e-9, atol=1e-9)
    return worst, np.array(taus), np.array(fast_taus)


def test_the_torque_limit_it_knows_clips_as_the_numpy_step_does():
    """A two-link arm whose controller knows a 30 N·m limit and no anti-windup: the design stays
    structured, and the u0 believed applied comes from the kernel's Cholesky solve of
    H u0 = sat(u) - n whenever a joint is clipped."""
    setup, fast, slow = _pair("paper-two-link", ["plant.tau_limit=30.0"])
    assert fast.tau_limit is not None and fast.law.is_structured
    worst, taus, _ = _run_both(setup, fast, slow, 200, torque_clip=30.0)
    clipped = int((np.abs(taus) > 30.0).any(axis=1).sum())
    assert clipped >= 10, clipped  # the branch ran, many times
    assert worst < 1e-9, worst


def test_no_gravity_offset_and_no_damping():
    setup, fast, slow = _pair("paper-two-link", ["controller.gravity_offset=false"])
    assert fast.law.control_offset is None
    worst, *_ = _run_both(setup, fast, slow, 150)
    assert worst < 1e-9, worst


@pytest.mark.parametrize(
    "scenario, overrides",
    [
        ("arm", ["robot.model=panda", "controller.horizon=100"]),
        ("arm", ["robot.urdf=urdf/chain24.urdf", "controller.rho=0.1", "controller.horizon=50"]),
    ],
    ids=["panda N=100", "chain24 N=50"],
)
def test_the_largest_sizes(scenario, overrides):
    """The NumPy step takes m triangular systems of size N+1 here; the kernel one
    back-substitution of all m at once."""
    setup, fast, slow = _pair(scenario, overrides)
    assert "triangular systems" in slow.step_path
    worst, *_ = _run_both(setup, fast, slow, 40, noise_std=1e-4)
    assert worst < 1e-9, worst


@pytest.fixture(scope="module")
def panda():
    setup, fast, slow = _pair("arm", ["robot.model=panda", "controller.horizon=10"])
    ref = setup.reference
    preview = Preview(0, 0.0, ref.window(0, fast.preview_samples), ref.v[0], ref.a[0])
    return setup, fast, slow, np.array(ref.q[0]), preview


def test_any_measurement_a_caller_may_pass(panda):
    """A list, an int array and a strided view give the torque of the float array; a wrong
    length is refused in one line, a NaN stops the run as the NumPy step does."""
    _, fast, _, q, preview = panda
    results = []
    for y in (q, list(q), q.astype(np.float32), np.repeat(q, 2)[::2]):
        fast.reset()
        fast.step(q, preview)
        results.append(fast.step(y, preview))
    np.testing.assert_array_equal(results[0], results[1])
    np.testing.assert_array_equal(results[0], results[3])
    scale = np.abs(results[0]).max()
    np.testing.assert_allclose(results[2], results[0], atol=1e-3 * scale)  # float32 rounds q
    with pytest.raises(ValueError, match="^y must have 7 values$"):
        fast.step(q[:3], preview)
    fast.reset()
    fast.step(q, preview)
    with pytest.raises(RunStopped, match="non-finite state estimate at t = 0.0000 s"):
        fast.step(np.full(7, np.nan), preview)


def test_the_compiled_step_allocates_only_its_torque(panda):
    """100 steps: the traced memory grows by less than 2 kB (the returned torque and
    Pinocchio's 7 x 7 results are freed again)."""
    _, fast, _, q, preview = panda
    fast.reset()
    fast.step(q, preview)
    fast.step(q, preview)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        for _ in range(100):
            fast.step(q, preview)
        current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak - base < 2048 and current - base < 1024, (peak - base, current - base)


def test_the_kernel_refuses_buffers_that_do_not_agree(panda):
    from npgmv_robotics.law.compiled import CompiledStructuredStep

    _, fast, _, _, _ = panda
    structured = fast.law.structured_solve
    with pytest.raises(ValueError, match="tau_limit has 3 values, expected 7"):
        CompiledStructuredStep(fast.fused, structured, offset=True, tau_limit=np.ones(3))
    with pytest.raises(TypeError, match="tau_limit must be float64"):
        CompiledStructuredStep(
            fast.fused, structured, offset=True, tau_limit=np.ones(7, dtype=np.float32)
        )


def test_a_whole_run_agrees_and_takes_the_warm_eigendecomposition():
    """Panda's whole default run (about 1400 samples): the compiled step's torques stay within
    1e-9 of the NumPy step's to the end (the warm-started Jacobi does not drift from dsyev), and
    every sample's eigendecomposition was the warm Jacobi (none fell back to dsyev)."""
    setup, fast, slow = _pair("arm", ["robot.model=panda"])
    steps = setup.reference.n_samples
    worst, *_ = _run_both(setup, fast, slow, steps)
    assert worst < 1e-9, worst
    warm, cold = fast.compiled.eigensolves()
    assert warm + cold == steps and warm == steps, (warm, cold)


def test_large_arms_take_dsyev():
    """Above 16 joints the kernel's eigendecomposition is LAPACK's (its m^3 Jacobi sweeps would
    cost more): the 24-joint chain, every step."""
    setup, fast, slow = _pair(
        "arm", ["robot.urdf=urdf/chain24.urdf", "controller.rho=0.1", "controller.horizon=10"]
    )
    worst, *_ = _run_both(setup, fast, slow, 20, noise_std=1e-4)
    assert worst < 1e-9, worst
    assert fast.compiled.eigensolves() == (0, 20)


def test_a_repeated_run_is_the_same_to_the_bit(panda):
    """reset() forgets the eigendecomposition's warm start as it forgets the filter."""
    setup, fast, _, _, _ = panda
    *_, first = _run_both(setup, fast, _numpy_twin(setup), 60)
    *_, again = _run_both(setup, fast, _numpy_twin(setup), 60)  # it resets both first
    np.testing.assert_array_equal(first, again)


def _numpy_twin(setup):
    twin = build_controller(setup.config, setup.robot)
    twin.compiled = None
    return twin
