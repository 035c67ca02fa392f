"""The structured arm step behind one interface: the NumPy implementation and the compiled one
(law/compiled.py) compute the same sample of the loop, and the step plan (law/step_plan.py)
says which runs.

One sample, after the first, for a structured design (law/structured.py) on the fused linear
step (law/fused.py) with an input u = H u0 + n that the caller evaluates at x^(t+k|t):

    advance(y, r) -> bool   the fused product: x^(t+k|t) (the views the caller reads q and
                            q_dot from) and b = P_CN (R - C_N A_N x^(t+k|t)) (eqs. 17, 39);
                            False when x^(t+k|t) is not finite
    finish(H, n, g) -> tau  with H (its upper triangle), n = C q_dot + g and g (None without
                            the gravity offset) at x^(t+k|t): the mild damping model (H + B_v
                            Ts/2, n + B_v q_dot), u_bar = g - H d (the estimated disturbance d,
                            if modelled), the structured solve of condition (40), u0 through the
                            torque limit into the fused state, and the commit; returns u(t)
    u0                      u(t)'s u0(t) (the law's, before the torque limit), after `finish`
    reset()                 forget what a run carried over (the compiled warm start)
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
import scipy.linalg
from scipy.linalg import blas

from npgmv_robotics.law.fused import FusedLinearStep
from npgmv_robotics.law.structured import StructuredSolve


class StructuredArmStep(Protocol):
    """The interface of the module docstring."""

    u0: np.ndarray

    def advance(self, y: np.ndarray, r_newest: np.ndarray) -> bool: ...

    def finish(self, H: np.ndarray, n: np.ndarray, g: np.ndarray | None) -> np.ndarray: ...

    def reset(self) -> None: ...


class NumpyStructuredStep:
    """The structured arm step in NumPy and LAPACK (`StructuredSolve.solve`), with the same
    arguments as `CompiledStructuredStep`: offset: u_bar from g (True) or zero; damping:
    (B_v Ts / 2, B_v, q_dot view of x^(t+k|t)) or None; disturbance: the view of x^(t+k|t)
    holding the estimated input disturbance, or None; tau_limit: the torque limit the controller
    knows (inf: none on that joint), or None."""

    def __init__(
        self,
        fused: FusedLinearStep,
        solve: StructuredSolve,
        offset: bool,
        damping: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        disturbance: np.ndarray | None = None,
        tau_limit: np.ndarray | None = None,
    ) -> None:
        self._fused, self._solve, self._b = fused, solve.solve, fused.b
        self._offset = offset
        self._half_ts_B: np.ndarray | None = None
        self._b_v, self._v = np.zeros(0), np.zeros(0)
        if damping is not None:
            half_ts_b, self._b_v, self._v = damping
            self._half_ts_B = np.diag(half_ts_b)
        self._d = disturbance
        self._limit = None if tau_limit is None else np.asarray(tau_limit, float)
        self._inv_limit = None if self._limit is None else 1.0 / self._limit
        self.u0 = np.zeros(solve.m)

    def reset(self) -> None:
        """Nothing carries over from one run to the next here."""

    def advance(self, y: np.ndarray, r_newest: np.ndarray) -> bool:
        """The fused product (module docstring); False for a non-finite x^(t+k|t)."""
        x_pred = self._fused.advance(y, r_newest)
        return math.isfinite(x_pred @ x_pred)  # NaN, inf (or beyond 1e154: diverged anyway)

    def finish(self, H: np.ndarray, n: np.ndarray, g: np.ndarray | None) -> np.ndarray:
        """The solve, the applied u0 and the commit (module docstring); H and n are changed."""
        if self._half_ts_B is not None:  # mild: H_d = H + B_v Ts / 2, n + B_v q_dot
            H += self._half_ts_B
            n += self._b_v * self._v
        u_bar = None
        if self._offset:
            u_bar = g
            if self._d is not None:  # less the torque of the estimated disturbance, H d
                u_bar = u_bar - blas.dsymv(1.0, H, self._d)
        u, u0 = self._solve(H, n, u_bar, self._b)
        self.u0 = u0
        self._fused.commit(self._applied(u, u0, H, n))
        return u

    def _applied(self, tau: np.ndarray, u0: np.ndarray, H: np.ndarray, n: np.ndarray):
        """u0(t) the model believes was applied: through the torque limit the controller knows
        (H u0 = sat(u) - n, from H's upper triangle, when a joint is clipped)."""
        limit = self._limit
        if limit is None:
            return u0
        # |tau / limit| <= 1 as a vector clips nothing: two operations in the common case
        ratio = tau * self._inv_limit
        if ratio @ ratio <= 1.0 or not (np.abs(tau) > limit).any():
            return u0
        applied = np.clip(tau, -limit, limit)
        return scipy.linalg.solve(H, applied - n, assume_a="pos", lower=False)
