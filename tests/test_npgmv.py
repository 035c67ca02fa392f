"""NPGMV against independent computations: GPC by brute-force least squares of cost (14),
condition (40) to round-off, NGMV at N = 0, and the choice of factor Y."""

import numpy as np
import pytest

from npgmv_robotics.errors import BadArgument
from npgmv_robotics.law.linear import (
    LinearSubsystem,
    augment_weighting,
    double_integrator,
    pd_weighting,
)
from npgmv_robotics.law.npgmv import NPGMV


def random_system(rng, n=4, m=2, p=2, delay=2, proper=True):
    A = rng.normal(size=(n, n))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    B = rng.normal(size=(n, m))
    C = rng.normal(size=(p, n))
    E = rng.normal(size=(p, m)) if proper else None
    return LinearSubsystem(A, B, C, E=E, delay=delay)


def simulate_outputs(sys, x_t, past_u0, U0, lead):
    """y(t+k+lead+j), j = 0..N, by stepping eqs. (2)-(3) forward from x(t) (no V_N, no predictor)."""
    k = sys.delay
    inputs = list(past_u0) + list(U0)  # u0(t-k) ... u0(t+N)
    x = x_t.copy()
    ys = []
    n_out = len(U0)
    for s in range(k + lead + n_out):
        # u0(t+s-k) drives x(t+s+1) and y(t+s); past the horizon only E u0 could need it, and a
        # model that predicts with a lead has E = 0
        u_delayed = inputs[s] if s < len(inputs) else np.zeros_like(inputs[0])
        if s >= k + lead:
            ys.append(sys.C @ x + sys.E @ u_delayed)
        x = sys.A @ x + sys.B @ u_delayed
    return np.array(ys)


def least_squares_gpc(sys, x_t, past_u0, R, lam, N, lead):
    """Minimise cost (14) over U0 by least squares on the simulated residual (affine in U0)."""
    m = sys.n_inputs

    def residual(u_flat):
        U0 = u_flat.reshape(N + 1, m)
        e = (R - simulate_outputs(sys, x_t, past_u0, U0, lead)).ravel()
        return np.concatenate([e, lam * u_flat])

    r0 = residual(np.zeros((N + 1) * m))
    J = np.column_stack([residual(ei) - r0 for ei in np.eye((N + 1) * m)])
    return np.linalg.lstsq(J, -r0, rcond=None)[0].reshape(N + 1, m)


@pytest.mark.parametrize("proper", [True, False])
def test_gpc_equals_least_squares_of_cost_14(proper):
    rng = np.random.default_rng(1)
    sys = random_system(rng, delay=2, proper=proper)
    N, lam = 6, 0.3
    ctrl = NPGMV(sys, horizon=N, lam=lam)
    assert ctrl.lead == (0 if proper else 1)
    x_t = rng.normal(size=sys.n_states)
    past = rng.normal(size=(sys.delay, sys.n_inputs))
    R = rng.normal(size=(N + 1, sys.n_outputs))
    U = ctrl.future_controls(x_t, R, past)
    U_ls = least_squares_gpc(sys, x_t, past, R, lam, N, ctrl.lead)
    assert U.shape == (N + 1, sys.n_inputs)
    np.testing.assert_allclose(U, U_ls, rtol=1e-8, atol=1e-10)


def test_strictly_proper_model_has_no_zero_leading_block_row():
    arm = augment_weighting(
        double_integrator(2, 0.002), pd_weighting(2000 * np.eye(2), 100 * np.eye(2), 0.002)
    )
    ctrl = NPGMV(arm, horizon=5, Fc=-np.eye(2))
    assert ctrl.lead == 1 and ctrl.preview_offset == 1
    assert np.abs(np.diag(ctrl.V_N[:2, :2])).min() > 0.0  # first block E' = C_p B non-zero
    assert np.linalg.matrix_rank(ctrl.V_N[:2]) == 2


