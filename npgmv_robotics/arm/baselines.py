"""Baseline controllers with the same interface as NPGMV: the paper's PD and computed torque."""

from __future__ import annotations

from typing import Literal, cast

import numpy as np

from npgmv_robotics.errors import BadArgument, show
from npgmv_robotics.law.linear import MAX_JOINTS, as_gain, sample_time
from npgmv_robotics.loop.interfaces import LinearController, Preview


class PDController:
    """The discrete PD the paper's NPGMV design starts from (section V):

        tau(t) = K_P e(t) + K_D (e(t) - e(t-1)) / Ts,   e = q_d - q,

    i.e. tau = C_PD e with C_PD = K_P + K_D (1 - z^-1)/Ts, the same P_c the NPGMV weighting uses.
    """

    name = "pd"
    preview_samples = 0

    def __init__(self, Kp, Kd, ts: float, n: int | None = None) -> None:
        """Kp, Kd: scalars (with n, the number of joints), per-joint vectors or matrices."""
        size = (
            n
            if n is not None
            else np.asarray(Kp).shape[0]
            if np.ndim(Kp)
            else (np.asarray(Kd).shape[0] if np.ndim(Kd) else None)
        )
        if size is None:
            raise BadArgument("Kp", "scalar gains need n, the number of joints")
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)):
            raise BadArgument("n", f"must be an integer, got {show(size)}")
        if not 1 <= size <= MAX_JOINTS:
            raise BadArgument("n", f"must be in [1, {MAX_JOINTS}] joints, got {size}")
        size = int(size)
        self.Kp, self.Kd, self.ts = (
            as_gain(Kp, size, "Kp"),
            as_gain(Kd, size, "Kd"),
            sample_time(ts),
        )
        self._e_prev: np.ndarray | None = None

    @classmethod
    def for_arm(
        cls,
        robot,
        ts: float,
        Kp: np.ndarray | float = 2000.0,
        Kd: np.ndarray | float = 100.0,
        torque_scale: np.ndarray | Literal["inertia"] | None = "inertia",
        damping: np.ndarray | Literal["urdf"] | None = "urdf",
    ) -> PDController:
        """The PD baseline as the scenario builds it for `robot` (scenario/setup.py
        `build_controller`, controller.type = "pd"): tau = S C_PD e, Kp and Kd acceleration
        gains (1/s^2, 1/s; the scenario's defaults) made torque gains per joint by S = diag
        W_1k^-1 at the reference pose, at rest ("inertia": diag H(q_ref), or of its
        sampled-data form with `damping` modelled, the URDF's by default). torque_scale: n
        values or a diagonal matrix for S of your own; None: S = I, Kp and Kd torque gains
        (fc_scaling = "none")."""
        from npgmv_robotics.arm.controller import _torque_scale, inertia_torque_scale

        n = robot.nv
        ts = sample_time(ts)
        if isinstance(torque_scale, str) and torque_scale == "inertia":
            b_v = robot.damping if isinstance(damping, str) and damping == "urdf" else damping
            torque_scale = inertia_torque_scale(robot, b_v, ts)
        S = _torque_scale(torque_scale, n)
        return cls(S @ as_gain(Kp, n, "Kp"), S @ as_gain(Kd, n, "Kd"), ts)

    def reset(self) -> None:
        """Forget the previous error."""
        self._e_prev = None

    def linearised(self, q_star: np.ndarray) -> LinearController:
        """State e(t-1) = -dq(t-1): tau = -(K_P + K_D/Ts) dq + (K_D/Ts) dq(t-1)."""
        n = self.Kp.shape[0]
        Kd_ts = self.Kd / self.ts
        return LinearController(A=np.zeros((n, n)), B=-np.eye(n), C=-Kd_ts, D=-(self.Kp + Kd_ts))

    def step(self, q_measured: np.ndarray, preview: Preview) -> np.ndarray:
        """tau = K_P e + K_D (e - e(t-1)) / Ts with e = q_d(t) - q (joint coordinates)."""
        e = preview.q[0] - q_measured
        e_prev = e if self._e_prev is None else self._e_prev
        self._e_prev = e
        return self.Kp @ e + self.Kd @ (e - e_prev) / self.ts


