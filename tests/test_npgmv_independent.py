"""The core NPGMV law against a second implementation written from the paper alone.

1. Cost.  Theorem 4.1 minimises J_p = E{Phi0^T Phi0 | t} (41) with (42)

       Phi0 = P_CN (R - Y_t+k,N) + F_CN^0 U0 + F_Ck,N U,
       P_CN = Y^-T V_N^T,  F_CN^0 = -Y^-T Lambda_N^2,  Y^T Y = V_N^T V_N + Lambda_N^2 (20).

   Splitting Y = Y^ + Y~ (11)-(12), the part that depends on the controls is the predicted
   signal (31)

       Phi0^(U) = P_CN (R - Y^(U0)) + F_CN^0 U0 + F_Ck,N U,    U0 = W_1k,N(U),

   and J_p = ||Phi0^(U)||^2 + J~_1 (32). For U0 = G U + w (G, w frozen) Phi0^ is affine in U
   with a square Jacobian (N+1)m x (N+1)m, so the minimiser of ||Phi0^||^2 is its zero: that is
   condition (33), and (35)/(40) once Y^ = C_N A_N x^(t+k|t) + V_N U0 is substituted.
   This is not the first-order condition of ||R - Y^||^2 + ||Lambda U0||^2 + ||F U||^2: expanding
   ||Phi0^||^2 gives cross terms 2 (F U)^T (Y^-T V_N^T (R - Y^) - Y^-T Lambda^2 U0), so the
   factor Y matters when F_ck != 0 (the upper-triangular Y = L^T, L the Cholesky factor, is the
   one the package documents; with the lower factor and Lambda = 0, Y = V_N and the law
   collapses to N = 0).

   Here Y^ is built by stepping the linear subsystem (2)-(3) from x^(t|t) through the last k
   inputs (the predictor (9)) and then through U0, taking the outputs from t+k+d on (d the
   relative degree, `NPGMV.lead`); V_N is the Jacobian of that simulation; Y is the Cholesky
   factor of our own V_N^T V_N + Lambda^2; ||Phi0^||^2 is minimised by dense least squares.
   No matrix of NPGMV (V_N, CNAN, Y, P_CN, F_CN0, C_phi) nor its predictor is used.

2. Freeze point. W_1k is frozen at x^(t+k|t) = A^k x^(t|t) + T_0 B u0 (eq. 9), the state at
   which u(t) acts, in `future_controls`, in the structured `control`, and in the arm
   controller; recorded states and the returned controls are checked against x^(t+k|t), and
   shown to differ from what x^(t|t) would give.
"""

import numpy as np
import pinocchio as pin
import pytest

from npgmv_robotics.law.linear import (
    LinearSubsystem,
    augment_weighting,
    double_integrator,
    pd_weighting,
)
from npgmv_robotics.law.npgmv import NPGMV
from npgmv_robotics.loop.interfaces import Preview
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller


# --------------------------------------------------------------------------- the second law
def my_random_system(rng, lead, delay, n=5, m=2, p=2, max_cond=1e4):
    """A random stable system of relative degree `lead` (0: E != 0; 1: E = 0, C B != 0;
    2: E = 0, C B = 0). Draws are rejected until the stacked prediction V_9 (our own, by
    simulation) has condition number <= max_cond: a random system often has transmission zeros
    outside the unit circle, which make V_N exponentially ill-conditioned in N."""
    while True:
        A = rng.normal(size=(n, n))
        A *= 0.9 / max(abs(np.linalg.eigvals(A)))
        B = rng.normal(size=(n, m))
        C = rng.normal(size=(p, n))
        if lead == 2:  # project C onto the complement of range(B): C B = 0
            C = C @ (np.eye(n) - B @ np.linalg.pinv(B))
        E = rng.normal(size=(p, m)) if lead == 0 else None
        sys = LinearSubsystem(A, B, C, E=E, delay=delay)
        V = np.column_stack(
            [
                my_stacked_prediction(
                    sys, np.zeros(n), np.zeros((delay, m)), e.reshape(10, m), lead
                )
                for e in np.eye(10 * m)
            ]
        )
        if np.linalg.cond(V) <= max_cond:
            return sys


def my_relative_degree(sys):
    if np.any(sys.E):
        return 0
    AiB = sys.B
    for d in range(1, sys.n_states + 1):
        if np.abs(sys.C @ AiB).max() > 1e-10 * np.abs(sys.C).max() * np.abs(sys.B).max():
            return d
        AiB = sys.A @ AiB
    raise AssertionError("no relative degree")


