"""Closed-loop stability margins of the loop that actually runs.

At a pose q* held at rest with a constant reference there, the loop is linearised piece by piece:

- the plant: zero-order-hold double integrators through the true arm (the plant's model, with
  its model errors) at the pose, with the plant's viscous damping B and the gravity stiffness
  dg/dq: q̈ = α H(q*)⁻¹ (τ − dg/dq δq − B q̇), α = 1 nominal (the inertia gain margin is the
  range of α that stays stable: a mass scaling of the plant by 1/α);
- the actuation delay of the plant (`plant.delay`) as a shift register of d_p torques, which may
  differ from the delay the controller models;
- the controller, as its own `linearised(q*)` gives it: for NPGMV the Kalman filter, the k-step
  predictor, the weighting P_c and the whole law with all N+1 blocks (exact: the step is affine
  once W_1k is linearised at the pose); PD and computed torque likewise.

The closed-loop state is [plant, delay line, controller]; its eigenvalues decide stability.
Margins, each the worst over the poses analysed:

- pole radius: the largest eigenvalue modulus (< 1: stable);
- delay margin: the largest extra actuation delay (samples) the loop tolerates when the
  controller does not model it (None: unstable without extra delay);
- inertia gain margin: the interval of α around 1 on H⁻¹ for which the loop stays stable.

Coulomb friction and the torque limit are left out: they are not smooth at rest. The poses are
samples along the reference, the reference pose, and corners of the position limits.

The plant's H and dg/dq come from the plant's robot (Pinocchio, `PlantModel.at_pose`) unless
`analyze_poses` is handed the plant's own linearisation (`plant_dynamics`, a callable θ ->
(H, dg/dθ), e.g. the MuJoCo plant's `linearised_dynamics`: MuJoCo's compiled inertias, with
what its compiler rebalanced), which `PlantModel.from_dynamics` takes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Self

import numpy as np
import scipy.linalg

from npgmv_robotics.analysis.stacked import Loop, Loops, Search, solve_alone, together, zoh
from npgmv_robotics.errors import BadArgument
from npgmv_robotics.loop.interfaces import LinearController

__all__ = [
    "PlantModel",
    "PlantDynamics",
    "SampledPlant",
    "closed_loop",
    "pole_radius",
    "delay_margin",
    "delay_margin_search",
    "inertia_margin",
    "inertia_margin_search",
    "inertia_edge",
    "inertia_edge_search",
    "stable_search",
    "mode_joints",
    "PoseMargins",
    "analyze_poses",
    "pose_margins_search",
    "linearisations_at",
    "poses_to_analyze",
    "unstable_mode_joints",
    "MAX_EXTRA_DELAY",
    "ALPHA_RANGE",
]

MAX_EXTRA_DELAY = 64  # samples: the delay margin is searched up to this
ALPHA_RANGE = (1e-2, 1e2)  # the inertia gain margin is searched within this range of alpha
_STABLE = 1.0 - 1e-9  # pole radius below which the loop counts as stable

#: the plant's own linearisation at a pose at rest: joint coordinates θ (nv) -> (H, dg/dθ), each
#: (nv, nv) in the robot's velocity order (the MuJoCo plant's `linearised_dynamics`)
PlantDynamics = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class PlantModel:
    """The plant linearised at a pose: H (nv x nv), dg/dq (nv x nv), B the viscous damping (nv,),
    Ts, and the actuation delay in samples."""

    H: np.ndarray
    dg_dq: np.ndarray
    damping: np.ndarray
    ts: float
    delay: int = 0

    @classmethod
    def at_pose(
        cls, robot, q_star: np.ndarray, ts: float, damping: np.ndarray, delay: int = 0
    ) -> Self:
        """The plant linearised at joint coordinates q_star from `robot`'s Pinocchio model."""
        q = robot.configuration(np.asarray(q_star, float))
        return cls(
            robot.mass_matrix(q),
            robot.gravity_jacobian(q),
            np.asarray(damping, float) * np.ones(robot.nv),
            ts,
            int(delay),
        )

    @classmethod
    def from_dynamics(
        cls,
        H: np.ndarray,
        dg_dq: np.ndarray,
        damping: np.ndarray | float,
        ts: float,
        delay: int = 0,
    ) -> Self:
        """The plant linearised at a pose from its mass matrix H and gravity stiffness dg/dq
        there (any model's: e.g. `MuJoCoPlant.linearised_dynamics`), damping scalar or per
        joint. One BadArgument naming H or dg_dq when they are not finite square matrices of
        one size, or damping when it does not fit them."""
        H = np.array(H, dtype=float)
        dg_dq = np.array(dg_dq, dtype=float)
        if H.ndim != 2 or H.shape[0] != H.shape[1] or not np.all(np.isfinite(H)):
            raise BadArgument("H", f"must be a finite square matrix, got shape {H.shape}")
        n = H.shape[0]
        if dg_dq.shape != (n, n) or not np.all(np.isfinite(dg_dq)):
            raise BadArgument(
                "dg_dq", f"must be a finite {n} x {n} matrix (as H), got shape {dg_dq.shape}"
            )
        b = np.asarray(damping, dtype=float)
        if b.ndim > 1 or b.size not in (1, n) or not np.all(np.isfinite(b)):
            raise BadArgument(
                "damping", f"must be a finite scalar or {n} values, got shape {b.shape}"
            )
        return cls(H, dg_dq, b * np.ones(n), ts, int(delay))

    def discrete(self, alpha: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """(Ad, Bd) of the zero-order-hold sampled plant, state [dq, dv], input dtau."""
        n = self.H.shape[0]
        Hinv = alpha * np.linalg.inv(self.H)
        Ac = np.zeros((2 * n, 2 * n))
        Ac[:n, n:] = np.eye(n)
        Ac[n:, :n] = -Hinv @ self.dg_dq
        Ac[n:, n:] = -Hinv * self.damping  # H^-1 diag(b)
        Bc = np.vstack([np.zeros((n, n)), Hinv])
        M = np.zeros((3 * n, 3 * n))
        M[: 2 * n, : 2 * n], M[: 2 * n, 2 * n :] = Ac * self.ts, Bc * self.ts
        E = scipy.linalg.expm(M)
        return E[: 2 * n, : 2 * n], E[: 2 * n, 2 * n :]


@dataclass(frozen=True)
class SampledPlant(PlantModel):
    """A PlantModel that samples itself once per alpha: the closed loops of every extra delay
    share the same ZOH discretisation, made from its offline parts (`offline`: H^-1 and what it
    multiplies, once per plant), and many plants' samplings are made in one stacked matrix
    exponential (analysis/stacked.py `zoh`, which also fills the `offline` cache of many plants
    at once)."""

    _sampled: dict = field(default_factory=dict, init=False, compare=False, repr=False)
    _offline: list = field(default_factory=list, init=False, compare=False, repr=False)

    @classmethod
    def of(cls, plant: PlantModel) -> SampledPlant:
        """`plant` itself when it is a SampledPlant, else one with its matrices."""
        if isinstance(plant, SampledPlant):
            return plant
        return cls(plant.H, plant.dg_dq, plant.damping, plant.ts, plant.delay)

    def offline(self) -> np.ndarray:
        """What no alpha changes in the sampled plant: [-H^-1 dg/dq, -H^-1 diag(B), H^-1] Ts
        (n x 3n), the acceleration rows of [A_c, B_c] Ts at alpha = 1 (`discrete`)."""
        if not self._offline:
            Hinv = np.linalg.inv(self.H)
            self._offline.append(np.hstack([-Hinv @ self.dg_dq, -Hinv * self.damping, Hinv]))
            self._offline[0] *= self.ts
        return self._offline[0]

    def discrete(self, alpha: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        cached = self._sampled.get(alpha)
        if cached is None:
            n = self.H.shape[0]
            E = zoh([(self, alpha)])[0]
            cached = self._sampled[alpha] = (E[: 2 * n, : 2 * n], E[: 2 * n, 2 * n :])
        return cached


def closed_loop(
    plant: PlantModel, controller: LinearController, extra_delay: int = 0, alpha: float = 1.0
) -> np.ndarray:
    """The closed-loop state matrix over [plant (2n), delay line (d n), controller], with the
    loop's order: measure dq(t), the controller gives dtau(t), the actuator applies the command
    of d = plant.delay + extra_delay samples before, held over the sample."""
    n = plant.H.shape[0]
    d = plant.delay + extra_delay
    Ad, Bd = plant.discrete(alpha)
    Ac, Bc, Cc, Dc = controller.A, controller.B, controller.C, controller.D
    nc = Ac.shape[0]
    size = 2 * n + d * n + nc
    A = np.zeros((size, size))
    P, K = slice(0, 2 * n), slice(2 * n + d * n, size)
    Cy = np.hstack([np.eye(n), np.zeros((n, n))])  # dq = [I 0] x_p
    # the command: dtau = Cc x_c + Dc Cy x_p
    cmd_p, cmd_c = Dc @ Cy, Cc
    A[K, P] = Bc @ Cy
    A[K, K] = Ac
    if d == 0:
        A[P, P] = Ad + Bd @ cmd_p
        A[P, K] = Bd @ cmd_c
        return A
    A[P, P] = Ad
    A[P, 2 * n : 2 * n + n] = Bd  # the oldest command acts now
    for j in range(d - 1):  # the line shifts by one
        A[2 * n + j * n : 2 * n + (j + 1) * n, 2 * n + (j + 1) * n : 2 * n + (j + 2) * n] = np.eye(
            n
        )
    last = slice(2 * n + (d - 1) * n, 2 * n + d * n)
    A[last, P] = cmd_p
    A[last, K] = cmd_c
    return A


def pole_radius(A: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def stable_search(loop: Loop) -> Search[bool]:
    """A search (analysis/stacked.py) for whether `loop`'s poles are all inside the unit circle."""
    (radius,) = yield [loop]
    return radius < _STABLE


def delay_margin(
    plant: PlantModel, controller: LinearController, max_extra: int = MAX_EXTRA_DELAY
) -> int | None:
    """The largest extra actuation delay (samples, up to max_extra) with every delay from 0 to it
    stable; None when the loop is unstable without extra delay. Doubling, then bisection (the
    loop is taken to lose stability once as the delay grows): `delay_margin_search`."""
    return Loops().run(delay_margin_search(SampledPlant.of(plant), controller, max_extra))


def delay_margin_search(
    plant: SampledPlant, controller: LinearController, max_extra: int = MAX_EXTRA_DELAY
) -> Search[int | None]:
    """`delay_margin` as a search (analysis/stacked.py): yields the loops it asks about, one
    extra delay at a time."""

    def stable(d: int) -> Search[bool]:
        return stable_search(Loop(plant, controller, d))

    if not (yield from stable(0)):
        return None
    good, d = 0, 1
    while True:
        if d >= max_extra:
            if (yield from stable(max_extra)):
                return max_extra
            bad = max_extra
            break
        if not (yield from stable(d)):
            bad = d
            break
        good, d = d, 2 * d
    while bad - good > 1:
        mid = (good + bad) // 2
        if (yield from stable(mid)):
            good = mid
        else:
            bad = mid
    return good


def inertia_margin(
    plant: PlantModel, controller: LinearController, search: tuple[float, float] = ALPHA_RANGE
) -> tuple[float, float] | None:
    """(alpha_low, alpha_high): the interval around alpha = 1 on H^-1 within which the loop
    stays stable (the ends of `search` when it is stable that far); None when unstable at 1."""
    return Loops().run(inertia_margin_search(SampledPlant.of(plant), controller, search))


def inertia_margin_search(
    plant: SampledPlant, controller: LinearController, search: tuple[float, float] = ALPHA_RANGE
) -> Search[tuple[float, float] | None]:
    """`inertia_margin` as a search (analysis/stacked.py): both ends side by side."""

    def stable(alpha: float) -> Search[bool]:
        return stable_search(Loop(plant, controller, 0, alpha))

    if not (yield from stable(1.0)):
        return None
    low, high = yield from together(
        [inertia_edge_search(stable, search[0]), inertia_edge_search(stable, search[1])]
    )
    return low, high


def inertia_edge(stable: Callable[[float], bool], far: float, bisections: int = 12) -> float:
    """The alpha from 1 towards `far` where `stable(alpha)` stops holding: geometric steps of 2,
    then `bisections` halvings in log alpha; `far` itself when it is still stable (the search
    limit). `inertia_edge_search` with a plain predicate."""
    return solve_alone(inertia_edge_search(lambda a: _answered(stable(a)), far, bisections))


def _answered(value: bool) -> Search[bool]:
    """A search that asks for no loop and returns `value`."""
    yield from ()
    return value


def inertia_edge_search(
    stable: Callable[[float], Search[bool]], far: float, bisections: int = 12
) -> Search[float]:
    """`inertia_edge` as a search (analysis/stacked.py): `stable(alpha)` is a search."""
    inside, step = 1.0, 2.0 if far > 1 else 0.5
    a = inside * step
    while a < far if far > 1 else a > far:
        if not (yield from stable(a)):
            lo, hi = math.log(inside), math.log(a)
            for _ in range(bisections):
                mid = 0.5 * (lo + hi)
                if (yield from stable(math.exp(mid))):
                    lo = mid
                else:
                    hi = mid
            return math.exp(lo)
        inside, a = a, a * step
    return far if (yield from stable(far)) else inside


def unstable_mode_joints(A: np.ndarray, n: int, names: list[str], share: float = 0.3) -> list[str]:
    """The joints that move in the least stable closed-loop mode: the plant-position part of its
    eigenvector, the joints whose component is at least `share` of the largest."""
    values, vectors = np.linalg.eig(A)
    return mode_joints(values, vectors, n, names, share)


def mode_joints(
    values: np.ndarray, vectors: np.ndarray, n: int, names: list[str], share: float = 0.3
) -> list[str]:
    """`unstable_mode_joints` from the closed loop's eigenvalues and right eigenvectors."""
    if not values.size:
        return []
    v = np.abs(vectors[:n, int(np.argmax(np.abs(values)))])
    if not v.max() > 0:
        return []
    return [names[i] for i in np.flatnonzero(v >= share * v.max())]


@dataclass
class PoseMargins:
    """The margins of one controller at one pose."""

    label: str
    q: np.ndarray
    radius: float
    delay_margin: int | None = None
    inertia_margin: tuple[float, float] | None = None
    poles: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mode_joints: list[str] = field(default_factory=list)


def poses_to_analyze(
    robot, reference, samples: int = 8, corners: int = 8, seed: int = 0
) -> list[tuple[str, np.ndarray]]:
    """(label, joint coordinates): `samples` poses evenly along the reference, the reference
    pose, and up to `corners` corners of the position limits (each joint 5 % of its range inside
    a limit; continuous and unlimited joints at the reference pose), all of them when there are
    at most that many, else a seeded choice."""
    T = reference.n_samples
    out = [
        (f"t = {i * reference.ts:.3f} s", reference.q[i].copy())
        for i in np.unique(np.linspace(0, T - 1, samples).round().astype(int))
    ]
    home = robot.coordinates(robot.reference_pose())
    out.append(("reference pose", home))
    lo, hi = robot.coordinate_limits()
    bounded = np.flatnonzero(np.isfinite(lo) & np.isfinite(hi))
    if corners and bounded.size:
        span = np.zeros_like(lo)  # 0 where a limit is infinite (inf - inf is no range)
        span[bounded] = hi[bounded] - lo[bounded]
        inner_lo, inner_hi = lo + 0.05 * span, hi - 0.05 * span
        count = 2**bounded.size
        rng = np.random.default_rng(seed)
        picks = range(count) if count <= corners else rng.choice(count, corners, replace=False)
        for c in picks:
            q = home.copy()
            for b, j in enumerate(bounded):
                q[j] = inner_hi[j] if (int(c) >> b) & 1 else inner_lo[j]
            out.append((f"corner {int(c)}", q))
    return out


def linearisations_at(
    controller, poses: Sequence[tuple[str, np.ndarray]]
) -> list[LinearController]:
    """`controller.linearised(q)` at each (label, q) of `poses`."""
    return [controller.linearised(np.asarray(q, float)) for _, q in poses]


def analyze_poses(
    controller,
    plant_robot,
    poses: list[tuple[str, np.ndarray]],
    ts: float,
    damping: np.ndarray,
    plant_delay: int = 0,
    margins: bool = True,
    plant_dynamics: PlantDynamics | None = None,
    linearisations: Sequence[LinearController] | None = None,
) -> list[PoseMargins]:
    """The margins of `controller` (anything with `linearised`) against the plant arm at each
    pose; margins=False computes the pole radius alone (the start-up check). plant_dynamics:
    the plant's own (H, dg/dθ) at a pose (`PlantDynamics`, e.g. MuJoCo's compiled model);
    None takes them from plant_robot's Pinocchio model. linearisations: the controller's
    `linearised(q)` at each pose when the caller has them already.

    Every pose's searches run side by side (`pose_margins_search`)."""
    loops = Loops()
    return loops.run(
        pose_margins_search(
            loops,
            controller,
            plant_robot,
            poses,
            ts,
            damping,
            plant_delay,
            margins,
            plant_dynamics,
            linearisations,
        )
    )


def pose_margins_search(
    loops: Loops,
    controller,
    plant_robot,
    poses: Sequence[tuple[str, np.ndarray]],
    ts: float,
    damping: np.ndarray,
    plant_delay: int = 0,
    margins: bool = True,
    plant_dynamics: PlantDynamics | None = None,
    linearisations: Sequence[LinearController] | None = None,
) -> Search[list[PoseMargins]]:
    """`analyze_poses` as a search (analysis/stacked.py) whose loops `loops` answers: the poles
    of all poses from one stacked `eig` (when the search starts), then every pose's delay and
    inertia margin searches side by side, each step one stacked `eigvals` per matrix size."""
    names = plant_robot.joint_names_v
    n = plant_robot.nv
    if linearisations is None:
        linearisations = linearisations_at(controller, poses)
    plants = []
    for _, q in poses:
        # sampled once: the pole radius, every delay of the delay margin's search and alpha = 1
        # of the inertia margin's share the same ZOH discretisation
        if plant_dynamics is None:
            plants.append(SampledPlant.at_pose(plant_robot, q, ts, damping, plant_delay))
        else:
            H, dg_dq = plant_dynamics(np.asarray(q, float))
            plants.append(SampledPlant.from_dynamics(H, dg_dq, damping, ts, plant_delay))
    nominal = [Loop(p, lin) for p, lin in zip(plants, linearisations, strict=True)]
    out = []
    for (label, q), (poles, vectors) in zip(poses, loops.eig(nominal), strict=True):
        radius = float(np.max(np.abs(poles))) if poles.size else 0.0
        out.append(
            PoseMargins(
                label,
                np.asarray(q, float),
                radius,
                poles=poles,
                mode_joints=mode_joints(poles, vectors, n, names),
            )
        )
    if margins:
        searches = [
            together([delay_margin_search(p, lin), inertia_margin_search(p, lin)])
            for p, lin in zip(plants, linearisations, strict=True)
        ]
        found = yield from together(searches)
        for result, (delay, inertia) in zip(out, found, strict=True):
            result.delay_margin, result.inertia_margin = delay, inertia
    return out
