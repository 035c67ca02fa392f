"""The structured NPGMV step compiled: the fused linear product, the structured solve of
condition (40), the u0 believed applied and the commit, in two calls into C per sample.

`CompiledStructuredStep` wraps the kernel of npgmv_robotics/_armstep.c around the buffers of a
`FusedLinearStep` (law/fused.py) and the offline data of a `StructuredSolve`
(law/structured.py); it computes exactly what they compute, in the same order:

    advance(y, r)     s -> M s: x^(t+k|t) and b = P_CN (R - C_N A_N x^(t+k|t)) (eqs. 17, 39);
                      False when x^(t+k|t) is not finite
    finish(H, n, g)   with H (its upper triangle) and n at x^(t+k|t): the mild damping model
                      (H + B_v Ts/2, n + B_v q_dot), u_bar = g - H d (the estimated disturbance
                      d, if modelled; u_bar = 0 without the offset), s = d_w (u_bar - n); the
                      eigendecomposition D^1/2 H D^1/2 = Q diag(mu) Q^T (cyclic Jacobi started
                      from the last step's Q up to 16 joints; LAPACK's dsyev above, or if it does
                      not converge), the m
                      shifted triangular
                      systems (Y_s + mu_i I) z_i = (Q^T D^-1/2 C)_i solved together by one
                      back-substitution, u0 = D^1/2 Q z_0, u = H u0 + n; then u0 through the
                      torque limit (a Cholesky solve of H u0 = sat(u) - n when a joint is
                      clipped) into the fused state, which is committed. Returns u (a new array).

What is left in Python per sample is the call of the kernel and the Pinocchio calls between
`advance` and `finish` (they need x^(t+k|t)). The kernel is an optional part of the install
(setup.py): `available()` says whether it was built (and matches this Python side: its
`ABI_VERSION` is `ABI_VERSION` here; a stale build is refused, `unavailable_reason()` says
why), and without it the controller runs the same step in NumPy (law/structured_step.py, the
same interface). tests/test_compiled.py holds the two to each other.

No Python call can crash the process through the kernel (tests/test_kernel_guards.py): it
copies the design data it reads, requires every buffer it shares with Python to lie in a
bytearray whose export it holds for its life (the fused step's `memory` and this object's own),
and refuses to run on an object whose construction did not complete.
"""

from __future__ import annotations

import warnings
from types import ModuleType

import numpy as np

from npgmv_robotics.law.fused import FusedLinearStep
from npgmv_robotics.law.structured import StructuredSolve

# the interface of npgmv_robotics/_armstep.c this module speaks (the C side's ARMSTEP_ABI_VERSION)
ABI_VERSION = 2

_armstep: ModuleType | None
_unavailable = ""
try:
    from npgmv_robotics import _armstep  # type: ignore[no-redef]
except ImportError:  # built without a C compiler: the NumPy step runs instead
    _armstep = None
    _unavailable = "npgmv_robotics._armstep was not built (no C compiler at install)"
else:
    _found = getattr(_armstep, "ABI_VERSION", None)
    if _found != ABI_VERSION:  # a stale build beside newer Python code: refused
        _unavailable = (
            f"npgmv_robotics._armstep ({getattr(_armstep, '__file__', '?')}) is a stale build: its ABI_VERSION is "
            f"{_found}, this package needs {ABI_VERSION}; rebuild it (pip install -e . or "
            "python3 setup.py build_ext --inplace); the NumPy step runs meanwhile"
        )
        warnings.warn(_unavailable, RuntimeWarning, stacklevel=2)
        _armstep = None


def available() -> bool:
    """True when the compiled kernel was built with the package and matches it."""
    return _armstep is not None


def unavailable_reason() -> str:
    """Why `available()` is False, in one line ("" when it is True)."""
    return _unavailable


class CompiledStructuredStep:
    """The kernel for one controller (module docstring), a `StructuredArmStep`
    (law/structured_step.py). Writes only the buffers of `fused`, its own `tau` and `u0` (the
    law's u0(t), before the torque limit), which stay in place.

    offset: u_bar from g (True) or zero; damping: (B_v Ts / 2, B_v, q_dot view of x^(t+k|t))
    or None; disturbance: the view of x^(t+k|t) holding the estimated input disturbance, or
    None; tau_limit: the torque limit the controller knows (inf: none on that joint), or None.
    """

    def __init__(
        self,
        fused: FusedLinearStep,
        solve: StructuredSolve,
        offset: bool,
        damping: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        disturbance: np.ndarray | None = None,
        tau_limit: np.ndarray | None = None,
    ) -> None:
        if _armstep is None:
            raise RuntimeError(f"the compiled kernel is not available: {_unavailable}")
        m = solve.m
        self._memory = bytearray(16 * m)  # tau and u0, held by the kernel (module docstring)
        own = np.frombuffer(self._memory, dtype=float)
        self.tau, self.u0 = own[:m], own[m:]
        buffers = fused.buffers()
        half_ts_b, b_v, v = (None, None, None) if damping is None else damping
        self._kernel = _armstep.ArmStep(
            **buffers,
            Ys=solve.Ys,
            d=solve.d,
            sqrt_d=solve.sqrt_d,
            inv_sqrt_d=solve.inv_sqrt_d,
            half_ts_b=half_ts_b,
            b_v=b_v,
            v=v,
            disturbance=disturbance,
            tau_limit=tau_limit,
            tau=self.tau,
            u0=self.u0,
            memory=(fused.memory, self._memory),
            channels=fused.channels,
            offset=offset,
        )
        self.advance = self._kernel.advance
        self.finish = self._kernel.finish

    def reset(self) -> None:
        """Forget the warm start of the eigendecomposition (the next `finish` starts it from
        the identity), so that a run repeated from the start is the same to the last bit."""
        self._kernel.reset()

    def eigensolves(self) -> tuple[int, int]:
        """(warm, cold): the steps so far whose eigendecomposition was the warm-started Jacobi,
        and those that took LAPACK's dsyev (every step above 16 joints, and any where Jacobi did
        not converge)."""
        warm, cold = self._kernel.eigensolves()
        return int(warm), int(cold)