def my_predicted_state(A, B, x_hat, past_u0):
    """x^(t+k|t) = A^k x^(t|t) + sum_{i=1..k} A^(i-1) B u0(t-i) (eqs. 9-10); past oldest first."""
    k = len(past_u0)
    Ak = np.eye(A.shape[0])
    for _ in range(k):
        Ak = Ak @ A
    x = Ak @ x_hat
    for i in range(1, k + 1):  # u0(t-i) is past_u0[k - i]
        Ai1 = np.eye(A.shape[0])
        for _ in range(i - 1):
            Ai1 = Ai1 @ A
        x = x + Ai1 @ B @ past_u0[k - i]
    return x


def my_stacked_prediction(sys, x_hat, past_u0, U0, lead):
    """[y^(t+k+d|t); ...; y^(t+k+d+N|t)] by stepping eqs. (2)-(3): first through the k known
    past inputs (x(t) -> x(t+k), the predictor), then through u0(t), ..., u0(t+N). With d > 0
    (E = 0) inputs past u0(t+N) would enter only through C A^j B with j < d - 1, which are zero."""
    x = np.array(x_hat, float)
    for u in past_u0:
        x = sys.A @ x + sys.B @ u
    N1, m = U0.shape
    ys = []
    for s in range(lead + N1):
        u = U0[s] if s < N1 else np.zeros(m)
        if s >= lead:
            ys.append(sys.C @ x + sys.E @ u)
        x = sys.A @ x + sys.B @ u
    return np.concatenate(ys)


def independent_npgmv(sys, lead, N, lam, F, G, w, x_hat, past_u0, R, u_bar=None, plain_cost=False):
    """U (N+1, m) minimising ||Phi0^(U)||^2 (eqs. 31-32) with Phi0^ = P_CN (R - Y^) +
    F_CN^0 U0 + F (U - u_bar), U0 = G U + w, by dense least squares.

    plain_cost=True minimises ||R - Y^||^2 + ||Lambda U0||^2 + ||F (U - u_bar)||^2 instead
    (the cost the NPGMV law does NOT minimise when F != 0)."""
    m = sys.n_inputs
    N1 = N + 1
    u_bar = np.zeros(m) if u_bar is None else u_bar
    R = np.asarray(R, float).ravel()

    def Yhat(U0flat):
        return my_stacked_prediction(sys, x_hat, past_u0, U0flat.reshape(N1, m), lead)

    y0 = Yhat(np.zeros(N1 * m))
    V = np.column_stack([Yhat(e) - y0 for e in np.eye(N1 * m)])  # our own V_N
    Lam2 = lam**2 * np.eye(N1 * m)
    Y = np.linalg.cholesky(V.T @ V + Lam2).T  # eq. (20), upper-triangular factor
    P = np.linalg.solve(Y.T, V.T)  # P_CN = Y^-T V_N^T
    F0 = -np.linalg.solve(Y.T, Lam2)  # F_CN^0 = -Y^-T Lambda^2

    def residual(Uflat):
        U = Uflat.reshape(N1, m)
        U0 = (U @ G.T + w).ravel()
        FU = ((U - u_bar) @ F.T).ravel()
        if plain_cost:
            return np.concatenate([R - Yhat(U0), lam * U0, FU])
        return P @ (R - Yhat(U0)) + F0 @ U0 + FU

    r0 = residual(np.zeros(N1 * m))
    J = np.column_stack([residual(e) - r0 for e in np.eye(N1 * m)])
    U, *_ = np.linalg.lstsq(J, -r0, rcond=None)
    if not plain_cost:  # the square system has an exact zero: Phi0^ = 0, condition (33)
        assert np.linalg.norm(J @ U + r0) < 1e-9 * np.linalg.norm(r0)
    return U.reshape(N1, m)


def rel(a, b):
    return np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b)


class ConstantAffineInput:
    def __init__(self, G, w):
        self.G, self.w = G, w

    def affine_at(self, x):
        return self.G, self.w


