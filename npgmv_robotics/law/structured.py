"""The structured solve of condition (40) for m identical decoupled channels (Y = Y_s (x) I_m),
a diagonal weighting F_ck = -diag(d), d > 0, and an input u = H u0 + n with H symmetric
positive definite (an arm: H(q) its inertia). See `NPGMV.control` and docs/theory.md.

With b = P_CN (R - C_N A_N x^(t+k|t)) as N+1 rows of m (P_CN = P_s (x) I_m), condition (40)
for X = [u0(t), ..., u0(t+N)] (m x (N+1)) is the Sylvester equation

    D H X + X Y_s^T = C,   C = b^T + s 1^T,   s = d (u_bar - n)

(u_bar the unpenalised control, zero without an offset). With D^1/2 H D^1/2 = Q diag(mu) Q^T
(one symmetric eigendecomposition of size m) and X = D^1/2 Q Z, row i of Z solves the
upper-triangular system (Y_s + mu_i I) z_i = (Q^T D^-1/2 C)_i, and u0(t) = D^1/2 Q Z[:, 0].

The m shifted systems are solved either as one triangular system I_m (x) Y_s + diag(mu) (x) I
of size m (N+1) (few calls, (m (N+1))^2 / 2 flops) or one system of size N+1 per channel
(m calls, m (N+1)^2 / 2 flops), whichever the size rule `uses_one_triangular_system` says is
cheaper. Neither forms a matrix of size (m (N+1))^2 beyond that rule's small cases.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.linalg import blas, lapack


def uses_one_triangular_system(m: int, n_blocks: int) -> bool:
    """True when one block-diagonal triangular system of size m (N+1) is cheaper than m
    systems of size N+1 (n_blocks = N+1). Measured here with LAPACK's dtrtrs: the block-diagonal
    system costs about 1.15e-4 µs per entry squared, a per-channel solve about 1.07 µs of call
    overhead plus 1.5e-4 µs per entry squared; the rule compares the two."""
    return (m * n_blocks) ** 2 < m * (9300 + 1.3 * n_blocks**2)


class StructuredSolve:
    """The offline data and the work buffers of the structured solve (module docstring).

    `solve(H, n, u_bar, b)` returns (u(t), u0(t)) for b (N+1, m), u = H u0 + n and
    F_ck(u) = -D (u - u_bar) (u_bar None: zero), and writes nothing the caller owns; the
    returned arrays are new each call. H may hold its upper triangle only (as CRBA fills it).
    one_system: force the triangular form (None: `uses_one_triangular_system`).
    """

    def __init__(self, Ys: np.ndarray, d: np.ndarray, one_system: bool | None = None) -> None:
        N1, m = Ys.shape[0], d.size
        self.m, self.n_blocks = m, N1
        self.d = d
        self.Ys = np.ascontiguousarray(Ys, dtype=float)  # upper triangular (N+1) x (N+1)
        self.sqrt_d = np.sqrt(d)
        self.inv_sqrt_d = 1.0 / self.sqrt_d
        self.outer_sqrt_d = np.outer(self.sqrt_d, self.sqrt_d)
        self._s = np.zeros(m)
        self._C = np.zeros((N1, m))  # C^T = b + 1 s^T
        self.one_system = uses_one_triangular_system(m, N1) if one_system is None else one_system
        Ys_diag = np.diag(Ys).copy()
        if self.one_system:
            # I_m (x) Y_s, Fortran-ordered so LAPACK takes it without a copy; its diagonal is
            # rewritten in place with Y_s,jj + mu_i at every step
            self._T = np.asfortranarray(np.kron(np.eye(m), Ys))
            view = self._T.reshape(-1, order="F")[:: m * N1 + 1]
            if not np.shares_memory(view, self._T):
                raise RuntimeError("the diagonal of I_m (x) Y_s is not a view of it")
            self._T_diag = view.reshape(m, N1)
            self._Ys_diag = np.broadcast_to(Ys_diag, (m, N1))
        else:
            self._T = np.asfortranarray(Ys.copy())
            self._T_diag = self._T.reshape(-1, order="F")[:: N1 + 1]
            if not np.shares_memory(self._T_diag, self._T):
                raise RuntimeError("the diagonal of Y_s is not a view of it")
            self._Ys_diag = Ys_diag
        self.solve = self._build_solve()

    def _build_solve(self) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
        """`solve`, with every array and routine it touches bound once (it runs every sample:
        attribute lookups are a good part of its cost at m = 7)."""
        s, C, d, outer, inv_sqrt_d, sqrt_d = (
            self._s,
            self._C,
            self.d,
            self.outer_sqrt_d,
            self.inv_sqrt_d,
            self.sqrt_d,
        )
        T, T_diag, Ys_diag, N1, m = self._T, self._T_diag, self._Ys_diag, self.n_blocks, self.m
        one_system = self.one_system
        z0_buffer = np.empty(m)
        add, subtract, negative, multiply = np.add, np.subtract, np.negative, np.multiply
        dsyev, dtrtrs, dsymv = lapack.dsyev, lapack.dtrtrs, blas.dsymv

        def solve(
            H: np.ndarray, n: np.ndarray, u_bar: np.ndarray | None, b: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray]:
            """(u(t), u0(t)) for b (N+1, m), with u = H u0 + n, F_ck(u) = -D (u - u_bar)."""
            if u_bar is None:
                negative(n, out=s)
            else:
                subtract(u_bar, n, out=s)
            multiply(s, d, out=s)
            mu, Q, info = dsyev(H * outer)
            if info:
                raise np.linalg.LinAlgError("eigendecomposition of the weighted inertia failed")
            add(b, s, out=C)
            rhs = (Q.T * inv_sqrt_d) @ C.T
            if one_system:
                add(Ys_diag, mu[:, None], out=T_diag)
                Z, info = dtrtrs(T, rhs.ravel())
                if info:
                    raise np.linalg.LinAlgError(
                        "singular triangular system in the structured solve"
                    )
                z0 = Z[::N1]
            else:
                z0 = z0_buffer
                for i in range(m):
                    add(Ys_diag, mu[i], out=T_diag)
                    z, info = dtrtrs(T, rhs[i])
                    if info:
                        raise np.linalg.LinAlgError(
                            "singular triangular system in the structured solve"
                        )
                    z0[i] = z[0]
            u0 = sqrt_d * (Q @ z0)
            return dsymv(1.0, H, u0, 1.0, n), u0  # H u0 + n from H's upper triangle

        return solve
