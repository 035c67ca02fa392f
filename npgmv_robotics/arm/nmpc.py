"""A nonlinear MPC baseline on crocoddyl (the optional `nmpc` extra), with the controller interface.

At every sample an optimal control problem over `horizon` knots of Ts is solved by FDDP,
warm-started with the previous solution shifted by one knot:

    min   sum_{k<N} Ts [ |q_k - q_d,k|^2_Wq + |v_k - v_d,k|^2_Wv + |tau_k - g(q_k)|^2_Wu ]
          + terminal_factor ( |q_N - q_d,N|^2_Wq + |v_N - v_d,N|^2_Wv )
    s.t.  x_{k+1} = x_k + Ts f(x_k, tau_k)   (crocoddyl's semi-implicit Euler, or RK4)
          f(x, tau) = (v, aba(q, v, tau))    (DifferentialActionModelFreeFwdDynamics)
          x_0 = (q measured, backward difference of q measured / Ts)

(crocoddyl's weighted-quadratic activation carries a factor 1/2 on every term.) q_d,k are the
preview samples at t + k Ts, v_d,k their central differences (v_d,0 is the reference velocity
the preview gives). The first control tau_0 is applied. `max_iterations = 1` is the real-time
iteration scheme (one FDDP iteration per sample); a larger value solves to convergence
(stopping criterion `stop_threshold`).

crocoddyl's Python wheels do not pin the pinocchio they were built against. crocoddyl 3.2.1
beside pin 4.1.0 imports and runs but returns wrong accelerations (it loses gravity), so the
constructor checks crocoddyl's forward dynamics and their derivatives against pinocchio.aba at
random states and refuses, with a DependencyError, when they disagree
(:func:`check_forward_dynamics`). The `nmpc` extra of pyproject.toml pins a working pair.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from npgmv_robotics.errors import BadArgument, DependencyError
from npgmv_robotics.loop.interfaces import Preview

__all__ = [
    "CrocoddylNMPC",
    "check_forward_dynamics",
    "check_crocoddyl",
    "crocoddyl_forward_dynamics",
    "crocoddyl_version",
    "EXTRA_HINT",
    "DEFAULT_WEIGHTS",
]

EXTRA_HINT = "install the nmpc extra: pip install -e '.[nmpc]'"
CHECK_TOLERANCE = 1e-8  # on |a - aba| / (1 + |aba|), max over joints and states
# tuned on paper-two-link (RMS error about 1e-5 rad at N = 5..20): see CrocoddylNMPC
DEFAULT_WEIGHTS = {"q_weight": 1.0e4, "v_weight": 1.0, "u_weight": 1.0e-6, "terminal_factor": 1.0}


def crocoddyl_version() -> str | None:
    """crocoddyl's version string, or None when it cannot be imported."""
    try:
        import crocoddyl
    except ImportError:
        return None
    return getattr(crocoddyl, "__version__", "unknown")


def _import_crocoddyl():
    try:
        import crocoddyl
    except ImportError as exc:
        raise DependencyError(
            f"crocoddyl is not importable ({' '.join(str(exc).split())}); {EXTRA_HINT}"
        ) from None
    return crocoddyl


def _random_states(robot, samples: int, seed: int):
    """(q, v, tau) test states: q inside the limits (clipped to +-pi), v ~ N(0, 1), tau around
    g(q); the first state is at rest with tau = 0 (pure gravity, the term a wrong build loses)."""
    model = robot.model
    rng = np.random.default_rng(seed)
    lo = np.clip(np.nan_to_num(model.lowerPositionLimit, nan=-np.pi), -np.pi, np.pi)
    hi = np.clip(np.nan_to_num(model.upperPositionLimit, nan=np.pi), -np.pi, np.pi)
    data = model.createData()
    for i in range(samples):
        if model.nq == model.nv:
            q = rng.uniform(lo, hi)
        else:
            q = pin.randomConfiguration(model, lo, hi)
        if i == 0:
            v, tau = np.zeros(model.nv), np.zeros(model.nv)
        else:
            g = pin.computeGeneralizedGravity(model, data, q)
            v = rng.normal(size=model.nv)
            tau = g + rng.normal(size=model.nv) * (1.0 + np.abs(g))
        yield q, v, tau