# ------------------------------------------------------------------------ 1. the cost (41)
@pytest.mark.parametrize("lam", [0.0, 0.3])
@pytest.mark.parametrize("N", [1, 4, 9])
@pytest.mark.parametrize("delay", [0, 2])
@pytest.mark.parametrize("lead", [0, 1, 2])
def test_future_controls_minimise_the_npgmv_cost(lead, delay, N, lam):
    rng = np.random.default_rng(100 * lead + 10 * delay + N + int(10 * lam))
    sys = my_random_system(rng, lead, delay)
    m, p = sys.n_inputs, sys.n_outputs
    G = np.eye(m) + 0.3 * rng.normal(size=(m, m))
    w = rng.normal(size=m)
    F = -0.7 * np.eye(m) + 0.2 * rng.normal(size=(m, m))  # a full, non-symmetric F_ck
    ctrl = NPGMV(sys, horizon=N, lam=lam, Fc=F, plant_input=ConstantAffineInput(G, w))
    d = my_relative_degree(sys)
    assert ctrl.lead == d == lead and ctrl.preview_offset == delay + d
    x_hat = rng.normal(size=sys.n_states)
    past = rng.normal(size=(delay, m))
    R = rng.normal(size=(N + 1, p))

    U = ctrl.future_controls(x_hat, R, past)
    U_ind = independent_npgmv(sys, ctrl.lead, N, lam, F, G, w, x_hat, past, R)
    assert rel(U, U_ind) < 1e-8
    np.testing.assert_allclose(U, U_ind, rtol=1e-8, atol=1e-9 * np.abs(U_ind).max())

    # the law is the paper's cost, not the plain sum of squares with F: they differ by > 1e-3
    U_plain = independent_npgmv(sys, ctrl.lead, N, lam, F, G, w, x_hat, past, R, plain_cost=True)
    assert rel(U_plain, U_ind) > 1e-3

    # it is predictive: u(t) moves with the future references and is not the N = 0 law
    u_ngmv = independent_npgmv(sys, ctrl.lead, 0, lam, F, G, w, x_hat, past, R[:1])[0]
    assert rel(U_ind[0], u_ngmv) > 1e-3
    R2 = R.copy()
    R2[1:] += 5 * rng.normal(size=(N, p))
    u2 = independent_npgmv(sys, ctrl.lead, N, lam, F, G, w, x_hat, past, R2)[0]
    assert rel(u2, U_ind[0]) > 1e-3
    np.testing.assert_allclose(
        ctrl.future_controls(x_hat, R2, past)[0], u2, rtol=1e-8, atol=1e-9 * np.abs(u2).max()
    )


def test_gpc_limit_of_the_independent_law():
    """With F = 0 and G = I, w = 0 the independent cost is GPC (19): a check of the second
    implementation itself against the normal equations of cost (14)."""
    rng = np.random.default_rng(3)
    sys = my_random_system(rng, lead=1, delay=2)
    N, lam, m = 5, 0.3, sys.n_inputs
    x_hat, past = rng.normal(size=sys.n_states), rng.normal(size=(2, m))
    R = rng.normal(size=(N + 1, sys.n_outputs))
    U_ind = independent_npgmv(
        sys, 1, N, lam, np.zeros((m, m)), np.eye(m), np.zeros(m), x_hat, past, R
    )
    U_plain = independent_npgmv(
        sys, 1, N, lam, np.zeros((m, m)), np.eye(m), np.zeros(m), x_hat, past, R, plain_cost=True
    )
    assert rel(U_ind, U_plain) < 1e-9


# ------------------------------------------------------------------ 2. the freeze point
class RecordingAffineInput:
    """u0 = G(x) u + w(x), depending strongly on the state; records every x it is asked at."""

    def __init__(self, rng, m, n):
        self.G0 = np.eye(m) + 0.3 * rng.normal(size=(m, m))
        self.w0 = 3 * rng.normal(size=m)
        self.a, self.b = rng.normal(size=n), rng.normal(size=n)
        self.seen = []

    def affine_at(self, x):
        self.seen.append(np.array(x, float))
        return self.G0 * (1 + 0.6 * np.tanh(self.a @ x)), self.w0 * np.cos(self.b @ x)


class RecordingInertiaInput:
    """tau = H(x) u0 + n(x), H symmetric positive definite, strongly state dependent."""

    def __init__(self, rng, m, n, scale=1.0):
        M = rng.normal(size=(m, m))
        self.H0 = M @ M.T + m * np.eye(m)
        self.v = rng.normal(size=m)
        self.n0 = 5 * rng.normal(size=m)
        self.a, self.b = scale * rng.normal(size=n), scale * rng.normal(size=n)
        self.seen = []

    def inverse_affine_at(self, x):
        self.seen.append(np.array(x, float))
        H = self.H0 * np.exp(0.7 * np.tanh(self.a @ x)) + (1 + np.sin(self.b @ x)) * np.outer(
            self.v, self.v
        )
        return H, self.n0 * np.cos(self.b @ x)

    def affine_at(self, x):
        H, n = self.inverse_affine_at(x)
        G = np.linalg.inv(H)
        return G, -G @ n


