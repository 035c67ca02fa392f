"""The fused step (law/fused.py, law/structured.py) against the step operation by operation.

The reference is the controller with `fused=None`: the Kalman filter's update and prediction, the
k-step predictor, the weighting of each reference sample and the law's own prediction, each
evaluated as written in the paper. Both are fed the same measurements (a recorded closed loop
with measurement noise, so the states are not the smooth ones of a noiseless run) and must give
the same torques to round-off, for every solve path a design can take.
"""

import numpy as np
import pytest

from npgmv_robotics.law import compiled
from npgmv_robotics.law.channels import channel_block, single_channel
from npgmv_robotics.law.estimation import SteadyStateKalmanFilter
from npgmv_robotics.law.structured import StructuredSolve, uses_one_triangular_system
from npgmv_robotics.loop.interfaces import Preview
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller

DESIGNS = {
    "two-link": ("paper-two-link", []),
    "two-link, delay 2": ("paper-two-link", ["controller.delay=2", "plant.delay=2"]),
    "two-link, N 0": ("paper-two-link", ["controller.horizon=0"]),
    "two-link, N 1, lam": ("paper-two-link", ["controller.horizon=1", "controller.lam=0.3"]),
    "two-link, disturbance": ("paper-two-link", ["estimator.disturbance_std=10.0"]),
    "two-link, filtered derivative": (
        "paper-two-link",
        ["controller.derivative_filter_s=0.01", "controller.delay=1"],
    ),
    "two-link, per-joint gains": ("paper-two-link", ["controller.kp=[900.0, 1400.0]"]),
    "two-link, anti-windup": (
        "paper-two-link",
        ["controller.antiwindup_gain=5.0", "plant.tau_limit=30.0"],
    ),
    "panda": ("arm", ["robot.model=panda", "controller.horizon=5"]),
    "panda, delay 1, disturbance": (
        "arm",
        [
            "robot.model=panda",
            "controller.horizon=3",
            "controller.delay=1",
            "plant.delay=1",
            "estimator.disturbance_std=5.0",
        ],
    ),
    "damped arm (coupled)": ("arm", ["robot.urdf=urdf/damped_arm.urdf", "controller.horizon=10"]),
    "z1 (exact damping, coupled)": ("arm", ["robot.model=z1", "controller.horizon=10"]),
    "kinova (continuous joints)": ("arm", ["robot.model=kinova", "controller.horizon=5"]),
    "ur5, per-joint gains, delay 2": (
        "arm",
        [
            "robot.model=ur5",
            "controller.kp=[2000.0, 1500.0, 2000.0, 900.0, 2000.0, 2500.0]",
            "controller.delay=2",
            "plant.delay=2",
        ],
    ),
}


# the designs the compiled kernel runs: structured, mild or no damping modelled
COMPILED_DESIGNS = {
    "two-link",
    "two-link, delay 2",
    "two-link, N 0",
    "two-link, N 1, lam",
    "two-link, disturbance",
    "two-link, filtered derivative",
    "panda",
    "panda, delay 1, disturbance",
    "kinova (continuous joints)",
}


def _recorded_inputs(setup, controller, steps, noise_std, seed=0):
    """The measurements and previews of a closed loop run by `controller`, with noise."""
    rng = np.random.default_rng(seed)
    ref, plant, ts = setup.reference, setup.plant, controller.ts
    n = controller.n
    plant.reset(np.array(ref.q[0]), np.zeros(n))
    controller.reset()
    inputs = []
    for i in range(steps):
        _, v_d, a_d = ref.sample(i)
        q = plant.measure() + noise_std * rng.standard_normal(n)
        preview = Preview(i, i * ts, ref.window(i, controller.preview_samples), v_d, a_d)
        inputs.append((q, preview))
        tau = controller.step(q, preview)
        plant.apply(np.clip(tau, -500, 500), ts)
    return inputs


