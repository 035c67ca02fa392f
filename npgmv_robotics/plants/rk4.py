"""The arm's own Pinocchio model as a plant: eq. (47) with the URDF's joint friction, integrated
by RK4 with the friction taken implicitly.

    H(q) q̈ + C(q, q̇) q̇ + g(q) = τ − B_v q̇ − F_c tanh(q̇ / ε)

B_v (N·m·s/rad) is the URDF's `<dynamics damping>` and F_c (N·m) its `<dynamics friction>`
(`urdf_friction=True`, the default), plus `viscous_friction` and `coulomb_friction` on top (model
error: the controller never sees them). Coulomb friction is smoothed over ε = 1 mrad/s.

Each substep of length h is one RK4 step of the rigid-body dynamics (`pinocchio.aba`, four calls)
under the torque τ − f, where the friction torque f is held over the substep at its value at the
end of it: f = B_v v⁺ + F_c tanh(v⁺/ε) with v⁺ the backward-Euler velocity,

    H(q) (v⁺ − v) = h (τ − C(q, v) v − g(q) − B_v v⁺ − F_c tanh(v⁺/ε)),

one linear solve for viscous friction alone, a few Newton steps on a convex function when there is
Coulomb friction. For a scalar joint this makes the new velocity exactly v⁺, so friction of any
stiffness decays instead of blowing up (b h / I = 10 is as stable as 0.01), a joint held by
Coulomb friction stays put, and without friction the scheme is plain RK4. Viscous damping alone
and mild (h lambda_max(H^-1 B_v) < `MILD_DAMPING` at the reference pose, Panda's 0.003 N·m·s/rad)
stays inside the RK4 stages, explicit and fourth order.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from npgmv_robotics.errors import BadArgument, show
from npgmv_robotics.plants.base import (
    PlantStopped,
    checked_substeps,
    checked_vector,
    per_joint_friction,
)

__all__ = ["RK4Plant", "COULOMB_SMOOTHING"]

COULOMB_SMOOTHING = 1e-3  # rad/s (m/s): Coulomb friction is F_c tanh(v / this)
# the Coulomb velocity's Newton iterations per substep, each with at most 27 halvings of its step
# (alpha > 1e-8): the implicit friction's work is bounded whatever the state
_NEWTON_ITERATIONS = 60
MILD_DAMPING = 0.1  # h * lambda_max(H^-1 B_v) below which viscous damping is left explicit


def _log_cosh(x: np.ndarray) -> np.ndarray:
    ax = np.abs(x)
    return ax + np.log1p(np.exp(-2.0 * ax)) - np.log(2.0)


class RK4Plant:
    """A simulated arm: Pinocchio's forward dynamics (eq. 47) plus joint friction, RK4 with
    `substeps` steps per `apply` and the friction implicit (module docstring).

    robot: an `npgmv_robotics.arm.robot.Robot` (the plant's copy, model errors included);
    urdf_friction: apply the URDF's damping and friction; viscous_friction (N·m·s/rad) and
    coulomb_friction (N·m), scalar or per joint, add to them.
    """

    name = "rk4"

    def __init__(
        self,
        robot,
        substeps: int = 2,
        urdf_friction: bool = True,
        viscous_friction: np.ndarray | float = 0.0,
        coulomb_friction: np.ndarray | float = 0.0,
    ) -> None:
        self.robot, self.substeps, self.nv = robot, checked_substeps(substeps), robot.nv
        nv = robot.nv
        self.viscous = per_joint_friction("viscous_friction", viscous_friction, nv)
        self.coulomb = per_joint_friction("coulomb_friction", coulomb_friction, nv)
        if urdf_friction:
            self.viscous = self.viscous + np.maximum(robot.damping, 0.0)
            self.coulomb = self.coulomb + np.maximum(robot.coulomb_friction, 0.0)
        self._model, self._data = robot.model, robot.model.createData()
        self._lower = np.tril(np.ones((nv, nv), dtype=bool), -1)
        self._has_viscous = bool(np.any(self.viscous))
        self._has_coulomb = bool(np.any(self.coulomb))
        self._lambda_max = 0.0  # of H^-1 B_v at the reference pose, 1/s
        if self._has_viscous:
            H = robot.mass_matrix(robot.reference_pose())
            self._lambda_max = float(
                np.max(np.linalg.eigvals(np.linalg.solve(H, np.diag(self.viscous))).real)
            )
        self._euclidean = robot.is_euclidean
        self.t = 0.0
        self.reset(np.array(robot.coordinates(robot.reference_pose()), float), np.zeros(nv))

    def substeps_for(self, duration: float) -> int:
        """The RK4 steps `apply(tau, duration)` takes: `substeps`, whatever the duration."""
        return self.substeps

    @property
    def work_per_substep(self) -> float:
        """Roughly what one substep costs, in `pinocchio.aba` calls (for the scenario's time
        budget): four calls and Python's overhead; with implicit friction a mass matrix, the
        bias forces and a solve besides, and with Coulomb friction a few Newton steps."""
        if self._has_coulomb:
            return 80.0
        return 20.0 if self._has_viscous else 12.0

    # ------------------------------------------------------------------ Plant interface

    def reset(self, q0: np.ndarray, v0: np.ndarray) -> None:
        """Start at joint coordinates q0 and velocities v0 (nv each), plant time 0."""
        theta, v = self._checked("q0", q0), self._checked("v0", v0)
        self._theta, self._v = theta.copy(), v.copy()
        self._q = np.array(self.robot.configuration(theta), dtype=float)
        self.t = 0.0

    def measure(self) -> np.ndarray:
        """The joint coordinates now (nv,), continuous joints accumulated over turns."""
        return self._theta.copy()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) now, joint coordinates and velocities."""
        return self._theta.copy(), self._v.copy()

    def apply(self, tau: np.ndarray, duration: float) -> None:
        """Hold tau (nv,) for `duration` s: `substeps` RK4 steps with implicit friction."""
        tau = self._checked("tau", tau)
        if not duration > 0 or not np.isfinite(duration):
            raise BadArgument("duration", f"must be > 0 s, got {show(duration)}")
        h = duration / self.substeps
        q, v = self._q, self._v
        implicit = self._has_coulomb or (self._has_viscous and h * self._lambda_max >= MILD_DAMPING)
        for _ in range(self.substeps):
            q, v = self._substep(q, v, tau, h, implicit)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise PlantStopped(
                f"rk4 plant: non-finite state at t = {self.t + duration:.4f} s "
                f"(|tau| up to {np.abs(tau).max():.3g} N·m); the run was stopped"
            )
        self._theta = (
            q.copy() if self._euclidean else self._theta + self.robot.difference(self._q, q)
        )
        self._q, self._v = q, v
        self.t += duration

    # ------------------------------------------------------------------ integration

    def _checked(self, name: str, x) -> np.ndarray:
        return checked_vector(name, x, self.nv)

    def _integrate(self, q: np.ndarray, dv: np.ndarray) -> np.ndarray:
        return q + dv if self._euclidean else pin.integrate(self._model, q, dv)

    def _substep(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float, implicit: bool):
        model, data, integ = self._model, self._data, self._integrate
        if implicit:
            tau = tau - self._friction_torque(q, v, tau, h)
        if self._has_viscous and not implicit:
            b = self.viscous

            def aba(model, data, q, v, tau):
                return pin.aba(model, data, q, v, tau - b * v)
        else:
            aba = pin.aba
        half = 0.5 * h
        a1 = aba(model, data, q, v, tau)
        v2 = v + half * a1
        a2 = aba(model, data, integ(q, half * v), v2, tau)
        v3 = v + half * a2
        a3 = aba(model, data, integ(q, half * v2), v3, tau)
        v4 = v + h * a3
        a4 = aba(model, data, integ(q, h * v3), v4, tau)
        sixth = h / 6.0
        return (
            integ(q, sixth * (v + 2.0 * (v2 + v3) + v4)),
            v + sixth * (a1 + 2.0 * (a2 + a3) + a4),
        )

    def _friction_torque(
        self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float
    ) -> np.ndarray:
        """f = B_v v⁺ + F_c tanh(v⁺/ε) at the backward-Euler velocity v⁺ of the substep."""
        H = np.array(pin.crba(self._model, self._data, q))
        np.copyto(H, H.T, where=self._lower)
        rhs = H @ v + h * (tau - pin.nonLinearEffects(self._model, self._data, q, v))
        K = H + np.diag(h * self.viscous)
        w = np.linalg.solve(K, rhs)
        if self._has_coulomb:
            w = self._coulomb_velocity(K, rhs, w, h)
            return self.viscous * w + self.coulomb * np.tanh(w / COULOMB_SMOOTHING)
        return self.viscous * w

    def _coulomb_velocity(
        self, K: np.ndarray, rhs: np.ndarray, w: np.ndarray, h: float
    ) -> np.ndarray:
        """Minimise the convex phi(w) = ½ wᵀK w − rhsᵀw + h Σ F_c ε log cosh(w/ε), whose
        stationary point is the backward-Euler velocity (Newton with backtracking)."""
        eps, hc = COULOMB_SMOOTHING, h * self.coulomb

        def phi(x):
            return 0.5 * x @ K @ x - rhs @ x + eps * (hc @ _log_cosh(x / eps))

        f = phi(w)
        for _ in range(_NEWTON_ITERATIONS):
            t = np.tanh(w / eps)
            grad = K @ w - rhs + hc * t
            J = K + np.diag(hc * (1.0 - t * t) / eps)
            step = -np.linalg.solve(J, grad)
            slope = grad @ step
            if -slope <= 1e-24 * (1.0 + rhs @ rhs):
                break
            alpha = 1.0
            while alpha > 1e-8:
                trial = w + alpha * step
                f_trial = phi(trial)
                if f_trial <= f + 1e-4 * alpha * slope:
                    break
                alpha *= 0.5
            w, f = trial, f_trial
            if np.max(np.abs(alpha * step)) <= 1e-13 * (1.0 + np.max(np.abs(w))):
                break
        return w