def _check_recorded(seen, x_pred, x_hat):
    assert seen, "the plant input was never evaluated"
    for x in seen:
        np.testing.assert_allclose(x, x_pred, rtol=1e-12, atol=1e-12 * np.abs(x_pred).max())
    assert np.linalg.norm(x_pred - x_hat) > 1e-2 * np.linalg.norm(x_hat)


@pytest.mark.parametrize("delay", [1, 3])
def test_future_controls_freeze_w1k_at_the_predicted_state(delay):
    rng = np.random.default_rng(40 + delay)
    N = 4
    sys = my_random_system(rng, lead=1, delay=delay)
    m, p = sys.n_inputs, sys.n_outputs
    plant = RecordingAffineInput(rng, m, sys.n_states)
    F = -0.8 * np.eye(m) + 0.1 * rng.normal(size=(m, m))
    ctrl = NPGMV(sys, horizon=N, lam=0.1, Fc=F, plant_input=plant)
    x_hat = rng.normal(size=sys.n_states)
    past = 2 * rng.normal(size=(delay, m))
    R = rng.normal(size=(N + 1, p))
    x_pred = my_predicted_state(sys.A, sys.B, x_hat, past)

    U = ctrl.future_controls(x_hat, R, past)
    _check_recorded(plant.seen, x_pred, x_hat)

    # behaviour: the controls are the dense solve with (G, w) at x^(t+k|t), not at x^(t|t)
    plant.seen.clear()
    U_pred = independent_npgmv(sys, 1, N, 0.1, F, *plant.affine_at(x_pred), x_hat, past, R)
    U_now = independent_npgmv(sys, 1, N, 0.1, F, *plant.affine_at(x_hat), x_hat, past, R)
    assert rel(U, U_pred) < 1e-8
    assert rel(U[0], U_now[0]) > 1e-3


@pytest.mark.parametrize("delay", [1, 2])
def test_structured_control_freezes_w1k_at_the_predicted_state(delay):
    rng = np.random.default_rng(50 + delay)
    m, ts, N = 3, 0.05, 6
    arm = augment_weighting(
        double_integrator(m, ts, delay=delay), pd_weighting(20 * np.eye(m), 2 * np.eye(m), ts)
    )
    plant = RecordingInertiaInput(rng, m, arm.n_states)
    Fc = -np.diag(rng.uniform(0.3, 2.0, m))
    offset_seen = []
    c_off = rng.normal(size=m)

    def control_offset(x):
        offset_seen.append(np.array(x, float))
        return c_off * np.sin(x[:m])

    ctrl = NPGMV(arm, horizon=N, lam=0.05, Fc=Fc, plant_input=plant, control_offset=control_offset)
    assert ctrl.is_structured
    x_hat = rng.normal(size=arm.n_states)
    past = 5 * rng.normal(size=(delay, m))
    R = 5 * rng.normal(size=(N + 1, m))
    x_pred = my_predicted_state(arm.A, arm.B, x_hat, past)

    u = ctrl.control(x_hat, R, past)
    _check_recorded(plant.seen, x_pred, x_hat)
    _check_recorded(offset_seen, x_pred, x_hat)

    plant.seen.clear()
    G_p, w_p = plant.affine_at(x_pred)
    G_h, w_h = plant.affine_at(x_hat)
    lead = my_relative_degree(arm)
    assert lead == ctrl.lead == 1
    u_pred = independent_npgmv(
        arm, lead, N, 0.05, Fc, G_p, w_p, x_hat, past, R, u_bar=c_off * np.sin(x_pred[:m])
    )[0]
    u_now = independent_npgmv(
        arm, lead, N, 0.05, Fc, G_h, w_h, x_hat, past, R, u_bar=c_off * np.sin(x_pred[:m])
    )[0]
    assert rel(u, u_pred) < 1e-8
    assert rel(u, u_now) > 1e-3