class RandomAffineInput:
    """A stand-in W_1k: u0 = G(x) u + w(x), depending on the state like an arm's H(q)^-1."""

    def __init__(self, rng, m):
        self.G0 = np.eye(m) + 0.3 * rng.normal(size=(m, m))
        self.w0 = rng.normal(size=m)

    def affine_at(self, x):
        return self.G0 * (1 + 0.1 * np.tanh(x[0])), self.w0 * np.cos(x[1])


@pytest.mark.parametrize("N", [0, 1, 5, 12])
def test_condition_40_holds_to_round_off(N):
    rng = np.random.default_rng(N)
    sys = random_system(rng, n=5, m=3, p=3, delay=3, proper=False)
    ctrl = NPGMV(
        sys,
        horizon=N,
        lam=0.2,
        Fc=-0.5 * np.eye(3) + 0.05 * rng.normal(size=(3, 3)),
        plant_input=RandomAffineInput(rng, 3),
    )
    x = rng.normal(size=5)
    past = rng.normal(size=(3, 3))
    R = rng.normal(size=(N + 1, 3))
    U = ctrl.future_controls(x, R, past)
    res = ctrl.condition_residual(U, x, R, past)
    scale = np.abs(ctrl.P_CN @ R.ravel()).max()
    assert np.abs(res).max() < 1e-10 * scale
    # and a perturbed U does not satisfy it (the check can fail)
    assert np.abs(ctrl.condition_residual(U + 1e-3, x, R, past)).max() > 1e-6 * scale


def test_nonlinear_control_weighting_is_solved_by_newton():
    rng = np.random.default_rng(7)
    sys = random_system(rng, n=4, m=2, p=2, delay=1)

    def Fc(u):  # a saturating-style weighting, odd and monotone
        return -(u + 0.5 * np.tanh(u) * u**2)

    ctrl = NPGMV(sys, horizon=4, lam=0.1, Fc=Fc, plant_input=RandomAffineInput(rng, 2))
    x, past, R = rng.normal(size=4), rng.normal(size=(1, 2)), 3 * rng.normal(size=(5, 2))
    U = ctrl.future_controls(x, R, past)
    assert np.abs(ctrl.condition_residual(U, x, R, past)).max() < 1e-9 * np.abs(R).max()


def test_ngmv_at_horizon_zero_sets_the_weighted_error_plus_control_cost_to_zero():
    """N = 0, diagonal E' > 0: Y = E', P_CN = I, so r_p(t+k+1) - y^_p(t+k+1|t) + F_ck u(t) = 0,
    with y^_p from one step of the model (independent of V_N)."""
    ts = 0.002
    arm = augment_weighting(
        double_integrator(2, ts, delay=0), pd_weighting(2000 * np.eye(2), 100 * np.eye(2), ts)
    )
    rng = np.random.default_rng(3)
    plant = RandomAffineInput(rng, 2)
    ctrl = NPGMV(arm, horizon=0, Fc=-np.eye(2), plant_input=plant)
    np.testing.assert_allclose(ctrl.P_CN, np.eye(2), atol=1e-12)
    x = rng.normal(size=arm.n_states)
    r = rng.normal(size=(1, 2))
    u = ctrl.future_controls(x, r)[0]
    G, w = plant.affine_at(x)
    x_next = arm.A @ x + arm.B @ (G @ u + w)
    y_next = arm.C @ x_next
    np.testing.assert_allclose(r[0] - y_next - u, 0.0, atol=1e-9)


def test_upper_triangular_factor_keeps_predictive_action():
    ts = 0.002
    arm = augment_weighting(double_integrator(1, ts), pd_weighting([[2000.0]], [[100.0]], ts))
    c0 = NPGMV(arm, horizon=0, Fc=-np.eye(1))
    c10 = NPGMV(arm, horizon=10, Fc=-np.eye(1))
    assert np.allclose(c10.Y, np.triu(c10.Y))
    np.testing.assert_allclose(c10.Y.T @ c10.Y, c10.V_N.T @ c10.V_N + c10.Lambda2, rtol=1e-10)
    x = np.zeros(arm.n_states)
    ramp = np.linspace(0.1, 1.1, 11).reshape(-1, 1)  # reference moving away
    u0 = c0.future_controls(x, ramp[:1])[0, 0]
    u10 = c10.future_controls(x, ramp)[0, 0]
    assert abs(u10 - u0) > 0.05 * abs(u0)  # the future reference changes the current control


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_bad_horizon_is_refused(bad):
    sys = random_system(np.random.default_rng(0))
    with pytest.raises(BadArgument, match="^horizon: must be an integer >= 0"):
        NPGMV(sys, horizon=bad)