class ComputedTorqueController:
    """Computed torque: tau = H(q) (q_dd_d + K_D e_dot + K_P e) + C(q, q_dot) q_dot + g(q)
    (+ B_v q_dot with `damping`, the viscous joint damping of the model, and + F_c tanh(q_dot_d
    / friction_width) with `coulomb_friction`, the Coulomb friction fed forward at the desired
    velocity, as computed torque is usually given it).

    q_dot is the backward difference of the measured joint coordinates (the same information PD
    and NPGMV get); errors are in joint coordinates (`Robot.coordinates`).
    """

    name = "computed_torque"
    preview_samples = 0

    def __init__(
        self,
        robot,
        Kp: np.ndarray,
        Kd: np.ndarray,
        ts: float,
        damping: np.ndarray | Literal["urdf"] | None = "urdf",
        coulomb_friction: np.ndarray | Literal["urdf"] | None = "urdf",
        friction_width: float = 1e-3,
    ) -> None:
        """damping, coulomb_friction: "urdf" (default, as the scenario builds it) the URDF's
        (`Robot.damping`, `Robot.coulomb_friction`); None models none."""
        self.robot, self.ts = robot, sample_time(ts)
        n = robot.nv
        if isinstance(damping, str) and damping == "urdf":
            damping = robot.damping
        if isinstance(coulomb_friction, str) and coulomb_friction == "urdf":
            coulomb_friction = robot.coulomb_friction
        self.damping = _friction("damping", cast("np.ndarray | None", damping), n)
        self.coulomb = _friction("coulomb_friction", cast("np.ndarray | None", coulomb_friction), n)
        if not (isinstance(friction_width, (int, float)) and 0 < friction_width < np.inf):
            raise BadArgument(
                "friction_width", f"must be finite and > 0 rad/s, got {show(friction_width)}"
            )
        self.friction_width = float(friction_width)
        self.Kp, self.Kd = as_gain(Kp, n, "Kp"), as_gain(Kd, n, "Kd")
        self._q_prev: np.ndarray | None = None
        self._estimate = np.zeros(2 * n)

    def reset(self) -> None:
        """Forget the previous measurement."""
        self._q_prev = None

    def estimate(self) -> np.ndarray:
        """[q, q_dot] (2 nv,) the last step acted on: the measured joint coordinates and their
        backward difference (a view, valid until the next step)."""
        return self._estimate

    def linearised(self, q_star: np.ndarray) -> LinearController:
        """About the pose at rest: v = (dq - dq(t-1))/Ts, dtau = -H K_P dq - H K_D v + dg/dq dq
        + B_v v, with H and dg/dq at the pose (H(q) a_ref has no first-order part there)."""
        robot, n = self.robot, self.Kp.shape[0]
        q = robot.configuration(q_star)
        H, dg = robot.mass_matrix(q), robot.gravity_jacobian(q)
        b = np.zeros(n) if self.damping is None else self.damping
        Kv = (H @ self.Kd - np.diag(b)) / self.ts  # dtau = ... - Kv (dq - dq(t-1))
        return LinearController(A=np.zeros((n, n)), B=np.eye(n), C=Kv, D=-H @ self.Kp + dg - Kv)

    def step(self, q_measured: np.ndarray, preview: Preview) -> np.ndarray:
        """The computed torque for the measured joint coordinates and the preview's q_d,
        v_d, a_d at t (velocity by backward difference)."""
        robot = self.robot
        q_prev = q_measured if self._q_prev is None else self._q_prev
        self._q_prev = q_measured
        v = (q_measured - q_prev) / self.ts
        n = v.shape[0]
        self._estimate[:n], self._estimate[n:] = q_measured, v
        e = preview.q[0] - q_measured
        a_ref = preview.a + self.Kd @ (preview.v - v) + self.Kp @ e
        q = robot.configuration(q_measured)
        tau = robot.mass_matrix(q) @ a_ref + robot.nle(q, v)
        if self.damping is not None:
            tau += self.damping * v
        if self.coulomb is not None:
            tau += self.coulomb * np.tanh(preview.v / self.friction_width)
        return tau


def _friction(name: str, value: np.ndarray | None, n: int) -> np.ndarray | None:
    """A per-joint friction coefficient as (n,) values >= 0, or None when absent or all zero."""
    if value is None:
        return None
    value = np.asarray(value, dtype=float)
    if value.shape != (n,) or not np.all(np.isfinite(value)) or np.any(value < 0):
        raise BadArgument(name, f"must be {n} finite values >= 0, got {show(value.tolist())}")
    return value if np.any(value) else None