def test_arm_controller_evaluates_its_plant_input_at_the_predicted_state(monkeypatch):
    config = load_config("paper-two-link", ["controller.delay=2", "plant.delay=2"])
    setup = Setup.from_config(config)
    ctrl = build_controller(config, setup.robot)
    # the step operation by operation, whose filter and law calls are recorded here; the fused
    # step is the same law to round-off (tests/test_fused.py)
    ctrl.fused = None
    law, k, n = ctrl.law, ctrl.delay, ctrl.n
    assert k == 2 and law.is_structured and law.plant_input.damping is None
    lin = ctrl.linear
    seen_x, seen_offset, calls, filtered = [], [], [], []
    plant_input = law.plant_input
    orig_inverse, orig_affine = plant_input.inverse_affine_at, plant_input.affine_at
    orig_update, orig_control, orig_offset = ctrl.filter.update, law.control, law.control_offset

    def inverse_affine_at(x):
        seen_x.append(np.array(x, float))
        return orig_inverse(x)

    def affine_at(x):
        seen_x.append(np.array(x, float))
        return orig_affine(x)

    def update(y, u):
        out = orig_update(y, u)
        filtered.append(out.copy())
        return out

    def control(x_hat, references, past_u0=None):
        calls.append(
            (len(seen_x), len(seen_offset), np.array(references, float), np.array(past_u0, float))
        )
        return orig_control(x_hat, references, past_u0)

    def offset(x):
        seen_offset.append(np.array(x, float))
        return orig_offset(x)

    monkeypatch.setattr(plant_input, "inverse_affine_at", inverse_affine_at)
    monkeypatch.setattr(plant_input, "affine_at", affine_at)
    monkeypatch.setattr(ctrl.filter, "update", update)
    monkeypatch.setattr(law, "control", control)
    monkeypatch.setattr(law, "control_offset", offset)

    # the closed loop over the first 120 samples (the arm accelerates), actuation delay 2
    ref, plant, ts = setup.reference, setup.plant, ctrl.ts
    plant.reset(np.array(ref.q[0]), np.zeros(n))
    ctrl.reset()
    pending = [np.zeros(n)] * setup.loop.actuation_delay
    u0_history, taus = [], []
    for i in range(120):
        _, v_d, a_d = ref.sample(i)
        tau = ctrl.step(
            plant.measure(), Preview(i, i * ts, ref.window(i, ctrl.preview_samples), v_d, a_d)
        )
        taus.append(tau)
        u0_history.append(law.last_U0[0].copy())
        pending.append(tau)
        plant.apply(pending.pop(0), ts)

    checked, worst_match, worst_gap, gaps_tau = 0, 0.0, np.inf, []
    for i in range(60, 120, 10):  # moving, and the delay line is full
        start_x, start_off, R, past = calls[i]
        stop_x = calls[i + 1][0] if i + 1 < len(calls) else len(seen_x)
        expected_past = np.array(u0_history[i - k : i])
        np.testing.assert_allclose(past, expected_past, rtol=0, atol=0)
        x_hat = filtered[i]
        x_pred = my_predicted_state(lin.A, lin.B, x_hat, expected_past)
        xs = seen_x[start_x:stop_x] + seen_offset[start_off : start_off + 1]
        assert len(xs) >= 2  # W_1k once, the gravity offset once
        for x in xs:
            worst_match = max(worst_match, np.abs(x - x_pred).max() / np.abs(x_pred).max())
        gap = np.abs(x_pred - x_hat).max() / np.abs(x_pred).max()
        worst_gap = min(worst_gap, gap)

        # behaviour: tau is the dense solve of the paper's cost with W_1k at x^(t+k|t)
        H, nb = orig_inverse(x_pred)
        G = np.linalg.inv(H)
        q_pred = setup.robot.configuration(x_pred[:n])
        g = pin.computeGeneralizedGravity(setup.robot.model, setup.robot.data, q_pred)
        u_ind = independent_npgmv(
            lin,
            my_relative_degree(lin),
            ctrl.horizon,
            0.0,
            law.Fc,
            G,
            -G @ nb,
            x_hat,
            expected_past,
            R,
            u_bar=g,
        )[0]
        assert rel(taus[i], u_ind) < 1e-8
        # ... and not the one with W_1k (H, n) at x^(t|t) (the gravity offset, zero for this
        # horizontal arm, left at x^(t+k|t))
        H_h, n_h = orig_inverse(x_hat)
        G_h = np.linalg.inv(H_h)
        u_now = independent_npgmv(
            lin,
            my_relative_degree(lin),
            ctrl.horizon,
            0.0,
            law.Fc,
            G_h,
            -G_h @ n_h,
            x_hat,
            expected_past,
            R,
            u_bar=g,
        )[0]
        gaps_tau.append(rel(taus[i], u_now))
        checked += 1
    assert checked == 6
    assert worst_match < 1e-12
    assert worst_gap > 1e-3  # x^(t+k|t) is distinguishable from x^(t|t)
    assert min(gaps_tau) > 1e-5 and max(gaps_tau) > 1e-3  # 1e3 to 1e6 times the match
