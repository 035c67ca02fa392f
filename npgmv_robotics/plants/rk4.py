"""The arm's own Pinocchio model as a plant: eq. (47) with the URDF's joint friction, integrated
by RK4 with the friction taken implicitly.

    H(q) q̈ + C(q, q̇) q̇ + g(q) = τ − B_v q̇ − f_c,   f_c,i = F_c,i sign(q̇_i) while joint i
                                                     slides, |f_c,i| <= F_c,i while it sticks

B_v (N·m·s/rad) is the URDF's `<dynamics damping>` and F_c (N·m) its `<dynamics friction>`
(`urdf_friction=True`, the default), plus `viscous_friction` and `coulomb_friction` on top (model
error: the controller never sees them). Coulomb friction is Coulomb's set-valued law itself, not
a smoothed sign: a joint sticks exactly while the torque on it fits inside ±F_c.

Each substep of length h is one RK4 step of the rigid-body dynamics (`pinocchio.aba`, four calls)
under the torque τ − f, where the friction f is held over the substep at its value at the end of
it, from the backward-Euler velocity v⁺ and Coulomb impulse p:

    (H(q) + h B_v) v⁺ = H(q) v + h (τ − C(q, v) v − g(q)) − p,
    p_i = h F_c,i sign(v⁺_i) where v⁺_i ≠ 0,   |p_i| <= h F_c,i where v⁺_i = 0,

f = B_v v⁺ + p / h. Without Coulomb friction that is one linear solve; with it, p is the
minimiser of a strictly convex quadratic over the box |p_i| <= h F_c,i, found exactly by a finite
active-set method (the sticking joints and the sliding signs, warm-started from the last substep:
`RK4Plant._coulomb_step`), at most `_ACTIVE_SET_ITERATIONS` linear solves. For a scalar joint this
makes the new velocity exactly v⁺: friction of any stiffness decays instead of blowing up
(b h / I = 10 is as stable as 0.01), a joint held by Coulomb friction stays exactly at rest (no
creep), it breaks away when |τ| exceeds F_c, and it comes to rest within a substep of the exact
motion. Without friction the scheme is plain RK4. Mild viscous damping
(h λ_max(H⁻¹ B_v) < `MILD_DAMPING` at the reference pose, Panda's 0.003 N·m·s/rad) stays inside the
RK4 stages, explicit and fourth order, with or without Coulomb friction; stiffer damping is
implicit and held (first order: the xArm wrist of b/I = 1e4 1/s lags by half a substep).

Against the exact stick-slip reference (`npgmv_robotics.plants.stick_slip`, the tests of
tests/test_friction_reference.py, figures in docs/plants.md): no creep while sticking, breakaway
and stick-slip under a slow torque sine to 5e-6 rad on a 0.01 kg·m² link, 5e-4 rad on the wrist.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from npgmv_robotics.plants.base import (
    PlantStopped,
    checked_duration,
    checked_substeps,
    checked_vector,
    per_joint_friction,
)

__all__ = ["RK4Plant", "MILD_DAMPING", "rk4_step"]

MILD_DAMPING = 0.1  # h * lambda_max(H^-1 B_v) below which viscous damping is left explicit
# the most active-set iterations of one substep's Coulomb step (nearly always 1: warm-started;
# a finite method needs at most a few per joint): bounded work whatever the state
_ACTIVE_SET_ITERATIONS = 64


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
        self._mode = np.zeros(nv, dtype=int)  # the Coulomb step's warm start (0 stick, ±1 slide)
        self.t = 0.0
        self.reset(np.array(robot.coordinates(robot.reference_pose()), float), np.zeros(nv))

    def substeps_for(self, duration: float) -> int:
        """The RK4 steps `apply(tau, duration)` takes: `substeps`, whatever the duration."""
        return self.substeps

    @property
    def work_per_substep(self) -> float:
        """Roughly what one substep costs, in `pinocchio.aba` calls (for the scenario's time
        budget): four calls and Python's overhead; with implicit friction a mass matrix, the
        bias forces and a solve besides, and with Coulomb friction a few active-set iterations
        (measured on xarm7 under random torques: about 60)."""
        if self._has_coulomb:
            return 60.0
        return 20.0 if self._has_viscous else 12.0

    # ------------------------------------------------------------------ Plant interface

    def reset(self, q0: np.ndarray, v0: np.ndarray) -> None:
        """Start at joint coordinates q0 and velocities v0 (nv each), plant time 0."""
        theta, v = self._checked("q0", q0), self._checked("v0", v0)
        self._theta, self._v = theta.copy(), v.copy()
        self._q = np.array(self.robot.configuration(theta), dtype=float)
        self._mode = np.where(self.coulomb > 0, 0, 1)
        self.t = 0.0

    def measure(self) -> np.ndarray:
        """The joint coordinates now (nv,), continuous joints accumulated over turns."""
        return self._theta.copy()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) now, joint coordinates and velocities."""
        return self._theta.copy(), self._v.copy()

    def implicit_part(self, duration: float) -> str | None:
        """What of the friction a sample of `duration` s takes implicitly, in words ("Coulomb
        friction", "viscous damping stiff at 0.0005 s substeps"), or None when the sample is
        plain explicit RK4 with any damping inside the stages (plants/rk4_batch.py steps only
        those together)."""
        h = duration / self.substeps_for(duration)
        if self._has_coulomb:
            return "Coulomb friction"
        if self._stiff(h):
            return f"viscous damping stiff at {h:g} s substeps (taken implicitly)"
        return None

    def _stiff(self, h: float) -> bool:
        """Whether viscous damping is taken implicitly at substeps of h s (module docstring)."""
        return self._has_viscous and h * self._lambda_max >= MILD_DAMPING

    def apply(self, tau: np.ndarray, duration: float) -> None:
        """Hold tau (nv,) for `duration` s: `substeps` RK4 steps with implicit friction."""
        tau = self._checked("tau", tau)
        duration = checked_duration(duration)
        h = duration / self.substeps
        q, v = self._q, self._v
        stiff = self._stiff(h)
        for _ in range(self.substeps):
            q, v = self._substep(q, v, tau, h, stiff)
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

    def _substep(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float, stiff: bool):
        """One RK4 step under tau minus the friction held over it (module docstring); the
        viscous damping implicit and held when `stiff`, inside the RK4 stages otherwise."""
        model, data, integ = self._model, self._data, self._integrate
        if stiff or self._has_coulomb:
            tau = tau - self._friction_torque(q, v, tau, h, stiff)
        if self._has_viscous and not stiff:
            b = self.viscous

            def acceleration(q, v, tau):
                return pin.aba(model, data, q, v, tau - b * v)
        else:
            acceleration = functools.partial(pin.aba, model, data)
        return rk4_step(q, v, tau, h, acceleration, integ)

    def _friction_torque(
        self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float, viscous: bool
    ) -> np.ndarray:
        """The friction torque held over the substep: B_v v⁺ (when `viscous`: damping taken
        implicitly) plus the Coulomb impulse over h, at the backward-Euler velocity v⁺."""
        H = np.array(pin.crba(self._model, self._data, q))
        np.copyto(H, H.T, where=self._lower)
        rhs = H @ v + h * (tau - pin.nonLinearEffects(self._model, self._data, q, v))
        K = H + np.diag(h * self.viscous) if self._has_viscous else H
        if not self._has_coulomb:
            return self.viscous * np.linalg.solve(K, rhs)
        w, impulse = self._coulomb_step(K, rhs, h * self.coulomb)
        return (self.viscous * w if viscous else 0.0) + impulse / h

    def _coulomb_step(
        self, K: np.ndarray, rhs: np.ndarray, bound: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The backward-Euler velocity w and Coulomb impulse p of one substep: K w = rhs − p with
        p_i = bound_i sign(w_i) where joint i slides, |p_i| <= bound_i where it sticks (w_i = 0).

        p minimises the strictly convex ½ (rhs − p)ᵀ K⁻¹ (rhs − p) over the box |p_i| <= bound_i
        (its gradient is −w), solved exactly by a primal active-set method: the working set is
        the sliding joints (p at a bound), the others stick (w = 0); each iteration solves that
        set's equations (`_solve_mode`) and either steps to the first bound it crosses (that joint
        slides) or releases the sliding joint whose velocity has the wrong sign (it sticks). The
        objective falls at every change, so no set recurs: finite, exact, and warm-started from
        the last substep's set, which is nearly always right at once. At most
        `_ACTIVE_SET_ITERATIONS` iterations: bounded work whatever the state."""
        dry = bound > 0
        mode = self._mode.copy()
        p: np.ndarray | None = None  # the current feasible impulse (None: not yet chosen)
        w = np.zeros_like(rhs)
        for _ in range(_ACTIVE_SET_ITERATIONS):
            w, trial = _solve_mode(K, rhs, bound, mode)
            over = (mode == 0) & (np.abs(trial) > bound * (1.0 + 1e-12))
            if np.any(over):
                if p is None:  # start: the warm start's impulse clipped into the box
                    p = np.clip(trial, -bound, bound)
                    mode[over] = np.sign(trial[over]).astype(int)
                    continue
                step = trial - p
                alphas = (np.sign(trial[over]) * bound[over] - p[over]) / step[over]
                j = int(np.argmin(alphas))
                p = p + min(max(float(alphas[j]), 0.0), 1.0) * step
                i = int(np.flatnonzero(over)[j])
                mode[i] = 1 if trial[i] > 0 else -1  # it reached its bound: it slides
                p[i] = mode[i] * bound[i]
                continue
            p = trial
            wrong = dry & (mode != 0) & (mode * w < 0)
            if not np.any(wrong):
                self._mode = mode
                return w, p
            i = int(np.argmin(np.where(wrong, mode * w * np.diag(K), np.inf)))
            mode[i] = 0  # slides against its friction: it sticks instead
        self._mode = mode  # not reached in practice: the last feasible impulse
        assert p is not None
        return np.linalg.solve(K, rhs - p), p


def _solve_mode(
    K: np.ndarray, rhs: np.ndarray, bound: np.ndarray, mode: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """w and p for a guess of which joints stick (mode 0: w = 0, p from the equations) and which
    slide (mode ±1: p = ±bound; joints without Coulomb friction slide with p = 0)."""
    slide = mode != 0
    w = np.zeros_like(rhs)
    p = bound * mode
    if np.any(slide):
        w[slide] = np.linalg.solve(K[np.ix_(slide, slide)], rhs[slide] - p[slide])
    p = np.where(slide, p, rhs - K @ w)
    return w, p


def rk4_step(
    q: np.ndarray,
    v: np.ndarray,
    tau: np.ndarray,
    h: float,
    acceleration: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    integrate: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """One classical RK4 step of length h of q_dot = v, v_dot = acceleration(q, v, tau) (eq. 47
    solved for the accelerations), tau held; integrate(q, dv) moves a configuration by dv (q + dv
    for revolute and prismatic joints). The arithmetic of `RK4Plant` and of the batched corners
    (plants/rk4_batch.py: rows of (K, nv) arrays), which therefore agree bit for bit."""
    half = 0.5 * h
    a1 = acceleration(q, v, tau)
    v2 = v + half * a1
    a2 = acceleration(integrate(q, half * v), v2, tau)
    v3 = v + half * a2
    a3 = acceleration(integrate(q, half * v2), v3, tau)
    v4 = v + h * a3
    a4 = acceleration(integrate(q, h * v3), v4, tau)
    sixth = h / 6.0
    return (
        integrate(q, sixth * (v + 2.0 * (v2 + v3) + v4)),
        v + sixth * (a1 + 2.0 * (a2 + a3) + a4),
    )
