"""NPGMV on a Pinocchio arm: measured q -> Kalman filter -> k-step predictor -> NPGMV -> tau.

The linear subsystem is one ZOH double integrator per joint (u0 = q_ddot) with k samples of
transport delay, the PD weighting P_c = K_P + K_D (1 - z^-1)/Ts augmented into the state
(eq. 5); the nonlinear subsystem W_1k is the arm's forward dynamics seen as a map tau -> q_ddot
(eq. 47); the control weighting is F_ck(u) = -rho S^-1 (u - g(q)), with S = I and rho = 1 in the
paper's example (where g = 0).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from collections.abc import Callable
from typing import Literal, cast

import numpy as np
import pinocchio as pin
import scipy.linalg

from npgmv_robotics.arm.plant_input import FRICTION_WIDTH, LinearisedInput, ManipulatorInput
from npgmv_robotics.arm.robot import usable_limit
from npgmv_robotics.errors import BadArgument, RunStopped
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
    sample_time,
)
from npgmv_robotics.law.npgmv import NPGMV
from npgmv_robotics.law.step_plan import StepPlan, plan_step
from npgmv_robotics.law.structured_step import NumpyStructuredStep, StructuredArmStep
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


def _torque_limit(tau_limit, n: int) -> np.ndarray | None:
    """The torque limit as (n,) values > 0 (inf: none on that joint; a scalar: every joint)."""
    if tau_limit is None:
        return None
    try:
        limit = np.array(tau_limit, dtype=float)
    except (TypeError, ValueError):
        raise BadArgument("tau_limit", f"must be numbers, got {tau_limit!r}") from None
    if limit.ndim == 0:
        limit = np.full(n, float(limit))
    if limit.shape != (n,) or np.isnan(limit).any() or not (limit > 0).all():
        raise BadArgument(
            "tau_limit", f"must be {n} values > 0 (N·m or N; inf: none), got {tau_limit!r}"
        )
    return limit


def inertia_torque_scale(robot, damping: np.ndarray | None, ts: float) -> np.ndarray:
    """diag W_1k^-1 at the reference pose, at rest, as an (nv,) array: diag H(q_ref), or of its
    sampled-data form H_d with the damping modelled (plant_input.py). The `torque_scale` of the
    scenario's fc_scaling = "inertia" (scenario/setup.py `torque_scale`), the controller's
    default."""
    n = robot.nv
    x_ref = np.zeros(2 * n)
    x_ref[:n] = robot.coordinates(robot.reference_pose())
    W_inv, _ = ManipulatorInput(robot, slice(0, n), slice(n, 2 * n), damping, ts).inverse_affine_at(
        x_ref
    )
    return np.diag(W_inv).copy()


def _is(value: object, word: str) -> bool:
    """Whether an argument is the default's word ("urdf", "effort", "inertia"), not an array."""
    return isinstance(value, str) and value == word


def _torque_scale(torque_scale, n: int) -> np.ndarray:
    """S of F_ck = -rho S^-1: I for None; n positive values or a positive diagonal n x n matrix."""
    if torque_scale is None:
        return np.eye(n)
    try:
        S = np.array(torque_scale, dtype=float)
    except (TypeError, ValueError):
        raise BadArgument("torque_scale", f"must be numbers, got {torque_scale!r}") from None
    if S.shape == (n,):
        S = np.diag(S)
    if (
        S.shape != (n, n)
        or not np.isfinite(S).all()
        or np.any(S - np.diag(np.diag(S)))
        or not (np.diag(S) > 0).all()
    ):
        raise BadArgument(
            "torque_scale",
            f"must be {n} finite values > 0 or a diagonal {n} x {n} matrix of them, "
            f"got shape {S.shape}",
        )
    return S


