"""The nonlinear input subsystem W_1k of an arm: torques to joint accelerations (eq. 47).

    u0 = W_1k(tau) = H(q)^-1 (tau - C(q, q_dot) q_dot - g(q))

evaluated at the linear subsystem's state, which holds q and q_dot. It is affine in tau at a
given state: u0 = G tau + w with G = H(q)^-1 and w = -H(q)^-1 (C(q, q_dot) q_dot + g(q)).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


class ManipulatorInput:
    """W_1k for a Pinocchio arm, read off the linear state x at slices `q_slice` (joint
    coordinates, `Robot.coordinates`) and `v_slice` (joint velocities)."""

    def __init__(self, robot, q_slice: slice, v_slice: slice) -> None:
        self.robot = robot
        self.q_slice, self.v_slice = q_slice, v_slice
        self._model, self._data = robot.model, robot.model.createData()
        self._lower = np.tril(np.ones((robot.nv, robot.nv), dtype=bool), -1)

    def affine_at(self, x_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(G, w) with u0 = G tau + w at the state x_pred (H^-1 from Pinocchio's ABA-based
        computeMinverse, one factorisation per control step)."""
        q, v = self.robot.configuration(x_pred[self.q_slice]), x_pred[self.v_slice]
        G = np.array(pin.computeMinverse(self._model, self._data, q))
        np.copyto(G, G.T, where=self._lower)  # computeMinverse fills the upper triangle
        nle = pin.nonLinearEffects(self._model, self._data, q, v)
        return G, -G @ nle

    def inverse_affine_at(self, x_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H, n) with tau = H u0 + n: eq. (47) itself, H = H(q) (CRBA, symmetrised) and
        n = C(q, q_dot) q_dot + g(q)."""
        q, v = self.robot.configuration(x_pred[self.q_slice]), x_pred[self.v_slice]
        H = pin.crba(self._model, self._data, q)
        np.copyto(H, H.T, where=self._lower)  # CRBA fills the upper triangle
        return H, pin.nonLinearEffects(self._model, self._data, q, v)