def check_forward_dynamics(
    fd_candidate: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    robot,
    *,
    what: str = "the candidate",
    samples: int = 6,
    tolerance: float = CHECK_TOLERANCE,
    seed: int = 0,
) -> float:
    """Compare `fd_candidate(q, v, tau) -> a` with pinocchio.aba on `robot.model`.

    The states are random (q in the limits, a state at rest with tau = 0 first). Returns the
    largest absolute error; raises DependencyError("<what> computes wrong forward dynamics
    (max error ...); install the nmpc extra ...") when |a - aba| / (1 + |aba|) exceeds
    `tolerance` anywhere, or when the candidate fails or returns a wrong shape.
    """
    model = robot.model
    data = model.createData()
    worst_abs, worst_rel = 0.0, 0.0
    for q, v, tau in _random_states(robot, samples, seed):
        expected = np.array(pin.aba(model, data, q, v, tau), dtype=float)
        try:
            got = np.asarray(fd_candidate(q, v, tau), dtype=float).reshape(-1)
        except Exception as exc:  # the candidate itself is broken
            raise DependencyError(
                f"{what} failed to compute forward dynamics "
                f"({' '.join(str(exc).split()) or type(exc).__name__}); "
                f"{EXTRA_HINT}",
            ) from None
        if got.shape != expected.shape:
            raise DependencyError(
                f"{what} returned accelerations of shape {got.shape}, "
                f"expected {expected.shape}; {EXTRA_HINT}",
            )
        err = np.abs(got - expected)
        err = np.where(np.isfinite(err), err, np.inf)
        worst_abs = max(worst_abs, float(err.max()))
        worst_rel = max(worst_rel, float((err / (1.0 + np.abs(expected))).max()))
    if not worst_rel <= tolerance:
        raise DependencyError(
            f"{what} computes wrong forward dynamics (max error "
            f"{worst_abs:.3g} rad/s^2 against pinocchio.aba over {samples} random "
            f"states of {getattr(robot, 'name', 'the robot')}); {EXTRA_HINT}",
        )
    return worst_abs


def _free_fwd_dynamics(crocoddyl, robot, costs=None):
    state = crocoddyl.StateMultibody(robot.model)
    actuation = crocoddyl.ActuationModelFull(state)
    if costs is None:
        costs = crocoddyl.CostModelSum(state, actuation.nu)
    return state, crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)


def crocoddyl_forward_dynamics(robot) -> tuple[Callable, Callable]:
    """(fd, fd_derivatives) through crocoddyl's DifferentialActionModelFreeFwdDynamics on
    `robot.model`: fd(q, v, tau) -> xout (the acceleration), fd_derivatives(q, v, tau) ->
    (Fx, Fu). Raises DependencyError when crocoddyl is not importable."""
    crocoddyl = _import_crocoddyl()
    _, dam = _free_fwd_dynamics(crocoddyl, robot)
    dad = dam.createData()

    def fd(q, v, tau):
        dam.calc(dad, np.concatenate([q, v]), np.asarray(tau, float))
        return np.array(dad.xout)

    def fd_derivatives(q, v, tau):
        x = np.concatenate([q, v])
        dam.calc(dad, x, np.asarray(tau, float))
        dam.calcDiff(dad, x, np.asarray(tau, float))
        return np.array(dad.Fx), np.array(dad.Fu)

    return fd, fd_derivatives


class _SampleArm:
    """pinocchio's sample 6-DOF manipulator, a model in which gravity acts on every joint."""

    name = "pinocchio's sample manipulator"

    def __init__(self) -> None:
        self.model = pin.buildSampleModelManipulator()


def _check_derivatives(fd_derivatives, robot, what: str, samples: int, seed: int) -> float:
    model = robot.model
    data = model.createData()
    worst = 0.0
    for q, v, tau in _random_states(robot, samples, seed):
        try:
            Fx, Fu = fd_derivatives(q, v, tau)
        except Exception as exc:
            raise DependencyError(
                f"{what} failed to compute forward dynamics derivatives "
                f"({' '.join(str(exc).split()) or type(exc).__name__}); "
                f"{EXTRA_HINT}",
            ) from None
        pin.computeABADerivatives(model, data, q, v, tau)
        expected = np.hstack([data.ddq_dq, data.ddq_dv])
        Minv = np.array(data.Minv)
        Minv = np.triu(Minv) + np.triu(Minv, 1).T
        err = max(
            float(np.abs(np.asarray(Fx) - expected).max()),
            float(np.abs(np.asarray(Fu) - Minv).max()),
        )
        scale = 1.0 + max(float(np.abs(expected).max()), float(np.abs(Minv).max()))
        if not (np.isfinite(err) and err / scale <= 1e-6):
            raise DependencyError(
                f"{what} computes wrong forward dynamics derivatives "
                f"(max error {err:.3g} against pinocchio.computeABADerivatives on "
                f"{getattr(robot, 'name', 'the robot')}); {EXTRA_HINT}",
            )
        worst = max(worst, err)
    return worst