class ArmNPGMVController:
    """The NPGMV controller (Theorem 4.1) for a fixed-base serial arm, with the controller
    interface `reset()` / `step(q_measured, preview) -> tau`.

    Everything linear lives in the tangent space: measurements and references are joint
    coordinates (`Robot.coordinates`, nv of them, continuous joints included) and W_1k maps them
    back to Pinocchio configurations.

    The defaults are what the scenario builds (scenario/setup.py `build_controller` on the
    "arm" scenario with controller.design = "given"): Kp = 2000, Kd = 100 (acceleration gains,
    1/s^2 and 1/s, with the inertia scaling), N = 10, the URDF's damping, friction and effort
    limits, and S = diag W_1k^-1 at the reference pose. An explicit None means none of each.

    Pc: the error weighting in state-space form; None builds the PD weighting from Kp, Kd.
    tau_limit: the torque limit the weighting and the estimator know (N·m or N, per joint or a
        scalar; inf: none on that joint); "effort" (default) the URDF's effortLimit, unsaturated
        where it is zero or infinite, as the scenario's plant.tau_limit default; None: no limit.
    torque_scale: S (diagonal, positive) in F_ck = -rho S^-1; "inertia" (default) the diagonal
        of W_1k^-1 at the reference pose, at rest, with the modelled damping
        (`inertia_torque_scale`: the scenario's fc_scaling = "inertia", P_c's gains then act as
        accelerations); None is I, the paper's choice (fc_scaling = "none").
    gravity_offset: weight tau - u_bar rather than tau (F_ck(u) = -rho S^-1 (u - u_bar) at the
        predicted state), u_bar = g(q) plus the torque the modelled joint friction takes: the
        damping's at the reference velocity, B_v q_dot_d (fed forward, so it adds no velocity
        feedback), the Coulomb friction's at the predicted velocity, F_c tanh(q_dot / eps) (as
        in W_1k). An arm in gravity then holds its pose without a steady offset and a damped or
        sticky joint follows a moving reference without a lag; it changes nothing where g = 0
        and no friction is modelled (the paper's arm). docs/theory.md says why, by measurement.
    disturbance_std: > 0 adds the input-disturbance model (integrated white noise on u0, rad/s^2
        per sample) that the Kalman filter estimates: offset-free tracking under model error. The
        weighting then leaves the torque that holds the arm against gravity and the estimated
        disturbance unpenalised.
    antiwindup_gain: kappa > 0 makes the weighting know the torque limit (needs tau_limit):
        F_ck(u) = -rho S^-1 ((u - g) + kappa (u - sat(u))), see `NPGMV(saturation=...)`.
    damping: B_v (nv,), the viscous joint damping W_1k includes (u0 = H^-1 (tau - C q_dot - g -
        B_v q_dot)); "urdf" (default) the URDF's damping (`Robot.damping`); None models none (the
        scenario's controller.model_friction = false).
    coulomb_friction: F_c (nv,), N·m (N), the Coulomb joint friction W_1k includes, as
        F_c tanh(q_dot / friction_width) at the predicted velocity (arm/plant_input.py); "urdf"
        (default) the URDF's friction (`Robot.coulomb_friction`); None models none.
    friction_width: eps of that smooth sign, rad/s (m/s), > 0 (docs/theory.md).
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

    Which path a sample takes is the step plan (law/step_plan.py), `plan`, decided once from
    the law's facts and the controller's: the reference step (fused=False), the fused step
    with the law's solve (`NPGMV.control_at`), or the structured arm step
    (law/structured_step.py) in the compiled kernel or in NumPy.
    """

    name = "npgmv"

    def __init__(
        self,
        robot,
        ts: float,
        Kp: np.ndarray | float = 2000.0,
        Kd: np.ndarray | float = 100.0,
        horizon: int = 10,
        rho: float = 1.0,
        lam: float = 0.0,
        delay: int = 0,
        meas_noise_std: float = 1e-5,
        accel_noise_std: float = 10.0,
        tau_limit: np.ndarray | float | Literal["effort"] | None = "effort",
        Pc: Weighting | None = None,
        torque_scale: np.ndarray | Literal["inertia"] | None = "inertia",
        gravity_offset: bool = True,
        disturbance_std: float = 0.0,
        stability_check: str = "error",
        antiwindup_gain: float = 0.0,
        damping: np.ndarray | Literal["urdf"] | None = "urdf",
        fused: bool = True,
        compiled: bool = True,
        coulomb_friction: np.ndarray | Literal["urdf"] | None = "urdf",
        friction_width: float = FRICTION_WIDTH,
        feedforward: bool = False,
    ) -> None:
        n = robot.nv
        ts = sample_time(ts)
        Kp, Kd = as_gain(Kp, n, "Kp"), as_gain(Kd, n, "Kd")
        # the defaults are what the scenario builds (scenario/setup.py `build_controller`)
        b_v = cast("np.ndarray | None", robot.damping if _is(damping, "urdf") else damping)
        f_c = cast(
            "np.ndarray | None",
            robot.coulomb_friction if _is(coulomb_friction, "urdf") else coulomb_friction,
        )
        if _is(tau_limit, "effort"):
            effort = robot.effort_limit
            tau_limit = np.where(usable_limit(effort), effort, np.inf)
        if _is(torque_scale, "inertia"):
            torque_scale = inertia_torque_scale(robot, b_v, ts)
        tau_limit = _torque_limit(tau_limit, n)
        if not np.isfinite(rho) or rho <= 0:
            raise BadArgument("rho", f"must be > 0 (F_ck = -rho I), got {rho!r}")
        self.robot, self.ts, self.n = robot, ts, n
        self.Pc = pd_weighting(Kp, Kd, ts) if Pc is None else Pc
        self._memoryless_weighting = not np.any(self.Pc.Aw)  # w(t+1) = Bw y(t), as the PD
        if self.Pc.Dw.shape != (n, n):
            raise BadArgument(
                "Pc",
                f"its D must be {n} x {n} (one weighted error per joint), got {self.Pc.Dw.shape}",
            )
        self.linear = arm_linear_model(n, ts, self.Pc, delay, accel_noise_std, disturbance_std)
        self._d_slice = slice(2 * n, 3 * n) if disturbance_std else None
        S = _torque_scale(torque_scale, n)
        self.law = NPGMV(
            self.linear,
            horizon,
            lam=lam,
            Fc=-rho * np.diag(1.0 / np.diag(S)),
            plant_input=ManipulatorInput(
                robot,
                slice(0, n),
                slice(n, 2 * n),
                b_v,
                ts,
                horizon,
                coulomb=f_c,
                friction_width=friction_width,
            ),
            control_offset=self._gravity if gravity_offset else None,
            saturation=None
            if not antiwindup_gain or tau_limit is None
            else (np.where(np.isfinite(tau_limit), tau_limit, 1e300), antiwindup_gain),
        )
        self.horizon, self.delay, self.rho = horizon, delay, rho
        self.preview_samples = self.law.preview_offset + horizon
        modelled = cast(ManipulatorInput, self.law.plant_input)
        # u_bar's damping torque at the reference velocity, and the Coulomb friction's gate
        # (`_feed_reference_forward`)
        self._friction_ahead = (
            np.zeros(n) if gravity_offset and modelled.damping is not None else None
        )
        # u_bar's inertial torque of the reference's acceleration, H q_dd_d (`feedforward`)
        self._accel_ahead = np.zeros(n) if gravity_offset and feedforward else None
        self._reads_reference_ahead = (
            self._friction_ahead is not None
            or modelled.coulomb is not None
            or self._accel_ahead is not None
        )
        # what `_feed_reference_forward` needs, fixed by the design: the preview row u(t) acts
        # at (k, the modelled delay), 1 / Ts, B_v, whether to gate, and the velocity's buffer
        self._ahead_row = min(delay, self.preview_samples - 1)
        self._inverse_ts = 1.0 / ts
        self._damping = modelled.damping
        self._gates_friction = modelled.coulomb is not None
        self._reference_velocity = np.zeros(n)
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
            raise BadArgument(
                "stability_check", f"must be error, warn or off, got {stability_check!r}"
            )
        self.stability_radius = (
            None
            if stability_check == "off"
            else self.check_stability(warn_only=stability_check == "warn")
        )
        self.tau_limit = None if tau_limit is None else np.asarray(tau_limit, float)
        self._inv_tau_limit = None if self.tau_limit is None else 1.0 / self.tau_limit
        self._per_joint = per_joint
        self._arm: StructuredArmStep | None = None
        self._arm_call: Callable[[np.ndarray, np.ndarray], np.ndarray | None] | None = None
        self.plan = self._plan(compiled)
        # [q, q_dot] of x^(t|t), the first 2n entries of the linear state [q, q_dot, (d), w]
        self._filtered = np.zeros(2 * n) if self.fused is None else self.fused.filtered()[: 2 * n]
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
        poles = self.law.inverse_operator_poles(W0)
        if poles.size == 0:  # B W0 below the rank tolerance: H(q_ref) absurdly large
            raise BadArgument(
                "design",
                "the stability condition of Theorem 4.1 has no state to check: no state of "
                "the linear subsystem is reachable through W_1k = H(q_ref)^-1 at the reference "
                f"pose (its largest entry is {float(np.abs(W0).max()):.3g}): the arm's "
                "inertia is too large for its torque to move it",
            )
        radius = float(np.abs(poles).max())
        if radius >= 1.0:
            message = (
                f"the design fails the stability condition of Theorem 4.1 at the reference "
                f"pose: (C_I0 (Y_1 + C_phi Phi B) W_1k - F_ck) has no stable inverse "
                f"(pole radius {radius:.4f} >= 1); change the weighting P_c, raise rho "
                "or the horizon"
            )
            if not warn_only:
                raise BadArgument("design", message)
            warnings.warn(message, stacklevel=3)
        return radius

    def _gravity(self, x_pred: np.ndarray) -> np.ndarray:
        """u_bar, the torque the weighting leaves unpenalised at the predicted state: g(q), the
        damping's torque at the reference velocity (`_friction_ahead`) and the Coulomb
        friction's at the predicted velocity, less the torque W_1k^-1 (H(q) d, or its
        sampled-data form with damping) of an input disturbance d that the model estimates."""
        q = self.robot.configuration(x_pred[: self.n])
        g = pin.computeGeneralizedGravity(self.robot.model, self.robot.data, q)
        if self._friction_ahead is not None:
            g = g + self._friction_ahead
        if self._accel_ahead is not None:  # H(q) q_dd_d, as the structured step has it
            H = pin.crba(self.robot.model, self.robot.data, q)
            g = g + scipy.linalg.blas.dsymv(1.0, H, self._accel_ahead, lower=0)
        f = cast(ManipulatorInput, self.law.plant_input).friction_torque(
            x_pred[self.n : 2 * self.n]
        )
        if f is not None:
            g = g + f
        if self._d_slice is None:
            return g
        inverse = self.law.inverse_at(x_pred)  # the law's own evaluation at x_pred, if any
        if inverse is None:
            inverse = cast(ManipulatorInput, self.law.plant_input).inverse_affine_at(x_pred)
        return g - inverse[0] @ x_pred[self._d_slice]

    def reset(self) -> None:
        """Forget the run: the next step starts the filter at the measured pose, at rest (and
        the compiled step's warm start from scratch: a repeated run is the same to the bit)."""
        if self._arm is not None:
            self._arm.reset()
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
            raise BadArgument(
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
        if self._reads_reference_ahead:
            self._feed_reference_forward(preview)
        fused = self.fused
        if fused is None:
            return self._reference_step(q_measured, preview)
        if not self._started:
            self._start(q_measured, preview)
        arm_call = self._arm_call
        if arm_call is not None:
            tau = arm_call(q_measured, preview.q[-1])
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
        tau = self.law.control_at(x_pred, fused.b)
        fused.commit(self._applied_u0(tau))
        return tau

    def _feed_reference_forward(self, preview: Preview) -> None:
        """At the reference's mean velocity q_dot_d over the sample u(t) acts in, [t+k, t+k+1]
        (preview rows k and k+1; k the modelled delay): `_friction_ahead` = B_v q_dot_d, the
        modelled damping's torque, and the Coulomb friction's gate (`gate_friction`)."""
        k, rows, v_ref = self._ahead_row, preview.q, self._reference_velocity
        np.subtract(rows[k + 1], rows[k], out=v_ref)
        v_ref *= self._inverse_ts
        if self._friction_ahead is not None:
            np.multiply(cast(np.ndarray, self._damping), v_ref, out=self._friction_ahead)
        if self._gates_friction:
            cast(ManipulatorInput, self.law.plant_input).gate_friction(v_ref)
        if self._accel_ahead is not None:  # the held u0 that moves along the reference
            if k + 2 < rows.shape[0]:
                a = (rows[k + 2] - 2.0 * rows[k + 1] + rows[k]) * (1.0 / self.ts**2)
            else:
                a = preview.a
            self._accel_ahead[:] = a

    def _plan(self, compiled: bool) -> StepPlan:
        """The step plan (law/step_plan.py) from the law's facts and the controller's, and the
        structured arm step it names, built (`_arm`, and `_arm_call` around it)."""
        law, fused, plant_input = self.law, self.fused, self.law.plant_input
        arm_input = isinstance(plant_input, ManipulatorInput)
        plan = plan_step(
            dataclasses.replace(
                law.step_facts,
                fused=fused is not None,
                per_joint_model=self._per_joint,
                arm_input=arm_input,
                exact_damping=arm_input and cast(ManipulatorInput, plant_input).exact_damping,
                euclidean=self.robot.is_euclidean,
                kernel_available=compiled_kernel_available(),
                compiled=compiled,
            )
        )
        if fused is not None and fused.channels != plan.channels:
            raise RuntimeError(
                f"the fused step has {fused.channels} channels, the step plan {plan.channels}"
            )
        self._arm, self._arm_call = None, None
        structured = law.structured_solve
        if plan.arm_step is None or fused is None or structured is None:
            return plan
        pi = cast(ManipulatorInput, plant_input)
        b_v = pi.damping
        x_pred = fused.x_pred
        arguments = dict(
            offset=law.control_offset is not None,
            damping=None if b_v is None else (0.5 * pi.ts * b_v, b_v, x_pred[pi.v_slice]),
            disturbance=None if self._d_slice is None else x_pred[self._d_slice],
            tau_limit=self.tau_limit,
        )
        kind = CompiledStructuredStep if plan.arm_step == "compiled" else NumpyStructuredStep
        arm: StructuredArmStep = kind(fused, structured, **arguments)  # type: ignore[arg-type]
        self._arm = arm
        self._arm_call = self._pinocchio_around(arm, plan, bool(arguments["offset"]))
        return plan

    def _pinocchio_around(
        self, arm: StructuredArmStep, plan: StepPlan, offset: bool
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray | None]:
        """`step` after the start for the structured arm step: `arm.advance`, the three
        Pinocchio calls at x^(t+k|t) (CRBA's upper triangle is all the structured solve reads,
        so H is not symmetrised; continuous joints: the configuration formed from the
        coordinates), `arm.finish`, and the law told the u0 it applied. None for a non-finite
        x^(t+k|t). With joint friction or the feedforward modelled, the Coulomb torque
        F_c tanh(q_dot / eps) at the predicted velocity is added to n (the step adds the mild
        damping B_v q_dot itself) and to the offset u_bar, with what `_feed_reference_forward`
        put ahead: the damping's torque at the reference velocity and H q_dd_d."""
        pi = cast(ManipulatorInput, self.law.plant_input)
        fused = cast(FusedLinearStep, self.fused)
        q, v = fused.x_pred[pi.q_slice], fused.x_pred[pi.v_slice]
        model, data = pi.model, pi.data
        crba, nle, gravity = pin.crba, pin.nonLinearEffects, pin.computeGeneralizedGravity
        configuration = self.robot.configuration if plan.configuration else None
        advance, finish, record = arm.advance, arm.finish, self.law.record_u0

        if not self._reads_reference_ahead:

            def step(y: np.ndarray, r: np.ndarray) -> np.ndarray | None:
                if not advance(y, r):
                    return None
                qc = q if configuration is None else configuration(q)
                tau = finish(
                    crba(model, data, qc),
                    nle(model, data, qc, v),
                    gravity(model, data, qc) if offset else None,
                )
                record(arm.u0)
                return tau

            return step

        coulomb, width, ahead = pi.coulomb_now, pi.friction_width, self._friction_ahead
        accel = self._accel_ahead
        tanh, symv = np.tanh, scipy.linalg.blas.dsymv

        def step_with_friction(y: np.ndarray, r: np.ndarray) -> np.ndarray | None:
            if not advance(y, r):
                return None
            qc = q if configuration is None else configuration(q)
            n = nle(model, data, qc, v)
            g = None
            if offset:
                g = gravity(model, data, qc)
                g = g.copy() if ahead is None else g + ahead
            if coulomb is not None:
                f = coulomb * tanh(v / width)
                n += f
                if g is not None:
                    g += f
            H = crba(model, data, qc)  # its upper triangle
            if accel is not None and g is not None:
                g = symv(1.0, H, accel, beta=1.0, y=g, lower=0)
            tau = finish(H, n, g)
            record(arm.u0)
            return tau

        return step_with_friction

    @property
    def compiled(self) -> CompiledStructuredStep | None:
        """The compiled structured step when the plan runs it, else None; set it to None to run
        the same step in NumPy (the plan is made again without the kernel)."""
        arm = self._arm
        return arm if isinstance(arm, CompiledStructuredStep) else None

    @compiled.setter
    def compiled(self, value: None) -> None:
        if value is not None:
            raise TypeError("compiled can only be set to None (to run the NumPy step)")
        self.plan = self._plan(False)

    @property
    def step_path(self) -> str:
        """How the online step solves condition (40), in words (analyze, bench)."""
        return self.plan.describe()

    def _reference_step(self, q_measured: np.ndarray, preview: Preview) -> np.ndarray:
        """`step` operation by operation (fused=False)."""
        delayed = self._past_u0[0] if self.delay else self._zeros
        if not self._started:
            self._start(q_measured, preview)
            references = self._rp_ring[: self.horizon + 1]
        else:
            references = self._advance_references(preview.q[-1])
        x_hat = self.filter.update(q_measured, delayed)
        self._filtered = x_hat[: 2 * self.n]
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

    def estimate(self) -> np.ndarray:
        """[q^, q_dot^] (2 nv,): the joint coordinates and velocities of x^(t|t), the Kalman
        filter's measurement update at the last step (before the k-step prediction, eqs. 9-10).
        A view into the step's state, valid until the next step (the loop records a copy);
        meaningless before the first step."""
        return self._filtered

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

            def offset(x_pred):  # the friction fed forward is zero at a constant reference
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
            if frozen.last_U0 is None:  # set by control
                raise RuntimeError("the law's control left no u0")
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
        if law.last_U0 is None:  # set by law.control
            raise RuntimeError("the law's control left no u0")
        limit = self.tau_limit
        if limit is None:
            return law.last_U0[0]
        # |tau / limit| <= 1 as a vector clips nothing: two operations in the common case
        ratio = tau * self._inv_tau_limit
        if ratio @ ratio <= 1.0 or not (np.abs(tau) > limit).any():
            return law.last_U0[0]
        applied = np.clip(tau, -limit, limit)
        if law.last_inverse is not None and (law.is_structured or law.input_coupling is not None):
            H, n = law.last_inverse  # u0(t) = H^-1 (u(t) - n): no coupling in the first block
            return scipy.linalg.solve(H, applied - n, assume_a="pos")
        # future_controls ran, with the arm's input: G and w are arrays
        G, w = cast("tuple[np.ndarray, np.ndarray]", law.last_affine)
        return G @ applied + w