@pytest.mark.parametrize("path", ["numpy", "compiled"])
@pytest.mark.parametrize("name", list(DESIGNS))
def test_the_fused_step_is_the_reference_step(name, path):
    """The fused step in NumPy, and in the compiled kernel where the design takes it
    (law/compiled.py; the other designs run the NumPy step in both cases)."""
    scenario, overrides = DESIGNS[name]
    setup = Setup.from_config(load_config(scenario, overrides))
    fused = build_controller(setup.config, setup.robot)
    assert fused.fused is not None
    if path == "numpy":
        fused.compiled = None
    elif compiled.available():
        assert (fused.compiled is not None) == (name in COMPILED_DESIGNS), name
    reference = build_controller(setup.config, setup.robot)
    reference.fused = None
    inputs = _recorded_inputs(setup, reference, 150, noise_std=1e-3)
    reference.reset()
    fused.reset()
    worst = 0.0
    for q, preview in inputs:
        tau_ref = reference.step(q, preview)
        tau = fused.step(q, preview)
        worst = max(worst, float(np.abs(tau - tau_ref).max() / max(1.0, np.abs(tau_ref).max())))
    assert worst < 1e-9, f"{name}: {worst:.3g}"
    # and the state estimates agree too
    np.testing.assert_allclose(fused.prediction(), reference.prediction(), rtol=1e-9, atol=1e-9)


def test_the_arm_models_are_built_per_joint_and_per_joint_gains_are_not():
    setup = Setup.from_config(load_config("arm", ["robot.model=panda"]))
    ctrl = build_controller(setup.config, setup.robot)
    assert ctrl.fused.channels == 7 and ctrl.filter.channels == 7
    rows, cols = ctrl.fused.size
    N1 = ctrl.horizon + 1
    assert cols <= N1 + 12 and rows <= 2 * N1 + 12  # one joint's product, not 7 joints'
    setup2 = Setup.from_config(load_config("paper-two-link", ["controller.kp=[900.0, 1400.0]"]))
    ctrl2 = build_controller(setup2.config, setup2.robot)
    assert ctrl2.fused.channels == 1 and ctrl2.filter.channels == 1
    assert not ctrl2.law.is_structured


def test_the_per_joint_kalman_gain_is_the_dense_riccati_gain():
    setup = Setup.from_config(
        load_config("arm", ["robot.model=ur5", "controller.delay=1", "estimator.disturbance_std=3"])
    )
    ctrl = build_controller(setup.config, setup.robot)
    dense = SteadyStateKalmanFilter(ctrl.linear, 1e-5)
    per_joint = SteadyStateKalmanFilter(ctrl.linear, 1e-5, channels=ctrl.n)
    assert np.abs(per_joint.gain - dense.gain).max() < 1e-10 * np.abs(dense.gain).max()
    assert channel_block(per_joint.gain, ctrl.n) is not None  # exactly K_s (x) I
    with pytest.raises(ValueError, match="identical decoupled channels"):
        SteadyStateKalmanFilter(ctrl.linear, np.arange(1, ctrl.n + 1) * 1e-5, channels=ctrl.n)


def test_channel_blocks_are_exact():
    X = np.kron(np.array([[1.0, 2.0], [0.5, -1.0]]), np.eye(3))
    np.testing.assert_array_equal(channel_block(X, 3), [[1.0, 2.0], [0.5, -1.0]])
    X[1, 0] = 1e-300  # any coupling, however small, is a coupling
    assert channel_block(X, 3) is None
    assert channel_block(np.eye(4), 3) is None  # not a multiple of 3