def test_singular_weights_are_refused():
    A = np.eye(2)
    sys = LinearSubsystem(A, np.zeros((2, 1)), np.eye(2)[:1], delay=0)
    with pytest.raises(BadArgument, match="^linear: the input u0 never reaches"):
        NPGMV(sys, horizon=3)
    # input reaches only after relative degree 1, but lam = 0 and p < m: V^T V singular
    sys2 = LinearSubsystem(np.eye(2), np.eye(2), np.ones((1, 2)), E=np.ones((1, 2)))
    with pytest.raises(BadArgument, match="^horizon: .*singular"):
        NPGMV(sys2, horizon=2, lam=0.0)


class RandomInertiaInput:
    """A stand-in arm input: tau = H(x) u0 + n(x), H symmetric positive definite."""

    def __init__(self, rng, m):
        A = rng.normal(size=(m, m))
        self.H0 = A @ A.T + m * np.eye(m)
        self.n0 = rng.normal(size=m)

    def inverse_affine_at(self, x):
        return self.H0 * (1 + 0.2 * np.tanh(x[0])), self.n0 * np.cos(x[1])

    def affine_at(self, x):
        H, n = self.inverse_affine_at(x)
        G = np.linalg.inv(H)
        return G, -G @ n


@pytest.mark.parametrize("N, delay", [(0, 0), (3, 2), (10, 0), (20, 5)])
def test_structured_control_equals_the_block_back_substitution(N, delay):
    """The Sylvester/eigen solve of `control` against the general block back-substitution."""
    rng = np.random.default_rng(N + 10 * delay)
    m, ts = 4, 0.002
    arm = augment_weighting(
        double_integrator(m, ts, delay=delay), pd_weighting(2000 * np.eye(m), 100 * np.eye(m), ts)
    )
    offset = rng.normal(size=m)
    ctrl = NPGMV(
        arm,
        horizon=N,
        lam=0.05,
        Fc=-np.diag(rng.uniform(0.2, 2.0, m)),
        plant_input=RandomInertiaInput(rng, m),
        control_offset=lambda x: offset * x[2],
    )
    assert ctrl.is_structured
    x = rng.normal(size=arm.n_states)
    R, past = 50 * rng.normal(size=(N + 1, m)), rng.normal(size=(delay, m))
    U = ctrl.future_controls(x, R, past)
    assert np.abs(ctrl.condition_residual(U, x, R, past)).max() < 1e-9 * np.abs(R).max() * 50
    np.testing.assert_allclose(
        ctrl.control(x, R, past), U[0], rtol=1e-10, atol=1e-10 * np.abs(U[0]).max()
    )


def test_unstructured_designs_fall_back_to_the_general_solve():
    rng = np.random.default_rng(5)
    m, ts = 2, 0.002
    arm = augment_weighting(
        double_integrator(m, ts), pd_weighting(np.diag([2000.0, 500.0]), 100 * np.eye(m), ts)
    )
    ctrl = NPGMV(arm, horizon=4, Fc=-np.eye(m), plant_input=RandomInertiaInput(rng, m))
    assert not ctrl.is_structured  # different gains per joint: Y is not Y_s (x) I
    x, R = rng.normal(size=arm.n_states), rng.normal(size=(5, m))
    np.testing.assert_allclose(ctrl.control(x, R), ctrl.future_controls(x, R)[0])


class DampedInertiaInput(RandomInertiaInput):
    """An arm-like input with viscous damping on the velocity that integrates u0: over the
    horizon u(t+j) = H u0(t+j) + n + K (u0(t) + ... + u0(t+j-1)), K = B_v Ts."""

    def __init__(self, rng, m, ts, damping):
        super().__init__(rng, m)
        self.input_coupling = ts * np.diag(damping)


