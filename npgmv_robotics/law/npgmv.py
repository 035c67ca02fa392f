"""The NPGMV controller of Grimble & Majecki (Theorem 4.1), for any linear subsystem (eqs. 2-3)
driven through a nonlinear input subsystem W_1k.

Offline (constructor): C_N A_N and V_N (eq. 7), the factor Y of eq. (20), P_CN and F_CN^0
(Theorem 3.1), C_phi (eq. 39) and the k-step predictor (eqs. 9-10).

Online (`future_controls`): the optimality condition (33)/(40),

    P_CN (R - C_N A_N x^(t+k|t)) - Y U^0 + F_Ck,N U = 0,   U^0 = W_1k,N(U),

with W_1k frozen at the predicted state x^(t+k|t) (the state at which u(t) acts), so that
U^0 = G U + w is affine in U. Y is upper triangular, so the (N+1)-block system is block upper
triangular and is solved by block back-substitution from u(t+N) down to u(t): N+1 solves of
size m. The first block is applied (eq. 44). Designs with m identical decoupled channels take
the structured solve of law/structured.py instead and never form the (m(N+1))^2 matrices unless
asked for them (`Y`, `P_CN`, `F_CN0`, `V_N` are then built on first use). See docs/theory.md.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, cast

import numpy as np
import scipy.linalg
from scipy.linalg import lapack

from npgmv_robotics.errors import BadArgument, show
from npgmv_robotics.law.estimation import KStepPredictor
from npgmv_robotics.law.linear import LinearSubsystem, as_matrix
from npgmv_robotics.law.step_plan import StepFacts, plan_step
from npgmv_robotics.law.structured import StructuredSolve

MAX_STACKED_SIZE = 20_000  # m (N+1): the dense design matrices are its square
MAX_DESIGN_BYTES = 2 * 1024**3  # what the offline design may allocate


def design_bytes(n_blocks: int, size: int, per_channel: bool, coupled: bool) -> float:
    """About the bytes the offline design holds: 14 single-channel (N+1)^2 matrices when the
    channels are identical (per_channel), else 8 dense (m(N+1))^2 ones; an input coupling adds
    4 dense ones (its Kronecker products and the coupled Y)."""
    floats = 14.0 * n_blocks**2 if per_channel else 8.0 * size**2
    if coupled:
        floats += 4.0 * size**2
    return 8.0 * floats


def _scalar_channels(markov: list[np.ndarray], m: int, p: int) -> np.ndarray | None:
    """The scalar Markov parameters when every one is a multiple of I_m (p = m identical,
    decoupled channels), to 1e-12 of the largest; None otherwise."""
    if p != m:
        return None
    scale = max((float(np.abs(M).max()) for M in markov), default=0.0)
    if scale == 0.0:
        return None
    tol = 1e-12 * scale
    values = np.empty(len(markov))
    for k, M in enumerate(markov):
        d = np.diag(M)
        if np.abs(M - np.diag(d)).max() > tol or np.ptp(d) > tol:
            return None
        values[k] = d.mean()
    return values


class PlantInput(Protocol):
    """The nonlinear input subsystem W_1k: u -> u0, as an affine map at a given linear state.

    An input may also offer `inverse_affine_at(x_pred) -> (H, n)` with u = H u0 + n and H
    symmetric positive definite (an arm: u0 = H^-1 (tau - n)); `NPGMV.control` then uses the
    structured solve.

    An input whose bias grows with the accumulated earlier inputs (viscous friction on a velocity
    that integrates u0) says so with an attribute `input_coupling` K (m x m): over the horizon
    u(t+j) = H u0(t+j) + n + K (u0(t) + ... + u0(t+j-1)), W_1k,N evaluated along the predicted
    trajectory instead of frozen (for an arm with damping B_v, K = B_v Ts).
    """

    def affine_at(self, x_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(G, w) such that u0 = G u + w at the linear state x_pred."""
        ...