def check_crocoddyl(robot, samples: int = 6, seed: int = 0) -> float:
    """Check crocoddyl's forward dynamics and their derivatives against pinocchio on `robot` and
    on pinocchio's sample manipulator (where gravity acts on every joint: a build that loses
    gravity can look right on an arm moving in a horizontal plane, and is still broken).

    Returns the largest error; raises DependencyError("crocoddyl <ver> with pinocchio <ver>
    computes wrong forward dynamics (max error ...); install the nmpc extra ...") when they
    disagree, and a DependencyError when crocoddyl is not importable.
    """
    version = crocoddyl_version()
    if version is None:
        _import_crocoddyl()  # raises, with the import error
    what = f"crocoddyl {version} with pinocchio {pin.__version__}"
    worst = 0.0
    for arm in (_SampleArm(), robot):
        fd, fd_derivatives = crocoddyl_forward_dynamics(arm)
        worst = max(worst, check_forward_dynamics(fd, arm, what=what, samples=samples, seed=seed))
        worst = max(
            worst, _check_derivatives(fd_derivatives, arm, what, max(2, samples // 2), seed + 1)
        )
    return worst


def _per_joint(value, n: int, field: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise BadArgument(field, f"must be a non-negative number or {n} of them, got {value!r}")
    return arr


class CrocoddylNMPC:
    """Nonlinear MPC by crocoddyl's FDDP, warm-started by shifting; the controller interface
    (`name`, `preview_samples`, `reset()`, `step(q_measured, preview) -> tau`).

    robot: a `Robot` (its Pinocchio `model`); ts: sample time (s) and knot spacing;
    horizon: N >= 1 knots; max_iterations: FDDP iterations per sample (1: real-time iteration);
    q_weight, v_weight: tracking weights (per joint or scalar) of positions (1/rad^2 per s) and
    velocities; u_weight: of tau - g(q) (1/(N·m)^2 per s; per joint or scalar);
    terminal_factor: the terminal state cost is this times the running tracking weights (not
    multiplied by Ts); integrator: "euler" (crocoddyl's semi-implicit Euler) or "rk4";
    stop_threshold: FDDP's stopping criterion; threads: crocoddyl's OpenMP threads for the
    knots' calc/calcDiff (1 by default, like every other controller here: the wheel's default
    of one per core makes the step's tail latency explode on a loaded machine); check: verify
    crocoddyl against pinocchio.aba first (see :func:`check_crocoddyl`).

    The measured q are joint coordinates; v is their backward difference over Ts, the
    information PD, computed torque and NPGMV get.
    """

    name = "nmpc"

    def __init__(
        self,
        robot,
        ts: float,
        horizon: int,
        max_iterations: int = 1,
        *,
        q_weight=DEFAULT_WEIGHTS["q_weight"],
        v_weight=DEFAULT_WEIGHTS["v_weight"],
        u_weight=DEFAULT_WEIGHTS["u_weight"],
        terminal_factor: float = DEFAULT_WEIGHTS["terminal_factor"],
        integrator: str = "euler",
        stop_threshold: float = 1e-9,
        threads: int = 1,
        check: bool = True,
    ) -> None:
        if not (isinstance(horizon, (int, np.integer)) and horizon >= 1):
            raise BadArgument("horizon", f"NMPC needs a horizon >= 1, got {horizon!r}")
        if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 1):
            raise BadArgument("max_iterations", f"must be >= 1, got {max_iterations!r}")
        if not (np.isfinite(ts) and ts > 0):
            raise BadArgument("ts", f"must be > 0 s, got {ts!r}")
        if integrator not in ("euler", "rk4"):
            raise BadArgument("integrator", f"must be 'euler' or 'rk4', got {integrator!r}")
        if not (isinstance(threads, (int, np.integer)) and threads >= 1):
            raise BadArgument("threads", f"must be >= 1, got {threads!r}")
        if not (np.isfinite(terminal_factor) and terminal_factor >= 0):
            raise BadArgument("terminal_factor", f"must be >= 0, got {terminal_factor!r}")
        crocoddyl = _import_crocoddyl()
        self.check_error = check_crocoddyl(robot) if check else None
        model = robot.model
        nq, nv = model.nq, model.nv
        self.robot, self.ts, self.horizon = robot, float(ts), int(horizon)
        self.max_iterations = int(max_iterations)
        self.preview_samples = self.horizon
        self.crocoddyl_version = crocoddyl_version()
        self._euclidean = nq == nv
        wq = _per_joint(q_weight, nv, "q_weight")
        wv = _per_joint(v_weight, nv, "v_weight")
        wu = _per_joint(u_weight, nv, "u_weight")
        self.weights = {"q": wq, "v": wv, "u": wu, "terminal_factor": float(terminal_factor)}

        state = crocoddyl.StateMultibody(model)
        actuation = crocoddyl.ActuationModelFull(state)
        x_rest = np.concatenate([pin.neutral(model), np.zeros(nv)])
        self._residuals: list[Any] = []  # the state residual of knot k, whose reference is x_d,k

        def knot(terminal: bool):
            costs = crocoddyl.CostModelSum(state, actuation.nu)
            residual = crocoddyl.ResidualModelState(state, x_rest, actuation.nu)
            w = np.concatenate([wq, wv]) * (terminal_factor if terminal else 1.0)
            costs.addCost(
                "track",
                crocoddyl.CostModelResidual(
                    state, crocoddyl.ActivationModelWeightedQuad(w), residual
                ),
                1.0,
            )
            if not terminal:
                costs.addCost(
                    "u_reg",
                    crocoddyl.CostModelResidual(
                        state,
                        crocoddyl.ActivationModelWeightedQuad(wu),
                        crocoddyl.ResidualModelControlGrav(state, actuation.nu),
                    ),
                    1.0,
                )
            dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
            self._residuals.append(costs.costs["track"].cost.residual)
            if integrator == "rk4":
                return crocoddyl.IntegratedActionModelRK(
                    dam, crocoddyl.RKType.four, 0.0 if terminal else self.ts
                )
            return crocoddyl.IntegratedActionModelEuler(dam, 0.0 if terminal else self.ts)

        try:
            running = [knot(False) for _ in range(self.horizon)]
            terminal = knot(True)
            self.problem = crocoddyl.ShootingProblem(x_rest, running, terminal)
            if hasattr(self.problem, "nthreads"):
                self.problem.nthreads = int(threads)
            self.solver = crocoddyl.SolverFDDP(self.problem)
        except Exception as exc:  # a crocoddyl built against another pinocchio fails here
            raise DependencyError(
                f"crocoddyl {self.crocoddyl_version} with pinocchio "
                f"{pin.__version__} could not build the problem "
                f"({' '.join(str(exc).split()) or type(exc).__name__}); "
                f"{EXTRA_HINT}",
            ) from None
        self.solver.th_stop = float(stop_threshold)
        self._x_ref = np.zeros((self.horizon + 1, nq + nv))
        self.iterations: list[int] = []  # FDDP iterations taken at each step (since reset)
        self.reset()

    def reset(self) -> None:
        self._q_prev: np.ndarray | None = None
        self._estimate = np.zeros(2 * self.robot.nv)
        # the last solution (states, controls), the next step's warm start
        self._warm: tuple[list[np.ndarray], list[np.ndarray]] | None = None
        self.iterations = []

    def estimate(self) -> np.ndarray:
        """[q, q_dot] (2 nv,) the last step started from: the measured joint coordinates and
        their backward difference."""
        return self._estimate

    def _configurations(self, coords: np.ndarray) -> np.ndarray:
        if self._euclidean:
            return coords
        return np.array([self.robot.configuration(c) for c in coords])

    def step(self, q_measured: np.ndarray, preview: Preview) -> np.ndarray:
        ts, N = self.ts, self.horizon
        theta = np.asarray(q_measured, dtype=float)
        q_prev = theta if self._q_prev is None else self._q_prev
        self._q_prev = theta
        v = (theta - q_prev) / ts
        self._estimate = np.concatenate([theta, v])
        q = theta if self._euclidean else self.robot.configuration(theta)
        x0 = np.concatenate([q, v])

        window = np.asarray(preview.q, dtype=float)[: N + 1]
        nq = q.shape[0]
        x_ref = self._x_ref
        x_ref[:, :nq] = self._configurations(window)
        vd = x_ref[:, nq:]
        vd[0] = preview.v
        if N >= 2:
            vd[1:N] = (window[2:] - window[:-2]) / (2.0 * ts)
        vd[N] = (window[N] - window[N - 1]) / ts
        for residual, ref in zip(self._residuals, x_ref):
            residual.reference = ref

        self.problem.x0 = x0
        if self._warm is None:
            xs = [x0] * (N + 1)
            us = list(self.problem.quasiStatic([x0] * N))
        else:
            last_xs, last_us = self._warm
            xs = last_xs[1:] + [last_xs[-1]]
            xs[0] = x0
            us = last_us[1:] + [last_us[-1]]
        self.solver.solve(xs, us, self.max_iterations, False)
        self._warm = (list(self.solver.xs), list(self.solver.us))
        self.iterations.append(min(int(self.solver.iter) + 1, self.max_iterations))
        return np.array(self._warm[1][0], dtype=float)