@pytest.mark.parametrize("m, N1", [(3, 4), (7, 11), (7, 101), (24, 51)])
def test_both_triangular_forms_solve_the_sylvester_equation(m, N1):
    """u0 from either form against a dense solve of D H X + X Y_s^T = C (vec form)."""
    rng = np.random.default_rng(m * N1)
    Ys = np.triu(rng.normal(size=(N1, N1))) + np.diag(rng.uniform(0.5, 2, N1))
    Ps = rng.normal(size=(N1, N1))
    d = rng.uniform(0.2, 3.0, m)
    R = rng.normal(size=(m, m))
    H = R @ R.T + m * np.eye(m)
    n, u_bar, E = rng.normal(size=m), rng.normal(size=m), rng.normal(size=(N1, m))
    C = (Ps @ E).T + (d * (u_bar - n))[:, None]
    # vec(X) column-major: (Y_s (x) I + I (x) D H) vec X = vec C
    big = np.kron(Ys, np.eye(m)) + np.kron(np.eye(N1), np.diag(d) @ H)
    X = np.linalg.solve(big, C.T.ravel()).reshape(N1, m).T
    for one_system in (True, False):
        S = StructuredSolve(Ys, d, one_system=one_system)
        u, u0 = S.solve(np.triu(H), n, u_bar, Ps @ E)  # the upper triangle is enough
        np.testing.assert_allclose(u0, X[:, 0], rtol=1e-9, atol=1e-12 * np.abs(X).max())
        np.testing.assert_allclose(u, H @ X[:, 0] + n, rtol=1e-9, atol=1e-12 * np.abs(u).max())
    assert StructuredSolve(Ys, d).one_system == uses_one_triangular_system(m, N1)


def test_the_size_rule_keeps_large_designs_off_the_dense_system():
    assert uses_one_triangular_system(7, 11)  # panda, N = 10: one system of 77
    assert not uses_one_triangular_system(7, 101)  # panda, N = 100
    assert not uses_one_triangular_system(24, 51)  # a 24-joint chain, N = 50
    for m in range(1, 40):
        for N1 in range(1, 300, 7):
            if uses_one_triangular_system(m, N1):
                assert (m * N1) ** 2 * 8 < 4 * 2**20  # the dense system stays under 4 MiB


def test_a_structured_design_never_forms_the_dense_matrices():
    setup = Setup.from_config(load_config("arm", ["robot.model=panda", "controller.horizon=60"]))
    ctrl = build_controller(setup.config, setup.robot)
    assert ctrl.law.is_structured and single_channel(ctrl.linear, ctrl.n) is not None
    ref = setup.reference
    ctrl.reset()
    q = np.array(ref.q[0])
    for i in range(5):
        ctrl.step(
            q, Preview(i, i * ref.ts, ref.window(i, ctrl.preview_samples), ref.v[i], ref.a[i])
        )
    assert ctrl.law._dense == {}  # no Y, P_CN, F_CN0, V_N, C_phi
    assert "7 triangular systems of size 61" in ctrl.law.solve_path
    # asked for, they are the Kronecker products of the single-channel factors
    Y = ctrl.law.Y
    assert Y.shape == (7 * 61, 7 * 61) and channel_block(Y, 7) is not None


def test_the_linear_part_allocates_nothing_of_the_problems_size():
    """advance + commit on the 24-joint chain at N = 50 (b alone is 51 x 24 doubles, 9.8 kB):
    the traced peak grows by less than 2 kB, a few Python view objects at most."""
    import tracemalloc

    setup = Setup.from_config(
        load_config(
            "arm",
            ["robot.urdf=urdf/chain24.urdf", "controller.rho=0.1", "controller.horizon=50"],
        )
    )
    ctrl = build_controller(setup.config, setup.robot)
    fused, ref = ctrl.fused, setup.reference
    ctrl.reset()
    ctrl.step(
        np.array(ref.q[0]), Preview(0, 0.0, ref.window(0, ctrl.preview_samples), ref.v[0], ref.a[0])
    )
    q, r = np.array(ref.q[1]), np.array(ref.q[ctrl.preview_samples])
    u0 = np.zeros(ctrl.n)
    fused.advance(q, r)
    fused.commit(u0)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        for _ in range(5):
            fused.advance(q, r)
            fused.commit(u0)
        current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert fused.b.nbytes >= 9000
    assert peak - base < 2048 and current - base < 1024, (peak - base, current - base)