class _InvertiblePlantInput(PlantInput, Protocol):
    """A `PlantInput` that also offers `inverse_affine_at` (u = H u0 + n)."""

    def inverse_affine_at(self, x_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def controllable_subspace(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """An orthonormal basis (n, r) of the states reachable from B (block Arnoldi with
    re-orthogonalisation: better conditioned than the controllability matrix)."""
    n = A.shape[0]
    basis = np.zeros((n, 0))
    block = B
    for _ in range(n):
        block = block - basis @ (basis.T @ block)
        block = block - basis @ (basis.T @ block)
        U, sv, _ = np.linalg.svd(block, full_matrices=False)
        new = U[:, sv > tol * max(1.0, np.abs(B).max())]
        if not new.shape[1]:
            break
        basis = np.hstack([basis, new])
        block = A @ new
    return basis


def relative_degree(linear: LinearSubsystem) -> int:
    """The smallest d >= 0 whose Markov parameter (E for d = 0, C A^(d-1) B) is non-zero."""
    if np.any(linear.E):
        return 0
    AiB = linear.B
    for d in range(1, linear.n_states + 1):
        if np.any(np.abs(linear.C @ AiB) > 1e-14 * max(1.0, np.abs(linear.C).max())):
            return d
        AiB = linear.A @ AiB
    raise BadArgument(
        "linear",
        "the input u0 never reaches the weighted output (all Markov "
        "parameters are zero): V_N = 0 in eq. (7)",
    )


class NPGMV:
    """Nonlinear Predictive GMV control law (Theorem 4.1, eqs. 40-46).

    Parameters
    ----------
    linear : the linear subsystem (weighted output y_p = C x + E u0(t-k), eq. 5).
    horizon : N >= 0; N = 0 is the NGMV controller.
    lam : lambda_j of the GPC cost (13): a scalar or N+1 values (Lambda_N^2 = diag(lambda_j^2)).
    Fc : the control weighting F_ck: an m x m matrix, a callable u -> F_ck(u) (nonlinear weighting,
        solved by Newton's method per block), or None for zero.
    plant_input : W_1k as a `PlantInput`; None is the identity (a linear plant, u0 = u).
    control_offset : x -> u_bar: with a matrix Fc, the weighting becomes the affine, state-dependent
        F_ck(u) = Fc (u - u_bar(x^(t+k|t))), a nonlinear weighting in the sense of eq. (25) that
        leaves u_bar unpenalised (for an arm in gravity u_bar = g(q): no steady-state offset).
    saturation : (u_max, kappa): the weighting knows the actuator limit |u| <= u_max (anti-windup,
        the paper's ref. [15]): F_ck(u) = Fc (u - u_bar) + kappa Fc (u - sat(u)), steep beyond the
        limit, so the law plans controls that respect it. Solved per block by Newton's method.

    A strictly proper model (E = 0) would give V_N an all-zero leading block row, so that u0(t)
    is not seen by the first predicted output. The controller then predicts from
    t+k+d (d the relative degree): the model's output is replaced by y(t+d) = C A^d x(t) +
    C A^(d-1) B u0(t-k), and `preview_offset` = k + d tells which reference samples it needs:
    references[i] = r_p(t + preview_offset + i), i = 0..N.

    The factor Y of eq. (20) is the upper-triangular Y = L^T of the Cholesky factor L of
    V_N^T V_N + Lambda_N^2. With F_ck != 0 the choice of factor matters: a lower-triangular factor
    with Lambda = 0 gives Y = V_N, P_CN = I and collapses the law to N = 0.
    """

    def __init__(
        self,
        linear: LinearSubsystem,
        horizon: int,
        lam: float | Sequence[float] = 0.0,
        Fc: np.ndarray | Callable[[np.ndarray], np.ndarray] | None = None,
        plant_input: PlantInput | None = None,
        control_offset: Callable[[np.ndarray], np.ndarray] | None = None,
        saturation: tuple[np.ndarray, float] | None = None,
    ) -> None:
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 0:
            raise BadArgument("horizon", f"must be an integer >= 0, got {horizon!r}")
        self.linear = linear
        self.horizon = N = int(horizon)
        m, p = linear.n_inputs, linear.n_outputs
        if (N + 1) * max(m, p) > MAX_STACKED_SIZE:
            raise BadArgument(
                "horizon",
                f"N = {N} stacks {(N + 1) * max(m, p)} "
                f"values (N+1 blocks of {max(m, p)}); the limit is "
                f"{MAX_STACKED_SIZE}",
            )
        self.n_inputs, self.n_outputs = m, p
        self.delay = linear.delay
        self.lead = relative_degree(linear)
        self.preview_offset = self.delay + self.lead
        A, B = linear.A, linear.B
        Ad = np.linalg.matrix_power(A, self.lead)
        C_out = linear.C @ Ad
        E_out = (
            linear.E if self.lead == 0 else linear.C @ np.linalg.matrix_power(A, self.lead - 1) @ B
        )

        # eq. (7): C_N A_N = [C; C A; ...; C A^N], V_N block lower triangular Toeplitz
        CA = [C_out]
        for _ in range(N):
            CA.append(CA[-1] @ A)
        self.CNAN = np.vstack(CA)
        self._markov = [E_out] + [CA[i] @ B for i in range(N)]  # E, C B, C A B, ...

        lam_arr = (
            np.broadcast_to(np.asarray(lam, dtype=float), (N + 1,))
            if np.ndim(lam) == 0
            else np.asarray(lam, dtype=float)
        )
        if lam_arr.shape != (N + 1,) or not np.all(np.isfinite(lam_arr)):
            raise BadArgument(
                "lam",
                f"must be a finite scalar or {N + 1} values "
                f"(one per step of the horizon), got {lam!r}",
            )
        self._lam = lam_arr

        # eq. (20): Y^T Y = V_N^T V_N + Lambda_N^2, Y = L^T upper triangular. With m identical
        # decoupled channels (every Markov parameter a multiple of I_m: one double integrator per
        # joint with the same weighting) V_N = V_s (x) I_m, and the factor is built from the
        # single-channel problem, Y = Y_s (x) I_m exactly, rather than detected afterwards in a
        # factor that carries round-off; the dense matrices are then built only when asked for.
        self._dense: dict[str, np.ndarray] = {}
        scalar = _scalar_channels(self._markov, m, p)
        coupled = N > 0 and getattr(plant_input, "input_coupling", None) is not None
        need = design_bytes(N + 1, (N + 1) * max(m, p), scalar is not None, coupled)
        if need > MAX_DESIGN_BYTES:  # before anything of that size is allocated
            raise BadArgument(
                "horizon",
                f"N = {N} with {m} inputs needs about {need / 1024**3:.3g} GiB for the "
                f"design; the limit is {MAX_DESIGN_BYTES / 1024**3:g} GiB",
            )
        self._Ys: np.ndarray | None = None
        self._Ps: np.ndarray | None = None
        self._Fs0: np.ndarray | None = None
        if scalar is not None:
            Vs = np.zeros((N + 1, N + 1))
            for i in range(N + 1):
                Vs[i, : i + 1] = scalar[i::-1]
            L = self._factor(Vs.T @ Vs + np.diag(lam_arr**2), lam_arr, N)
            self._Ys = L.T
            self._Vs = Vs
            # Theorem 3.1 per channel: P_s = Y_s^-T V_s^T, F_s^0 = -Y_s^-T Lambda^2
            self._Ps = scipy.linalg.solve_triangular(L, Vs.T, lower=True)
            self._Fs0 = -scipy.linalg.solve_triangular(L, np.diag(lam_arr**2), lower=True)
        else:
            V = self.V_N
            L = self._factor(V.T @ V + self.Lambda2, lam_arr, N)
            self._dense["Y"] = L.T
            # Theorem 3.1: P_CN = Y^-T V_N^T, F_CN^0 = -Y^-T Lambda_N^2
            self._dense["P_CN"] = scipy.linalg.solve_triangular(L, V.T, lower=True)
            self._dense["F_CN0"] = -scipy.linalg.solve_triangular(L, self.Lambda2, lower=True)
        self.predictor = KStepPredictor(linear)

        self.plant_input = plant_input
        self.control_offset = control_offset
        self._Fc_callable = callable(Fc)
        if (control_offset is not None or saturation is not None) and (
            Fc is None or self._Fc_callable
        ):
            raise BadArgument("Fc", "a control offset or saturation needs Fc as a matrix")
        self.saturation: tuple[np.ndarray, float] | None = None
        if saturation is not None:
            u_max, kappa = saturation
            u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (m,)).copy()
            if np.any(~(u_max > 0)) or not (np.isfinite(kappa) and kappa >= 0):
                raise BadArgument("saturation", "needs limits > 0 and a gain >= 0")
            self.saturation = (u_max, float(kappa))
        # an (m, m) matrix, or a callable u -> F_ck(u) when self._Fc_callable
        self.Fc: Any
        if Fc is None:
            self.Fc = np.zeros((m, m))
        elif self._Fc_callable:
            self.Fc = Fc
        else:
            self.Fc = as_matrix(Fc, m, m, "Fc")
        # W_1k,N along the horizon: U = M U0 + 1 (x) n, M = I (x) H + S (x) K (S: strictly lower
        # triangular ones); condition (40) is then (Y - F M) U0 = b + F (1 (x) (n - u_bar))
        coupling = None if plant_input is None else getattr(plant_input, "input_coupling", None)
        self.input_coupling = None
        if coupling is not None and N > 0:
            if self._Fc_callable:
                raise BadArgument("Fc", "an input coupling needs Fc as a matrix")
            K = as_matrix(coupling, m, m, "input_coupling")
            self.input_coupling = K
            lower = np.tril(np.ones((N + 1, N + 1)), -1)
            self._SK = np.kron(lower, K)
            self._coupled_const = self.Y - np.kron(lower, self.Fc @ K)
            self._FcN = np.kron(np.eye(N + 1), self.Fc)  # the saturating weighting's, offline
        self.last_U0: np.ndarray | None = None
        self.last_affine: tuple[np.ndarray | None, np.ndarray | None] | None = None
        self.last_inverse: tuple[np.ndarray, np.ndarray] | None = None
        self._inverse_at: np.ndarray | None = None
        self._facts = self._step_facts()
        self.plan = plan_step(self._facts)  # law/step_plan.py: the one place it is decided
        self._kron = self._kronecker_structure()

    @staticmethod
    def _factor(YtY: np.ndarray, lam_arr: np.ndarray, N: int) -> np.ndarray:
        """The Cholesky factor L of Y^T Y (eq. 20), refused in one line when numerically
        singular (LAPACK's reciprocal condition estimate from the factor, O(n^2))."""
        try:
            L = np.linalg.cholesky(YtY)
        except np.linalg.LinAlgError:
            L = None
        rcond = 0.0
        if L is not None and np.all(np.isfinite(L)):
            rcond, info = lapack.dpocon(L, np.abs(YtY).sum(axis=0).max(), uplo="L")
            rcond = rcond if info == 0 else 0.0
        if L is None or rcond < 1e-14:
            key = "horizon" if np.all(lam_arr == 0) and N > 0 else "lam"
            raise BadArgument(
                key,
                f"V_N^T V_N + Lambda_N^2 (eq. 20) is numerically singular "
                f"(reciprocal condition {rcond:.2g} < 1e-14) at N = {N}: give "
                "lam > 0, a shorter horizon, or a model whose input "
                "reaches the weighted output",
            )
        return L

    def _step_facts(self) -> StepFacts:
        """The law's facts for the step plan (law/step_plan.py)."""
        diagonal = False
        if not self._Fc_callable:
            d = -np.diag(self.Fc)
            diagonal = not np.any(self.Fc - np.diag(np.diag(self.Fc))) and bool(np.all(d > 0))
        return StepFacts(
            identical_channels=self._Ys is not None and self._Ps is not None,
            negative_diagonal_fc=diagonal,
            m=self.n_inputs,
            n_blocks=self.horizon + 1,
            nonlinear_fc=self._Fc_callable,
            saturation_aware=self.saturation is not None,
            coupled_input=self.input_coupling is not None,
            invertible_input=hasattr(self.plant_input, "inverse_affine_at"),
        )

    @property
    def step_facts(self) -> StepFacts:
        """The facts of this design that decide its step plan (a controller adds its own)."""
        return self._facts

    def _kronecker_structure(self) -> StructuredSolve | None:
        """The structure `control` exploits when the step plan says so (`plan_step`: identical
        decoupled channels, Y = Y_s (x) I_m built so in __init__, a negative diagonal F_ck and an
        input with `inverse_affine_at`)."""
        if not self.plan.structured or self._Ys is None:
            return None
        return StructuredSolve(self._Ys, -np.diag(self.Fc))

    # ------------------------------------------------- the dense design, built on first use
    def _dense_matrix(self, name: str) -> np.ndarray:
        """Y, P_CN, F_CN0, V_N or Lambda2 as dense (m(N+1))-sized matrices: formed in __init__
        for a general design, and on first use (from the single-channel factors) for a
        structured one, whose online step never needs them."""
        M = self._dense.get(name)
        if M is not None:
            return M
        N1, m, p = self.horizon + 1, self.n_inputs, self.n_outputs
        if name == "V_N":
            M = np.zeros((N1 * p, N1 * m))
            for i in range(N1):
                for j in range(i + 1):
                    M[i * p : (i + 1) * p, j * m : (j + 1) * m] = self._markov[i - j]
        elif name == "Lambda2":
            M = np.kron(np.diag(self._lam**2), np.eye(m))
        else:  # structured: the single-channel factors exist
            factor = {"Y": self._Ys, "P_CN": self._Ps, "F_CN0": self._Fs0}[name]
            if factor is None:
                raise RuntimeError(f"{name}: the single-channel factor was not built")
            M = np.kron(factor, np.eye(m))
        self._dense[name] = M
        return M

    @property
    def Y(self) -> np.ndarray:
        """The upper-triangular factor of eq. (20), (m(N+1), m(N+1))."""
        return self._dense_matrix("Y")

    @property
    def P_CN(self) -> np.ndarray:
        """P_CN = Y^-T V_N^T (Theorem 3.1)."""
        return self._dense_matrix("P_CN")

    @property
    def F_CN0(self) -> np.ndarray:
        """F_CN^0 = -Y^-T Lambda_N^2 (Theorem 3.1)."""
        return self._dense_matrix("F_CN0")

    @property
    def V_N(self) -> np.ndarray:
        """The block lower-triangular Toeplitz matrix of Markov parameters (eq. 7)."""
        return self._dense_matrix("V_N")

    @property
    def Lambda2(self) -> np.ndarray:
        """Lambda_N^2 = diag(lambda_j^2) (x) I_m (eq. 13)."""
        return self._dense_matrix("Lambda2")

    @property
    def C_phi(self) -> np.ndarray:
        """C_phi = P_CN C_N A_N (eq. 39), (m(N+1), n_states)."""
        C = self._dense.get("C_phi")
        if C is None:
            if self._Ps is not None:  # (P_s (x) I) C_N A_N, block by block
                N1, p = self.horizon + 1, self.n_outputs
                blocks = self.CNAN.reshape(N1, p * self.linear.n_states)
                C = (self._Ps @ blocks).reshape(N1 * p, -1)
            else:
                C = self.P_CN @ self.CNAN
            self._dense["C_phi"] = C
        return C

    def _first_block_C_phi(self) -> np.ndarray:
        """The first block row of C_phi (m x n_states), from the single-channel factor when the
        design has one (no dense C_phi formed)."""
        if self._Ps is None:
            return self.C_phi[: self.n_inputs]
        N1, p = self.horizon + 1, self.n_outputs
        return (self._Ps[0] @ self.CNAN.reshape(N1, -1)).reshape(p, -1)

    def _first_block_Y(self) -> np.ndarray:
        """Y_1, the first diagonal block of Y (m x m)."""
        if self._Ys is not None:
            return self._Ys[0, 0] * np.eye(self.n_inputs)
        return self.Y[: self.n_inputs, : self.n_inputs]

    @property
    def structured_solve(self) -> StructuredSolve | None:
        """The structured solve `control_at` uses for this design, or None (general path)."""
        return self._kron

    @property
    def is_structured(self) -> bool:
        """True when `control` uses the structured solve (see `_kronecker_structure`)."""
        return self._kron is not None

    @property
    def solve_path(self) -> str:
        """How `control` solves condition (40) for this design, in words (analyze, bench)."""
        return self.plan.describe()

    def record_u0(self, u0: np.ndarray) -> None:
        """Record u0(t), the first block of U^0, of a sample solved outside `control` (the arm's
        structured step, law/structured_step.py) as `last_U0` ((1, m): a view of u0)."""
        self.last_U0 = u0.reshape(1, -1)

    # ------------------------------------------------------------------ online
    def control(
        self, x_hat: np.ndarray, references: np.ndarray, past_u0: np.ndarray | None = None
    ) -> np.ndarray:
        """u(t), the first block of the solution of condition (40) (eq. 44); equal to
        `future_controls(...)[0]`, and cheaper when the design is structured
        (law/structured.py: one eigendecomposition of size m and triangular solves).

        x_hat: x^(t|t); references: (N+1, p) weighted references r_p(t+preview_offset+i);
        past_u0: (k, m) last k values of u0, oldest first (eq. 9).
        """
        x_hat, references, past = self._checked(x_hat, references, past_u0)
        x_pred = self.predictor.predict(x_hat, past) if self.delay else x_hat
        return self.control_at(x_pred, self.weighted_error_term(x_pred, references))

    def _checked(
        self, x_hat: np.ndarray, references: np.ndarray, past_u0: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The arguments of `control` and `future_controls` as float arrays of their shapes,
        finite (a NaN state would give NaN controls); one BadArgument naming the first that is
        not. Float arrays of the right shape (the controller's own calls) cost a finiteness
        check each."""
        N1, m = self.horizon + 1, self.n_inputs
        past = np.zeros((self.delay, m)) if past_u0 is None else past_u0
        wanted = (
            ("x_hat", x_hat, (self.linear.A.shape[0],)),
            ("references", references, (N1, self.n_outputs)),
            ("past_u0", past, (self.delay, m)),
        )
        out = []
        for name, value, shape in wanted:
            if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape:
                array = value
            else:
                try:
                    raw = np.asarray(value)
                except (TypeError, ValueError):
                    raw = np.asarray(None, dtype=object)
                if raw.dtype.kind not in "iuf":  # not bool, complex (a cast drops it), objects
                    raise BadArgument(name, f"must be real numbers, got {show(value)}")
                array = raw.astype(float, copy=False)
                if name == "references" and array.size == N1 * self.n_outputs:
                    array = array.reshape(shape)
                if array.shape != shape:
                    raise BadArgument(name, f"must be {shape} finite values, got {show(value)}")
            if not np.isfinite(array).all():
                raise BadArgument(name, f"must be {shape} finite values, got {show(value)}")
            out.append(array)
        return out[0], out[1], out[2]

    def control_at(self, x_pred: np.ndarray, b: np.ndarray) -> np.ndarray:
        """u(t) from the predicted state x^(t+k|t) and b = P_CN (R - C_N A_N x^(t+k|t))
        (eqs. 17, 39; N+1 blocks of m, any shape): the online step after the linear part
        (law/fused.py computes both in one product)."""
        S = self._kron
        if S is None:
            return self._general_controls(x_pred, b.reshape(-1))[0]
        # S is not None: the input has inverse_affine_at (_kronecker_structure)
        H, n = cast(_InvertiblePlantInput, self.plant_input).inverse_affine_at(x_pred)
        self.last_inverse = (H, n)
        u_bar = None
        if self.control_offset is not None:
            self._inverse_at = x_pred  # the offset may reuse (H, n): `inverse_at`
            u_bar = self.control_offset(x_pred)
            self._inverse_at = None
        u, u0 = S.solve(H, n, u_bar, b.reshape(self.horizon + 1, self.n_inputs))
        self.last_U0 = u0[None, :]
        return u

    def has_channel_factors(self, c: int) -> bool:
        """True when the design was built from one of c identical channels (P_s, Y_s)."""
        return c == 1 or (self._Ps is not None and c == self.n_inputs)

    def channel_P_CN(self, c: int) -> np.ndarray:
        """P_CN for one of c identical channels: P_s when c is the number of inputs of a design
        built per channel, P_CN itself for c = 1."""
        if not self.has_channel_factors(c):
            raise BadArgument("c", f"the design is not {c} identical channels")
        return self.P_CN if c == 1 else cast(np.ndarray, self._Ps)

    def inverse_at(self, x_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(H, n) of u = H u0 + n as the structured solve evaluated it at this very x_pred, for a
        control offset called from within that solve (the arm's disturbance model needs H there:
        it is not evaluated twice); None anywhere else."""
        return self.last_inverse if x_pred is self._inverse_at else None

    def weighted_error_term(self, x_pred: np.ndarray, references: np.ndarray) -> np.ndarray:
        """b = P_CN (R - C_N A_N x^(t+k|t)) = P_CN R - C_phi x^(t+k|t)  (eqs. 17, 39), flat;
        with the single-channel factor P_s when the design has one."""
        N1, p = self.horizon + 1, self.n_outputs
        E = np.asarray(references, float).reshape(N1, p) - (self.CNAN @ x_pred).reshape(N1, p)
        if self._Ps is not None:
            return (self._Ps @ E).ravel()
        return self.P_CN @ E.ravel()

    def future_controls(
        self, x_hat: np.ndarray, references: np.ndarray, past_u0: np.ndarray | None = None
    ) -> np.ndarray:
        """U_t,N of shape (N+1, m) satisfying condition (40); row 0 is u(t) (eq. 44).

        x_hat: x^(t|t); references: (N+1, p) weighted references r_p(t+preview_offset+i);
        past_u0: (k, m) last k values of u0, oldest first (eq. 9).
        """
        x_hat, references, past = self._checked(x_hat, references, past_u0)
        x_pred = self.predictor.predict(x_hat, past)
        return self._general_controls(x_pred, self.weighted_error_term(x_pred, references))

    def _general_controls(self, x_pred: np.ndarray, b: np.ndarray) -> np.ndarray:
        """U_t,N from x^(t+k|t) and b = P_CN (R - C_N A_N x^(t+k|t)): block back-substitution
        (Y block upper triangular), or the coupled solve."""
        N, m = self.horizon, self.n_inputs
        self.last_inverse = None
        coupled = self.input_coupling is not None
        plant_input = self.plant_input
        G: np.ndarray | None = None
        w: np.ndarray | None = None
        if plant_input is not None:
            if coupled and hasattr(plant_input, "inverse_affine_at"):
                # the coupled solve needs u = H u0 + n only: one evaluation of W_1k^-1
                self.last_inverse = plant_input.inverse_affine_at(x_pred)
            else:
                G, w = plant_input.affine_at(x_pred)
        self.last_affine = (G, w)
        if self.control_offset is not None:  # F_ck(u) = Fc (u - u_bar): move Fc u_bar to the right
            self._inverse_at = x_pred if self.last_inverse is not None else None
            u_bar = self.control_offset(x_pred)
            self._inverse_at = None
            b = b - np.tile(self.Fc @ u_bar, N + 1)
        if coupled:
            return self._coupled_controls(x_pred, b, G, w)
        Y = self.Y
        U = np.empty((N + 1, m))
        U0 = np.empty((N + 1) * m)
        for i in range(N, -1, -1):
            rows = slice(i * m, (i + 1) * m)
            c = b[rows] - Y[rows, (i + 1) * m :] @ U0[(i + 1) * m :]
            u = self._solve_block(Y[rows, rows], G, w, c)
            U[i] = u
            U0[i * m : (i + 1) * m] = u if G is None else G @ u + w
        self.last_U0 = U0.reshape(N + 1, m)
        return U

    def _coupled_controls(
        self, x_pred: np.ndarray, b: np.ndarray, G: np.ndarray | None, w: np.ndarray | None
    ) -> np.ndarray:
        """Condition (40) with W_1k,N along the horizon (`input_coupling`), all N+1 blocks at
        once: (Y - F M) U0 = b + F (1 (x) n), F = I (x) Fc, one dense solve of size m(N+1);
        with a saturation-aware weighting, semi-smooth Newton from that solution."""
        N1, m = self.horizon + 1, self.n_inputs
        if self.last_inverse is not None:  # evaluated by _general_controls
            H, n = self.last_inverse
        else:
            if G is None or w is None:  # an input coupling comes with a plant_input
                raise RuntimeError("the coupled solve needs W_1k (a plant_input)")
            H = np.linalg.inv(G)
            n = -H @ w
            self.last_inverse = (H, n)
        A = self._coupled_const.copy()
        # the N+1 diagonal blocks of A, as one (N+1, m, m) view: A_jj -= Fc H for every j
        row, col = A.strides
        blocks = np.lib.stride_tricks.as_strided(
            A, shape=(N1, m, m), strides=(m * (row + col), row, col), writeable=True
        )
        blocks -= self.Fc @ H
        rhs = (b.reshape(N1, m) + self.Fc @ n).ravel()
        U0 = np.linalg.solve(A, rhs)

        def controls(U0):
            return (U0.reshape(N1, m) @ H.T + (self._SK @ U0).reshape(N1, m) + n).ravel()

        if self.saturation is not None:
            u_max, kappa = self.saturation
            limit = np.tile(u_max, N1)
            FcN = self._FcN
            M = np.kron(np.eye(N1), H) + self._SK
            for _ in range(50):
                U = controls(U0)
                r = A @ U0 - rhs - kappa * FcN @ (U - np.clip(U, -limit, limit))
                if np.linalg.norm(r) <= 1e-12 * max(1.0, float(np.linalg.norm(rhs))):
                    break
                active = (np.abs(U) > limit).astype(float)
                U0 = U0 - np.linalg.solve(A - kappa * FcN @ (active[:, None] * M), r)
        self.last_U0 = U0.reshape(N1, m)
        return controls(U0).reshape(N1, m)

    def _solve_block(
        self, Yii: np.ndarray, G: np.ndarray | None, w: np.ndarray | None, c: np.ndarray
    ) -> np.ndarray:
        """Solve Y_ii W_1k(u) - F_ck(u) = c for one block u (m,)."""
        YG = Yii if G is None else Yii @ G
        rhs = c if w is None else c - Yii @ w
        if not self._Fc_callable:
            u = np.linalg.solve(YG - self.Fc, rhs)
            return u if self.saturation is None else self._solve_saturated_block(YG, rhs, u)
        u = np.linalg.solve(YG - self._fc_jacobian(np.zeros(self.n_inputs)), rhs)
        for _ in range(50):
            r = YG @ u - self.Fc(u) - rhs
            if np.linalg.norm(r) <= 1e-12 * max(1.0, float(np.linalg.norm(rhs))):
                break
            u = u - np.linalg.solve(YG - self._fc_jacobian(u), r)
        return u

    def _solve_saturated_block(self, YG: np.ndarray, rhs: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Y_ii G u - Fc u - kappa Fc (u - sat(u)) = rhs: semi-smooth Newton from the linear
        solution (piecewise linear: it ends once the set of saturated channels settles)."""
        if self.saturation is None:  # called only with a saturation
            raise RuntimeError("the saturated block solve needs a saturation")
        u_max, kappa = self.saturation
        for _ in range(50):
            excess = u - np.clip(u, -u_max, u_max)
            r = YG @ u - self.Fc @ (u + kappa * excess) - rhs
            if np.linalg.norm(r) <= 1e-12 * max(1.0, float(np.linalg.norm(rhs))):
                break
            active = (np.abs(u) > u_max).astype(float)
            J = YG - self.Fc @ np.diag(1.0 + kappa * active)
            u = u - np.linalg.solve(J, r)
        return u

    def _fc_jacobian(self, u: np.ndarray) -> np.ndarray:
        """dF_ck/du by central differences (a user may give Fc.jacobian instead)."""
        jac = getattr(self.Fc, "jacobian", None)
        if jac is not None:
            return np.asarray(jac(u))
        h = 1e-6 * max(1.0, np.abs(u).max())
        J = np.empty((self.n_inputs, self.n_inputs))
        for j in range(self.n_inputs):
            e = np.zeros(self.n_inputs)
            e[j] = h
            J[:, j] = (self.Fc(u + e) - self.Fc(u - e)) / (2 * h)
        return J

    # ------------------------------------------------------------------ checks
    def inverse_operator_poles(self, W0: np.ndarray) -> np.ndarray:
        """Poles of the inverse of Theorem 4.1's operator (C_I0 (Y_1 + C_phi Phi B) W_1k - F_ck)
        with W_1k linearised to the gain W0 (m x m; an arm's H(q)^-1): the eigenvalues of
        A - B W0 D^-1 C_I0 C_phi on the reachable states, D = C_I0 Y_1 W0 - F_ck. The design
        satisfies the paper's stability condition when they all lie inside the unit circle."""
        if self._Fc_callable:
            raise BadArgument("Fc", "the stability check needs Fc as a matrix")
        m = self.n_inputs
        W0 = as_matrix(W0, m, m, "W0")
        D = self._first_block_Y() @ W0 - self.Fc
        if np.linalg.cond(D) > 1e12:
            return np.array([np.inf])  # no causal inverse at all
        A, B = self.linear.A, self.linear.B @ W0
        Tc = controllable_subspace(A, B)
        A_c, B_c, C_c = Tc.T @ A @ Tc, Tc.T @ B, self._first_block_C_phi() @ Tc
        return np.linalg.eigvals(A_c - B_c @ np.linalg.solve(D, C_c))

    def condition_residual(
        self,
        U: np.ndarray,
        x_hat: np.ndarray,
        references: np.ndarray,
        past_u0: np.ndarray | None = None,
    ) -> np.ndarray:
        """The left side of condition (33), P_CN (R - Y^) + F_CN^0 U^0 + (F_Ck,N U), evaluated
        literally with Y^ = C_N A_N x^(t+k|t) + V_N U^0 (eq. 11); zero at the optimum."""
        N, m = self.horizon, self.n_inputs
        past = np.zeros((self.delay, m)) if past_u0 is None else past_u0
        x_pred = self.predictor.predict(x_hat, past)
        U = np.asarray(U).reshape(N + 1, m)
        if self.plant_input is None:
            U0 = U.ravel()
        elif self.input_coupling is not None:  # u0(t+j) = G (u(t+j) - K sum_{i<j} u0(t+i)) + w
            G, w = self.plant_input.affine_at(x_pred)
            U0m, acc = np.empty((N + 1, m)), np.zeros(m)
            for j in range(N + 1):
                U0m[j] = G @ (U[j] - self.input_coupling @ acc) + w
                acc = acc + U0m[j]
            U0 = U0m.ravel()
        else:
            G, w = self.plant_input.affine_at(x_pred)
            U0 = (U @ G.T + w).ravel()
        Y_hat = self.CNAN @ x_pred + self.V_N @ U0
        if self._Fc_callable:
            FU = np.array([self.Fc(u) for u in U]).ravel()
        else:
            u_bar = 0.0 if self.control_offset is None else self.control_offset(x_pred)
            V = U - u_bar
            if self.saturation is not None:
                u_max, kappa = self.saturation
                V = V + kappa * (U - np.clip(U, -u_max, u_max))
            FU = (V @ self.Fc.T).ravel()
        return self.P_CN @ (np.asarray(references).ravel() - Y_hat) + self.F_CN0 @ U0 + FU
