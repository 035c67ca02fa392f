"""NPGMV on a Pinocchio arm: measured q -> Kalman filter -> k-step predictor -> NPGMV -> tau.

The linear subsystem is one ZOH double integrator per joint (u0 = q_ddot) with k samples of
transport delay, the PD weighting P_c = K_P + K_D (1 - z^-1)/Ts augmented into the state
(eq. 5); the nonlinear subsystem W_1k is the arm's forward dynamics seen as a map tau -> q_ddot
(eq. 47); the control weighting is F_ck(u) = -rho S^-1 (u - g(q)), with S = I and rho = 1 in the
paper's example (where g = 0).
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Callable
from typing import cast

import numpy as np
import pinocchio as pin
import scipy.linalg
import scipy.linalg.blas

from npgmv_robotics.arm.plant_input import LinearisedInput, ManipulatorInput
from npgmv_robotics.errors import ConfigError, RunStopped
from npgmv_robotics.law.channels import single_channel, single_channel_weighting, uniform
from npgmv_robotics.law.compiled import CompiledStructuredStep
from npgmv_robotics.law.compiled import available as compiled_kernel_available
from npgmv_robotics.law.estimation import SteadyStateKalmanFilter
from npgmv_robotics.law.fused import FusedLinearStep
from npgmv_robotics.law.linear import (
    LinearSubsystem,
    Weighting,
    as_gain,
    augment_weighting,
    double_integrator,
    pd_weighting,
)
from npgmv_robotics.law.npgmv import NPGMV
from npgmv_robotics.loop.interfaces import LinearController, Preview


def arm_linear_model(
    n_joints: int,
    ts: float,
    Pc: Weighting,
    delay: int = 0,
    accel_noise_std: float = 1.0,
    disturbance_std: float = 0.0,
) -> LinearSubsystem:
    """The arm's weighted linear subsystem (eq. 5): state [q, q_dot, (d), w], w the state of P_c
    and d the input disturbance when disturbance_std > 0."""
    return augment_weighting(
        double_integrator(n_joints, ts, delay, accel_noise_std, disturbance_std), Pc
    )


class ArmNPGMVController:
    """The NPGMV controller (Theorem 4.1) for a fixed-base serial arm, with the controller
    interface `reset()` / `step(q_measured, preview) -> tau`.

    Everything linear lives in the tangent space: measurements and references are joint
    coordinates (`Robot.coordinates`, nv of them, continuous joints included) and W_1k maps them
    back to Pinocchio configurations.

    Pc: the error weighting in state-space form; None builds the PD weighting from Kp, Kd.
    torque_scale: S (diagonal, positive) in F_ck = -rho S^-1; None is I, the paper's choice.
    gravity_offset: weight tau - g(q) rather than tau (F_ck(u) = -rho S^-1 (u - g(q)) at the
        predicted state), so an arm in gravity holds its pose without a steady offset; it changes
        nothing where g = 0 (the paper's horizontal arm).
    disturbance_std: > 0 adds the input-disturbance model (integrated white noise on u0, rad/s^2
        per sample) that the Kalman filter estimates: offset-free tracking under model error. The
        weighting then leaves the torque that holds the arm against gravity and the estimated
        disturbance unpenalised.
    antiwindup_gain: kappa > 0 makes the weighting know the torque limit (needs tau_limit):
        F_ck(u) = -rho S^-1 ((u - g) + kappa (u - sat(u))), see `NPGMV(saturation=...)`.
    damping: B_v (nv,), the viscous joint damping W_1k includes (u0 = H^-1 (tau - C q_dot - g -
        B_v q_dot)); None (default) models none. The scenario passes the URDF's damping unless
        controller.model_friction = false.
    stability_check: "error" (default) refuses, "warn" warns about, "off" skips a design that
        fails Theorem 4.1's condition at the reference pose (see `check_stability`).
    fused: True (default) runs the linear part of the step as one product built offline
        (law/fused.py); False runs it operation by operation (the Kalman filter, the predictor,
        the weighting of the reference and the law's own prediction), the reference the fused
        step is tested against. Both are the same law.
    compiled: True (default) runs the step in the compiled kernel (law/compiled.py) for
        structured designs with mild or no damping modelled, where the kernel was built with
        the package: `compiled` is then the compiled step, None otherwise (set it to None to
        run the NumPy step). The same law either way (tests/test_compiled.py); `step_path` says
        which runs.
    """

    name = "npgmv"

    def __init__(
        self,
        robot,
        ts: float,
        Kp: np.ndarray,
        Kd: np.ndarray,
        horizon: int,
        rho: float = 1.0,
        lam: float = 0.0,
        delay: int = 0,
        meas_noise_std: float = 1e-5,
        accel_noise_std: float = 10.0,
        tau_limit: np.ndarray | None = None,
        Pc: Weighting | None = None,
        torque_scale: np.ndarray | None = None,
        gravity_offset: bool = True,
        disturbance_std: float = 0.0,
        stability_check: str = "error",
        antiwindup_gain: float = 0.0,
        damping: np.ndarray | None = None,
        fused: bool = True,
        compiled: bool = True,
    ) -> None:
        n = robot.nv
        Kp, Kd = as_gain(Kp, n, "Kp"), as_gain(Kd, n, "Kd")
        if not np.isfinite(rho) or rho <= 0:
            raise ConfigError("controller.rho", f"must be > 0 (F_ck = -rho I), got {rho!r}")
        self.robot, self.ts, self.n = robot, ts, n
        self.Pc = pd_weighting(Kp, Kd, ts) if Pc is None else Pc
        self._memoryless_weighting = not np.any(self.Pc.Aw)  # w(t+1) = Bw y(t), as the PD
        if self.Pc.Dw.shape != (n, n):
            raise ConfigError(
                "weighting.D",
                f"must be {n} x {n} (one weighted error per joint), got {self.Pc.Dw.shape}",
            )
        self.linear = arm_linear_model(n, ts, self.Pc, delay, accel_noise_std, disturbance_std)
        self._d_slice = slice(2 * n, 3 * n) if disturbance_std else None
        S = np.eye(n) if torque_scale is None else np.asarray(torque_scale, float)
        self.law = NPGMV(
            self.linear,
            horizon,
            lam=lam,
            Fc=-rho * np.diag(1.0 / np.diag(S)),
            plant_input=ManipulatorInput(robot, slice(0, n), slice(n, 2 * n), damping, ts, horizon),
            control_offset=self._gravity if gravity_offset else None,
            saturation=None
            if not antiwindup_gain or tau_limit is None
            else (np.where(np.isfinite(tau_limit), tau_limit, 1e300), antiwindup_gain),
        )
        self.horizon, self.delay, self.rho = horizon, delay, rho
        self.preview_samples = self.law.preview_offset + horizon
        # one joint's model repeated on every joint (the same gains and noise): the Riccati
        # equation and the fused product are then built for one joint (law/channels.py)
        per_joint = (
            n > 1
            and single_channel(self.linear, n) is not None
            and single_channel_weighting(self.Pc, n) is not None
            and uniform(meas_noise_std, n) is not None
        )
        self.filter = SteadyStateKalmanFilter(
            self.linear, meas_noise_std, channels=n if per_joint else 1
        )
        self.fused = FusedLinearStep(self.linear, self.filter, self.Pc, self.law) if fused else None
        if stability_check not in ("error", "warn", "off"):
            raise ConfigError(
                "controller.stability_check", f"must be error, warn or off, got {stability_check!r}"
            )
        self.stability_radius = (
            None
            if stability_check == "off"
            else self.check_stability(warn_only=stability_check == "warn")
        )
        self._last_upper_inverse: tuple[np.ndarray, np.ndarray] | None = None
        self._arm_solve = self._structured_arm_solve()
        self.tau_limit = None if tau_limit is None else np.asarray(tau_limit, float)
        self._inv_tau_limit = None if self.tau_limit is None else 1.0 / self.tau_limit
        self._compiled_kernel: CompiledStructuredStep | None = None
        self.compiled = self._compiled_arm_step() if compiled else None
        self.reset()

    def check_stability(self, warn_only: bool = False) -> float:
        """Theorem 4.1: (C_I0 (Y_1 + C_phi Phi B) W_1k - F_ck) must have a stable inverse. W_1k
        linearised at the reference pose, at rest, is H(q_ref)^-1 (its sampled-data form with
        damping, plant_input.py); returns the spectral radius of the
        inverse's poles and refuses (or warns about) a design where it is >= 1."""
        x_ref = np.zeros(self.linear.n_states)
        x_ref[: self.n] = self.robot.coordinates(self.robot.reference_pose())
        plant_input = cast(ManipulatorInput, self.law.plant_input)  # built in __init__
        W0, _ = plant_input.affine_at(x_ref)  # H(q_ref)^-1, damping included
        radius = float(np.abs(self.law.inverse_operator_poles(W0)).max())
        if radius >= 1.0:
            message = (
                f"the design fails the stability condition of Theorem 4.1 at the reference "
                f"pose: (C_I0 (Y_1 + C_phi Phi B) W_1k - F_ck) has no stable inverse "
                f"(pole radius {radius:.4f} >= 1); change the weighting P_c, raise rho "
                "or the horizon"
            )
            if not warn_only:
                raise ConfigError("controller", message)
            warnings.warn(message, stacklevel=3)
        return radius

    def _gravity(self, x_pred: np.ndarray) -> np.ndarray:
        """The torque that holds the arm still at the predicted state: g(q), less the torque
        W_1k^-1 (H(q) d, or its sampled-data form with damping) of an input disturbance d that
        the model estimates."""
        q = self.robot.configuration(x_pred[: self.n])
        g = pin.computeGeneralizedGravity(self.robot.model, self.robot.data, q)
        if self._d_slice is None:
            return g
        inverse = self.law.inverse_at(x_pred)  # the law's own evaluation at x_pred, if any
        if inverse is None:
            inverse = cast(ManipulatorInput, self.law.plant_input).inverse_affine_at(x_pred)
        return g - inverse[0] @ x_pred[self._d_slice]

    def reset(self) -> None:
        """Forget the run: the next step starts the filter at the measured pose, at rest (and
        the compiled step's warm start from scratch: a repeated run is the same to the bit)."""
        if self._compiled_kernel is not None:
            self._compiled_kernel.reset()
        N, n = self.horizon, self.n
        self._past_u0 = np.zeros((self.delay, n))
        self._zeros = np.zeros(n)
        self._started = False
        # weighted references r_p over the window, kept in a doubled ring so that the N+1 current
        # values are always one contiguous slice (the reference step's; the fused one has its own)
        self._rp_ring = np.zeros((2 * (N + 1), n))
        self._rp_head = 0
        self._w_ref = np.zeros(self.Pc.n_states)

    def _start(self, q0: np.ndarray, preview: Preview) -> None:
        q0 = np.asarray(q0, dtype=float)
        preview_q = np.asarray(preview.q, dtype=float)
        if q0.shape != (self.n,) or preview_q.shape != (self.preview_samples + 1, self.n):
            raise ConfigError(
                "preview",
                f"expected q_measured ({self.n},) and preview.q "
                f"({self.preview_samples + 1}, {self.n}) in joint "
                f"coordinates (nv), got {q0.shape} and {preview_q.shape}",
            )
        n = self.n
        rest = np.zeros(self.linear.n_states - self.Pc.n_states)
        rest[:n] = q0
        x0 = np.concatenate([rest, self.Pc.rest_state(q0)])
        if self.fused is not None:
            self.fused.start(x0, preview_q)
        else:
            self.filter.reset(x0)
            rp, self._w_ref = self.Pc.run(preview_q)
            current = rp[self.law.preview_offset :]
            self._rp_ring[: self.horizon + 1] = current
            self._rp_ring[self.horizon + 1 :] = current
            self._rp_head = 0
        self._started = True

    def _advance_references(self, newest: np.ndarray) -> np.ndarray:
        """Push r_p(t + L) for the newest preview sample and return the N+1 current values."""
        Pc, N1 = self.Pc, self.horizon + 1
        rp = Pc.Cw @ self._w_ref + Pc.Dw @ newest
        self._w_ref = (
            Pc.Bw @ newest if self._memoryless_weighting else (Pc.Aw @ self._w_ref + Pc.Bw @ newest)
        )
        head = self._rp_head
        self._rp_ring[head] = rp
        self._rp_ring[head + N1] = rp
        self._rp_head = head = (head + 1) % N1
        return self._rp_ring[head : head + N1]

    def step(self, q_measured: np.ndarray, preview: Preview) -> np.ndarray:
        """One sample of the law (Theorem 4.1): the Kalman measurement update with q_measured
        (nv joint coordinates), the weighted references advanced by one sample (the preview's
        newest, preview.q[-1]: windows must be consecutive), u(t) from condition (40) with
        W_1k frozen at x^(t+k|t), and the filter's time update with the u0 believed applied.
        Returns the joint torques (nv,), N·m or N."""
        fused = self.fused
        if fused is None:
            return self._reference_step(q_measured, preview)
        if not self._started:
            self._start(q_measured, preview)
        compiled = self.compiled
        if compiled is not None:
            tau = compiled(q_measured, preview.q[-1])
            if tau is None:
                raise RunStopped(
                    f"npgmv: non-finite state estimate at t = {preview.t:.4f} s; the run was stopped"
                )
            return tau
        x_pred = fused.advance(q_measured, preview.q[-1])
        if not math.isfinite(x_pred @ x_pred):  # NaN, inf (or beyond 1e154: diverged anyway)
            raise RunStopped(
                f"npgmv: non-finite state estimate at t = {preview.t:.4f} s; the run was stopped"
            )
        solve = self._arm_solve
        tau = self.law.control_at(x_pred, fused.b) if solve is None else solve()
        fused.commit(self._applied_u0(tau))
        return tau

    def _structured_arm_solve(self) -> Callable[[], np.ndarray] | None:
        """`law.control_at(fused.x_pred, fused.b)` for the common design (structured, mild or no
        damping modelled, revolute and prismatic joints only), with its Pinocchio calls made
        directly on views of x^(t+k|t): CRBA's upper triangle is all the structured solve reads,
        so H is not symmetrised, and the gravity offset is evaluated without a second call
        through the plant input. The same law (tests/test_fused.py); None where it does not
        apply."""
        law, fused = self.law, self.fused
        plant_input, structured = law.plant_input, law.structured_solve
        if (
            fused is None
            or structured is None
            or not isinstance(plant_input, ManipulatorInput)
            or plant_input.exact_damping
            or not self.robot.is_euclidean
        ):
            return None
        b_v = plant_input.damping  # mild: H_d = H + B_v Ts / 2, n + B_v q_dot (plant_input.py)
        half_ts_B = None if b_v is None else np.diag(0.5 * plant_input.ts * b_v)
        model, data = plant_input._model, plant_input._data
        q, v = fused.x_pred[plant_input.q_slice], fused.x_pred[plant_input.v_slice]
        d = None if self._d_slice is None else fused.x_pred[self._d_slice]
        crba, nle, gravity = pin.crba, pin.nonLinearEffects, pin.computeGeneralizedGravity
        solve, b, dsymv = structured.solve, fused.b, scipy.linalg.blas.dsymv
        offset = law.control_offset is not None

        def arm_solve() -> np.ndarray:
            H = crba(model, data, q)  # upper triangle
            n = nle(model, data, q, v)
            if b_v is not None:
                H += half_ts_B
                n += b_v * v
            u_bar = None
            if offset:
                u_bar = gravity(model, data, q)
                if d is not None:  # less the torque of the estimated disturbance, H d
                    u_bar = u_bar - dsymv(1.0, H, d)
            u, u0 = solve(H, n, u_bar, b)
            law.last_U0 = u0[None, :]
            self._last_upper_inverse = (H, n)
            return u

        return arm_solve

    @property
    def step_path(self) -> str:
        """How the online step solves condition (40), in words (analyze, bench)."""
        if self.compiled is None or self.fused is None:
            return self.law.solve_path
        m, N1 = self.n, self.horizon + 1
        return (
            f"structured: {m} triangular systems of size {N1}, one back-substitution, "
            "in the compiled kernel"
        )

    def _compiled_arm_step(self) -> Callable[[np.ndarray, np.ndarray], np.ndarray | None] | None:
        """`step` after the start in two calls into the compiled kernel around the three
        Pinocchio calls, for structured designs with mild or no damping modelled (continuous
        joints too: their configuration is formed from x^(t+k|t) for Pinocchio); None where it
        does not apply or the kernel was not built. Returns None for a non-finite x^(t+k|t)."""
        law, fused = self.law, self.fused
        plant_input, structured = law.plant_input, law.structured_solve
        if (
            not compiled_kernel_available()
            or fused is None
            or structured is None
            or not isinstance(plant_input, ManipulatorInput)
            or plant_input.exact_damping
        ):
            return None
        x_pred = fused.x_pred
        q, v = x_pred[plant_input.q_slice], x_pred[plant_input.v_slice]
        b_v = plant_input.damping
        offset = law.control_offset is not None
        kernel = CompiledStructuredStep(
            fused,
            structured,
            offset=offset,
            damping=None if b_v is None else (0.5 * plant_input.ts * b_v, b_v, v),
            disturbance=None if self._d_slice is None else x_pred[self._d_slice],
            tau_limit=self.tau_limit,
        )
        law.last_U0 = kernel.u0[None, :]  # the kernel writes u0(t) there at every step
        self._compiled_kernel = kernel
        advance, finish = kernel.advance, kernel.finish
        model, data = plant_input._model, plant_input._data
        crba, nle, gravity = pin.crba, pin.nonLinearEffects, pin.computeGeneralizedGravity
        configuration = None if self.robot.is_euclidean else self.robot.configuration

        def step(y: np.ndarray, r: np.ndarray) -> np.ndarray | None:
            if not advance(y, r):
                return None
            qc = q if configuration is None else configuration(q)
            return finish(
                crba(model, data, qc),
                nle(model, data, qc, v),
                gravity(model, data, qc) if offset else None,
            )

        return step

    def _reference_step(self, q_measured: np.ndarray, preview: Preview) -> np.ndarray:
        """`step` operation by operation (fused=False)."""
        delayed = self._past_u0[0] if self.delay else self._zeros
        if not self._started:
            self._start(q_measured, preview)
            references = self._rp_ring[: self.horizon + 1]
        else:
            references = self._advance_references(preview.q[-1])
        x_hat = self.filter.update(q_measured, delayed)
        if not math.isfinite(x_hat.sum()):
            raise RunStopped(
                f"npgmv: non-finite state estimate at t = {preview.t:.4f} s; the run was stopped"
            )
        tau = self.law.control(x_hat, references, self._past_u0)
        u0 = self._applied_u0(tau)
        if self.delay:
            self.filter.predict(delayed)
            self._past_u0[:-1] = self._past_u0[1:]
            self._past_u0[-1] = u0
        else:
            self.filter.predict(u0)
        return tau

    def prediction(self) -> np.ndarray:
        """x^(t+1|t), the filter's prediction after the last step (nx, the linear state)."""
        return self.filter.x.copy() if self.fused is None else self.fused.prediction()

    def linearised(self, q_star: np.ndarray) -> LinearController:
        """The whole loop of `step` (Kalman update, predictor, the law's N+1 blocks, the
        filter's time update and the u0 delay line) linearised about the pose q_star at rest
        with a constant reference there: W_1k is `LinearisedInput`, so the step is exactly affine
        in its state [x^(t|t-1), u0(t-k), ..., u0(t-1)] and the measurement, and its matrices are
        its differences on unit vectors (exact, not a finite-difference approximation). The
        torque limit is left out (it is not active at rest)."""
        n, k, law, f = self.n, self.delay, self.law, self.filter
        lin = LinearisedInput(cast(ManipulatorInput, law.plant_input), q_star)
        frozen = copy.copy(law)
        frozen.plant_input = lin
        if law.control_offset is not None:
            d_slice = self._d_slice

            def offset(x_pred):
                g = lin.gravity(x_pred)
                return g if d_slice is None else g - lin.H @ x_pred[d_slice]

            frozen.control_offset = offset
        q_star = np.asarray(q_star, float)
        nx = self.linear.n_states
        x_star = np.zeros(nx)
        x_star[:n] = q_star
        w_star = self.Pc.rest_state(q_star)
        x_star[nx - self.Pc.n_states :] = w_star
        references = np.tile(self.Pc.Cw @ w_star + self.Pc.Dw @ q_star, (self.horizon + 1, 1))
        has_E = bool(np.any(f.E))

        def step(s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            x, past = s[:nx], s[nx:].reshape(k, n)
            delayed = past[0] if k else np.zeros(n)
            innovation = y - f.C @ x - (f.E @ delayed if has_E else 0.0)
            x = x + f.gain @ innovation
            tau = frozen.control(x, references, past)
            assert frozen.last_U0 is not None  # set by control
            u0 = frozen.last_U0[0]
            if k:
                return np.concatenate([f.A @ x + f.B @ delayed, past[1:].ravel(), u0]), tau
            return f.A @ x + f.B @ u0, tau

        s_star = np.concatenate([x_star, np.zeros(k * n)])
        s0, tau0 = step(s_star, q_star)
        ns = s_star.size
        A, C = np.empty((ns, ns)), np.empty((n, ns))
        for i in range(ns):
            s1, tau1 = step(s_star + np.eye(ns)[i], q_star)
            A[:, i], C[:, i] = s1 - s0, tau1 - tau0
        B, D = np.empty((ns, n)), np.empty((n, n))
        for i in range(n):
            s1, tau1 = step(s_star, q_star + np.eye(n)[i])
            B[:, i], D[:, i] = s1 - s0, tau1 - tau0
        return LinearController(A=A, B=B, C=C, D=D)

    def _applied_u0(self, tau: np.ndarray) -> np.ndarray:
        """u0(t) the model believes was applied: through the torque limit the controller knows."""
        law = self.law
        assert law.last_U0 is not None  # set by law.control
        limit = self.tau_limit
        if limit is None:
            return law.last_U0[0]
        # |tau / limit| <= 1 as a vector clips nothing: two operations in the common case
        ratio = tau * self._inv_tau_limit
        if ratio @ ratio <= 1.0 or not (np.abs(tau) > limit).any():
            return law.last_U0[0]
        applied = np.clip(tau, -limit, limit)
        if self.fused is not None and self._arm_solve is not None:
            assert self._last_upper_inverse is not None  # set by the step that gave tau
            H, n = self._last_upper_inverse  # the upper triangle: what cholesky reads
            return scipy.linalg.solve(H, applied - n, assume_a="pos", lower=False)
        if law.last_inverse is not None and (law.is_structured or law.input_coupling is not None):
            H, n = law.last_inverse  # u0(t) = H^-1 (u(t) - n): no coupling in the first block
            return scipy.linalg.solve(H, applied - n, assume_a="pos")
        # future_controls ran, with the arm's input: G and w are arrays
        G, w = cast("tuple[np.ndarray, np.ndarray]", law.last_affine)
        return G @ applied + w