@pytest.mark.parametrize(
    "seed, delay, nw, proper",
    [(0, 0, 0, False), (1, 1, 2, True), (2, 3, 1, False), (3, 2, 3, True), (4, 0, 1, True)],
)
def test_the_fused_product_is_the_linear_step_on_random_systems(seed, delay, nw, proper):
    """Not an arm: a random stable plant (4 states, 2 inputs, 2 outputs; E != 0 when proper:
    the law then predicts from t+k, preview offset k, 0 in the last case), a random weighting
    with nw states, delay k; x^(t+k|t) and b from the product against the filter, the
    predictor, the weighting and `weighted_error_term` run one by one."""
    from npgmv_robotics.law.fused import FusedLinearStep
    from npgmv_robotics.law.linear import LinearSubsystem, Weighting, augment_weighting
    from npgmv_robotics.law.npgmv import NPGMV

    rng = np.random.default_rng(seed)
    A = rng.normal(size=(4, 4))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    plant = LinearSubsystem(
        A,
        rng.normal(size=(4, 2)),
        rng.normal(size=(2, 4)),
        D=rng.normal(size=(4, 4)),
        E=rng.normal(size=(2, 2)) if proper else None,
        delay=delay,
    )
    Aw = rng.normal(size=(nw, nw))
    if nw:
        Aw *= 0.5 / max(abs(np.linalg.eigvals(Aw)))
    Pc = Weighting(
        Aw=Aw, Bw=rng.normal(size=(nw, 2)), Cw=rng.normal(size=(2, nw)), Dw=rng.normal(size=(2, 2))
    )
    linear = augment_weighting(plant, Pc)
    law = NPGMV(linear, horizon=4, lam=0.3)
    kf = SteadyStateKalmanFilter(linear, 0.1)
    fused = FusedLinearStep(linear, kf, Pc, law)
    assert fused.channels == 1 and law.lead == (0 if proper else 1)
    L = law.preview_offset + law.horizon
    signal = rng.normal(size=(40 + L, 2))  # the reference, row i = r(i)
    x0 = rng.normal(size=linear.n_states)
    fused.start(x0, signal[: L + 1])
    # the same, one operation at a time
    z, past = x0.copy(), np.zeros((delay, 2))
    rp, w = Pc.run(signal[: L + 1])
    window = rp[law.preview_offset :]
    worst = 0.0
    for t in range(40):
        y = rng.normal(size=2)
        if t:
            rp_new = Pc.Cw @ w + Pc.Dw @ signal[t + L]
            w = Pc.Aw @ w + Pc.Bw @ signal[t + L]
            window = np.vstack([window[1:], rp_new])
        delayed = past[0] if delay else np.zeros(2)
        x_hat = z + kf.gain @ (y - kf.C @ z - (kf.E @ delayed if delay else 0.0))
        x_pred = law.predictor.predict(x_hat, past)
        b = law.weighted_error_term(x_pred, window)
        x_fused = fused.advance(y, signal[t + L])
        scale = max(1.0, np.abs(b).max())
        worst = max(
            worst,
            np.abs(x_fused - x_pred).max() / max(1.0, np.abs(x_pred).max()),
            np.abs(fused.b.ravel() - b).max() / scale,
        )
        u0 = rng.normal(size=2)
        fused.commit(u0)
        if delay:
            z = linear.A @ x_hat + linear.B @ past[0]
            past = np.vstack([past[1:], u0])
        else:
            z = linear.A @ x_hat + linear.B @ u0
        np.testing.assert_allclose(fused.prediction(), z, rtol=1e-9, atol=1e-9)
    assert worst < 1e-10, worst