@pytest.mark.parametrize("N, delay, antiwindup", [(3, 0, False), (10, 2, False), (6, 0, True)])
def test_input_coupling_satisfies_condition_40_to_round_off(N, delay, antiwindup):
    """W_1k,N along the horizon (`input_coupling`): the dense solve satisfies condition (40)
    evaluated literally (forward substitution u -> u0, no matrix M), also with the
    saturation-aware weighting; a perturbed U does not."""
    rng = np.random.default_rng(N + delay)
    m, ts = 3, 0.002
    arm = augment_weighting(
        double_integrator(m, ts, delay=delay), pd_weighting(2000 * np.eye(m), 100 * np.eye(m), ts)
    )
    plant = DampedInertiaInput(rng, m, ts, damping=rng.uniform(0.0, 3000.0, m))
    saturation = (np.full(m, 40.0), 5.0) if antiwindup else None
    ctrl = NPGMV(
        arm,
        horizon=N,
        lam=0.05,
        Fc=-np.diag(rng.uniform(0.2, 2.0, m)),
        plant_input=plant,
        control_offset=lambda x: 0.1 * x[:m],
        saturation=saturation,
    )
    assert ctrl.input_coupling is not None and not ctrl.is_structured
    x = rng.normal(size=arm.n_states)
    R, past = 50 * rng.normal(size=(N + 1, m)), rng.normal(size=(delay, m))
    U = ctrl.future_controls(x, R, past)
    if antiwindup:
        assert np.abs(U).max() > 40.0  # the limit is active somewhere
    scale = np.abs(ctrl.P_CN @ R.ravel()).max()
    assert np.abs(ctrl.condition_residual(U, x, R, past)).max() < 1e-9 * scale
    assert np.abs(ctrl.condition_residual(U + 1e-3, x, R, past)).max() > 1e-7 * scale
    np.testing.assert_allclose(ctrl.control(x, R, past), U[0])


def test_zero_input_coupling_is_the_frozen_law():
    rng = np.random.default_rng(11)
    m, ts, N = 2, 0.002, 5
    arm = augment_weighting(
        double_integrator(m, ts), pd_weighting(2000 * np.eye(m), 100 * np.eye(m), ts)
    )
    coupled = DampedInertiaInput(np.random.default_rng(1), m, ts, damping=np.zeros(m))
    frozen = RandomInertiaInput(np.random.default_rng(1), m)
    a = NPGMV(arm, horizon=N, lam=0.1, Fc=-np.eye(m), plant_input=coupled)
    b = NPGMV(arm, horizon=N, lam=0.1, Fc=-np.eye(m), plant_input=frozen)
    x, R = rng.normal(size=arm.n_states), rng.normal(size=(N + 1, m))
    np.testing.assert_allclose(a.control(x, R), b.control(x, R), rtol=1e-10)


@pytest.mark.parametrize("N", [100, 150])
def test_long_horizons_keep_the_structured_solve(N):
    """The Kronecker structure is built from the single-channel problem, not detected in a
    factor with round-off: at N = 100 and beyond (where detection used to fail and the step
    silently took the per-block path) the structured solve is used and equals the block
    back-substitution."""
    rng = np.random.default_rng(N)
    m, ts = 7, 0.002
    arm = augment_weighting(
        double_integrator(m, ts), pd_weighting(2000 * np.eye(m), 100 * np.eye(m), ts)
    )
    ctrl = NPGMV(
        arm,
        horizon=N,
        Fc=-np.diag(rng.uniform(0.2, 2.0, m)),
        plant_input=RandomInertiaInput(rng, m),
    )
    assert ctrl.is_structured
    np.testing.assert_array_equal(ctrl.Y, np.kron(ctrl.Y[::m, ::m], np.eye(m)))
    x, R = rng.normal(size=arm.n_states), rng.normal(size=(N + 1, m))
    U = ctrl.future_controls(x, R)
    np.testing.assert_allclose(ctrl.control(x, R), U[0], rtol=1e-9, atol=1e-9 * np.abs(U).max())
