"""Robust margins: the loop's stability over an uncertainty set as a whole, not one error at a time.

A real arm differs from its model by several things at once: the bus adds actuation delay the
controller does not model, the masses and inertias are off, a payload rides on the last link, and
the joints' friction is not the URDF's. `UncertaintySet` (the scenario's [uncertainty] section)
bounds each, and the robust margins are worst-case over its **corners**, the combinations of
every bound's extremes,

    plant delay + d, d in {0, 1, ..., D} x mass scale in {lo, hi} x payload in {0, m}
    x friction scale in {lo, hi},

and the poses along the reference (analysis/margins.py's `poses_to_analyze`), each corner's plant
linearised at each pose as in analysis/margins.py (ZOH double integrators through the corner's
H(q*), dg/dq(q*) and damping, the plant's nominal delay + d samples of actuation delay, of which
the controller models what it models) and closed with
the controller's exact linearisation, which does not depend on the corner. Every delay from 0 to
D is a corner, since stability need not be monotone in the delay.

- robust pole radius: the largest closed-loop pole modulus over every corner and pose (< 1: the
  design is certified for the set), with the corner and pose that bind;
- delay margin at the set's worst inertia: the largest extra delay every (mass, payload,
  friction) corner tolerates at every pose;
- inertia margin at the set's delay: the range of alpha on H^-1 (around the nominal 1: a mass
  scale of 1/alpha) within which every (payload, friction) corner is stable at every delay
  0..D and every pose.

A margin that reaches its search limit (`MAX_EXTRA_DELAY`, `ALPHA_RANGE`) is reported as at
least (or at most) that limit, never as the margin itself. The viscous part of the friction
scales the damping of the linearised plant; the Coulomb part has no first-order term about a
sliding joint (docs/theory.md), so only a simulation of the corner sees it.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from npgmv_robotics.analysis.margins import (
    ALPHA_RANGE,
    MAX_EXTRA_DELAY,
    SampledPlant,
    delay_margin_search,
    inertia_edge_search,
    linearisations_at,
    unstable_mode_joints,
)
from npgmv_robotics.analysis.stacked import Loop, Loops, Search, together
from npgmv_robotics.errors import BadArgument

__all__ = [
    "UncertaintySet",
    "Corner",
    "RobustMargins",
    "robust_margins",
    "robust_margins_search",
    "moving_mass",
    "PAYLOAD_SHARE",
]

PAYLOAD_SHARE = 0.10  # the default payload: this share of the arm's moving mass
_STABLE = 1.0 - 1e-9

#: theta -> (H, dg/dq) of the plant that runs (e.g. MuJoCo's compiled model), or None
Dynamics = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def moving_mass(robot) -> float:
    """The mass the arm's joints move (kg): every body after Pinocchio merged the fixed links,
    the base (welded to the world) excluded."""
    return float(sum(robot.model.inertias[j].mass for j in range(1, robot.model.njoints)))


@dataclass(frozen=True)
class Corner:
    """One combination of the set's extremes."""

    extra_delay: int  # samples beyond the modelled delay
    mass_scale: float
    payload_kg: float
    friction_scale: float

    @property
    def label(self) -> str:
        return (
            f"delay +{self.extra_delay}, mass x{self.mass_scale:g}, "
            f"payload {self.payload_kg:.3g} kg, friction x{self.friction_scale:g}"
        )

    def as_dict(self) -> dict:
        return {
            "extra_delay": self.extra_delay,
            "mass_scale": self.mass_scale,
            "payload_kg": self.payload_kg,
            "friction_scale": self.friction_scale,
        }


@dataclass(frozen=True)
class UncertaintySet:
    """What the real arm may differ by, all at once: unmodelled actuation delay up to
    `delay_samples`, every link's mass and inertia scaled within `mass_scale`, a payload up to
    `payload_kg` at the origin of the last joint's frame, the URDF's friction scaled within
    `friction_scale`."""

    delay_samples: int = 2
    mass_scale: tuple[float, float] = (0.8, 1.25)
    payload_kg: float = 0.0
    friction_scale: tuple[float, float] = (0.5, 2.0)

    def __post_init__(self) -> None:
        if isinstance(self.delay_samples, bool) or not (
            isinstance(self.delay_samples, int) and 0 <= self.delay_samples <= MAX_EXTRA_DELAY
        ):
            raise BadArgument(
                "delay_samples", f"must be an integer in [0, {MAX_EXTRA_DELAY}] samples"
            )
        for name in ("mass_scale", "friction_scale"):
            lo, hi = getattr(self, name)
            low = 0.0 if name == "friction_scale" else 1e-9
            if not (math.isfinite(lo) and math.isfinite(hi) and low <= lo <= 1.0 <= hi):
                raise BadArgument(name, f"must be [lo, hi] with lo <= 1 <= hi, got {[lo, hi]}")
        if not (math.isfinite(self.payload_kg) and self.payload_kg >= 0):
            raise BadArgument("payload_kg", f"must be >= 0 kg, got {self.payload_kg!r}")

    @classmethod
    def from_settings(cls, settings, robot) -> UncertaintySet:
        """The scenario's [uncertainty] settings (scenario/settings.py), the payload's default
        (None) being `PAYLOAD_SHARE` of the robot's moving mass."""
        payload = settings.payload_kg
        if payload is None:
            payload = PAYLOAD_SHARE * moving_mass(robot)
        return cls(
            int(settings.delay_samples),
            (float(settings.mass_scale[0]), float(settings.mass_scale[1])),
            float(payload),
            (float(settings.friction_scale[0]), float(settings.friction_scale[1])),
        )

    def bodies(self) -> list[tuple[float, float]]:
        """The (mass scale, payload) extremes, duplicates dropped."""
        return list(dict.fromkeys(itertools.product(self.mass_scale, (0.0, self.payload_kg))))

    def frictions(self) -> list[float]:
        return list(dict.fromkeys(self.friction_scale))

    def corners(self) -> list[Corner]:
        """Every combination of the extremes: delays 0..D x bodies x frictions."""
        return [
            Corner(d, s, p, f)
            for d in range(self.delay_samples + 1)
            for s, p in self.bodies()
            for f in self.frictions()
        ]

    def as_dict(self) -> dict:
        return {
            "delay_samples": self.delay_samples,
            "mass_scale": list(self.mass_scale),
            "payload_kg": self.payload_kg,
            "friction_scale": list(self.friction_scale),
        }


@dataclass
class RobustMargins:
    """The robust margins of one controller over a set (module docstring). `delay_margin` and
    the ends of `inertia_margin` are None where the loop is unstable at the set's nominal; the
    `*_at_limit` flags say a margin reached its search limit (it is at least that)."""

    uncertainty: UncertaintySet
    radius: float
    corner: Corner
    pose: str
    mode_joints: list[str]
    delay_margin: int | None = None
    delay_margin_at_limit: bool = False
    delay_margin_binds: str = ""
    inertia_margin: tuple[float, float] | None = None
    inertia_margin_at_limit: tuple[bool, bool] = (False, False)
    inertia_margin_binds: str = ""
    per_corner: list[dict] = field(default_factory=list)

    @property
    def certified(self) -> bool:
        """Every corner stable at every pose."""
        return self.radius < _STABLE

    def as_dict(self) -> dict:
        return {
            "uncertainty": self.uncertainty.as_dict(),
            "radius": self.radius,
            "certified": self.certified,
            "corner": self.corner.as_dict(),
            "corner_label": self.corner.label,
            "pose": self.pose,
            "mode_joints": self.mode_joints,
            "delay_margin": self.delay_margin,
            "delay_margin_at_limit": self.delay_margin_at_limit,
            "delay_margin_binds": self.delay_margin_binds,
            "inertia_margin": None if self.inertia_margin is None else list(self.inertia_margin),
            "inertia_margin_at_limit": list(self.inertia_margin_at_limit),
            "inertia_margin_binds": self.inertia_margin_binds,
            "per_corner": self.per_corner,
        }


class _CornerPlants:
    """The corner plants' linearisations at a pose, from robots built once per body: the set's
    (mass scale, payload) extremes and, for the inertia margin, the nominal mass with each
    payload."""

    def __init__(
        self, robot, uncertainty: UncertaintySet, dynamics: Dynamics | None, dynamics_robot
    ) -> None:
        self.robot, self.uncertainty, self.dynamics = robot, uncertainty, dynamics
        self.dynamics_robot = robot if dynamics_robot is None else dynamics_robot
        bodies = uncertainty.bodies() + [(1.0, p) for p in (0.0, uncertainty.payload_kg)]
        self.robots = {
            body: robot.with_model_error(payload_kg=body[1], mass_scale=body[0])
            for body in dict.fromkeys(bodies)
        }

    def at_pose(
        self, q: np.ndarray, ts: float, damping: np.ndarray, delay: int
    ) -> dict[tuple[float, float, float], SampledPlant]:
        """(mass scale, payload, friction scale) -> the plant at the pose, with the modelled
        delay (the extra delay is added when the loop is closed). With `dynamics`, the plant
        that runs' H and dg/dq, moved by the corner's change of the Pinocchio model."""
        shift = None
        if self.dynamics is not None:  # how the plant that runs differs from its Pinocchio model
            H_run, dg_run = self.dynamics(q)
            own = self.dynamics_robot
            configuration = own.configuration(q)
            shift = (
                H_run - own.mass_matrix(configuration),
                dg_run - own.gravity_jacobian(configuration),
            )
        plants = {}
        for (scale, payload), arm in self.robots.items():
            configuration = arm.configuration(q)
            H, dg = arm.mass_matrix(configuration), arm.gravity_jacobian(configuration)
            if shift is not None:
                H, dg = H + shift[0], dg + shift[1]
            for friction in self.uncertainty.frictions():
                plants[(scale, payload, friction)] = SampledPlant(
                    H, dg, friction * np.asarray(damping, float), ts, delay
                )
        return plants


def _stable_at_delays(plant: SampledPlant, lin, delays: int) -> Callable[[float], Search[bool]]:
    """alpha -> a search for whether the loop is stable at every extra delay 0..`delays`: the
    largest delay first (the likeliest to fail), the others together once it holds."""

    def stable(alpha: float) -> Search[bool]:
        (radius,) = yield [Loop(plant, lin, delays, alpha)]
        if radius >= _STABLE or delays == 0:
            return radius < _STABLE
        radii = yield [Loop(plant, lin, d, alpha) for d in range(delays - 1, -1, -1)]
        return all(r < _STABLE for r in radii)

    return stable


def _inertia_ends(stable: Callable[[float], Search[bool]]) -> Search[tuple[float, float] | None]:
    """The robust inertia margin's ends at one (payload, friction) corner and pose (None:
    unstable at alpha = 1): steps of 2 and 8 bisections, to 0.3 %, both ends side by side."""
    if not (yield from stable(1.0)):
        return None
    low, high = yield from together(
        [
            inertia_edge_search(stable, ALPHA_RANGE[0], bisections=8),
            inertia_edge_search(stable, ALPHA_RANGE[1], bisections=8),
        ]
    )
    return low, high


def robust_margins(
    controller,
    robot,
    poses: Sequence[tuple[str, np.ndarray]],
    ts: float,
    damping: np.ndarray,
    uncertainty: UncertaintySet,
    plant_delay: int = 0,
    margins: bool = True,
    dynamics: Dynamics | None = None,
    dynamics_robot=None,
    linearisations: Sequence | None = None,
) -> RobustMargins:
    """The robust margins of `controller` (anything with `linearised(q*)`) over `uncertainty`
    around `robot` (the controller's model), at `poses`: the plant's actuation delay is its
    nominal `plant_delay` (samples) + each corner's extra delay, whatever part of it the
    controller models; `damping` (nv,) is the nominal viscous
    damping (N·m·s/rad) the friction scale multiplies; `dynamics` (theta -> (H, dg/dq)) the
    plant that runs (e.g. MuJoCo's), compiled from `dynamics_robot` (default `robot`): its
    difference from that robot's Pinocchio model is added to every corner. margins=False
    computes the radius alone. linearisations: the controller's `linearised(q)` at each pose
    when the caller has them already.

    The controller is linearised once per pose, whatever the corner (only the plant changes),
    and every corner at every pose is solved together (analysis/stacked.py): the corners' radii
    in one stacked `eigvals` per matrix size, then every corner's and pose's margin searches
    side by side, one batch per step."""
    loops = Loops()
    return loops.run(
        robust_margins_search(
            loops,
            controller,
            robot,
            poses,
            ts,
            damping,
            uncertainty,
            plant_delay,
            margins,
            dynamics,
            dynamics_robot,
            linearisations,
        )
    )


def robust_margins_search(
    loops: Loops,
    controller,
    robot,
    poses: Sequence[tuple[str, np.ndarray]],
    ts: float,
    damping: np.ndarray,
    uncertainty: UncertaintySet,
    plant_delay: int = 0,
    margins: bool = True,
    dynamics: Dynamics | None = None,
    dynamics_robot=None,
    linearisations: Sequence | None = None,
) -> Search[RobustMargins]:
    """`robust_margins` as a search (analysis/stacked.py) whose loops `loops` answers (the
    poses are checked at once)."""
    if not poses:
        raise BadArgument("poses", "must name at least one pose")
    return _robust_search(
        loops,
        controller,
        robot,
        poses,
        ts,
        damping,
        uncertainty,
        plant_delay,
        margins,
        dynamics,
        dynamics_robot,
        linearisations,
    )


def _robust_search(
    loops: Loops,
    controller,
    robot,
    poses: Sequence[tuple[str, np.ndarray]],
    ts: float,
    damping: np.ndarray,
    uncertainty: UncertaintySet,
    plant_delay: int,
    margins: bool,
    dynamics: Dynamics | None,
    dynamics_robot,
    linearisations: Sequence | None,
) -> Search[RobustMargins]:
    if not np.any(np.asarray(damping, float)) and uncertainty.friction_scale != (1.0, 1.0):
        # no damping to scale: the friction corners are the same plant (Coulomb friction has no
        # first-order term), so they are analysed once
        uncertainty = dataclasses.replace(uncertainty, friction_scale=(1.0, 1.0))
    plants_of = _CornerPlants(robot, uncertainty, dynamics, dynamics_robot)
    names, n = robot.joint_names_v, robot.nv
    if linearisations is None:
        linearisations = linearisations_at(controller, poses)
    pose_plants = [
        plants_of.at_pose(np.asarray(q, float), ts, damping, plant_delay) for _, q in poses
    ]
    corners = uncertainty.corners()

    def key(corner: Corner) -> tuple[float, float, float]:
        return (corner.mass_scale, corner.payload_kg, corner.friction_scale)

    corner_loops = [
        Loop(plants[key(corner)], lin, corner.extra_delay)
        for plants, lin in zip(pose_plants, linearisations, strict=True)
        for corner in corners
    ]
    corner_radii = iter((yield corner_loops))
    worst: tuple[float, Corner, str, Loop] | None = None
    per_corner: dict[Corner, tuple[float, str]] = {}
    # the body/friction corners at no extra delay, at each pose: their radius
    nominal_radii: list[dict[tuple[float, float, float], float]] = []
    loop_of = iter(corner_loops)
    for label, _ in poses:
        nominal_radius: dict[tuple[float, float, float], float] = {}
        for corner in corners:
            r, loop = next(corner_radii), next(loop_of)
            if corner.extra_delay == 0:
                nominal_radius[key(corner)] = r
            if worst is None or r > worst[0]:
                worst = (r, corner, label, loop)
            if corner not in per_corner or r > per_corner[corner][0]:
                per_corner[corner] = (r, label)
        nominal_radii.append(nominal_radius)
    assert worst is not None  # poses is not empty
    radius, corner, pose, worst_loop = worst
    result = RobustMargins(
        uncertainty,
        radius,
        corner,
        pose,
        unstable_mode_joints(loops.matrices([worst_loop])[0], n, names),
        per_corner=[
            {"corner": c.as_dict(), "label": c.label, "radius": r, "pose": p}
            for c, (r, p) in per_corner.items()
        ],
    )
    if margins:
        delay_searches, delay_where, unstable_nominal = _delay_searches(
            poses, pose_plants, linearisations, nominal_radii
        )
        inertia_searches, inertia_where = _inertia_searches(
            poses, pose_plants, linearisations, uncertainty
        )
        delays, ends = yield from together([together(delay_searches), together(inertia_searches)])
        delay_best = _smallest_delay(delays, delay_where)
        inertia_unstable, low_end, high_end = _binding_ends(ends, inertia_where)
        if not unstable_nominal and delay_best is not None:
            result.delay_margin, result.delay_margin_at_limit, result.delay_margin_binds = (
                delay_best
            )
        if not inertia_unstable:
            result.inertia_margin = (low_end[0], high_end[0])
            result.inertia_margin_at_limit = (low_end[1], high_end[1])
            result.inertia_margin_binds = f"low end: {low_end[2]}; high end: {high_end[2]}"
    return result


_Key = tuple[float, float, float]  # (mass scale, payload, friction scale)
_End = tuple[float, bool, str]  # an inertia margin's end: (alpha, at the search limit?, where)


def _delay_searches(
    poses: Sequence[tuple[str, np.ndarray]],
    pose_plants: list[dict[_Key, SampledPlant]],
    linearisations: Sequence,
    nominal_radii: list[dict[_Key, float]],
) -> tuple[list[Search[int | None]], list[str], bool]:
    """The delay margin's searches at each body/friction corner stable without extra delay, at
    each pose, what each is called, and whether some such corner is unstable."""
    searches: list[Search[int | None]] = []
    where: list[str] = []
    unstable_nominal = False
    for (label, _), plants, lin, radii in zip(
        poses, pose_plants, linearisations, nominal_radii, strict=True
    ):
        for key, r0 in radii.items():
            unstable_nominal |= r0 >= _STABLE
            if r0 < _STABLE:
                searches.append(delay_margin_search(plants[key], lin))
                where.append(f"{Corner(0, *key).label}, at {label}")
    return searches, where, unstable_nominal


def _smallest_delay(
    delays: Sequence[int | None], where: Sequence[str]
) -> tuple[int, bool, str] | None:
    """(the smallest delay margin, at the search limit?, where), the first of equals."""
    best: tuple[int, bool, str] | None = None
    for d, at in zip(delays, where, strict=True):
        if d is not None and (best is None or d < best[0]):
            best = (d, d == MAX_EXTRA_DELAY, at)
    return best


def _inertia_searches(
    poses: Sequence[tuple[str, np.ndarray]],
    pose_plants: list[dict[_Key, SampledPlant]],
    linearisations: Sequence,
    uncertainty: UncertaintySet,
) -> tuple[list[Search[tuple[float, float] | None]], list[str]]:
    """The inertia margin's searches at each (payload, friction) corner at the nominal mass,
    stable at every delay 0..D, at each pose, and what each is called."""
    searches: list[Search[tuple[float, float] | None]] = []
    where: list[str] = []
    for (label, _), plants, lin in zip(poses, pose_plants, linearisations, strict=True):
        for payload in dict.fromkeys((0.0, uncertainty.payload_kg)):
            for friction in uncertainty.frictions():
                plant = plants[(1.0, payload, friction)]
                stable = _stable_at_delays(plant, lin, uncertainty.delay_samples)
                searches.append(_inertia_ends(stable))
                where.append(f"payload {payload:.3g} kg, friction x{friction:g}, at {label}")
    return searches, where


def _binding_ends(
    ends: Sequence[tuple[float, float] | None], where: Sequence[str]
) -> tuple[bool, _End, _End]:
    """(unstable at alpha = 1 somewhere?, the low end, the high end), each end (alpha, at the
    search limit?, where): the binding one over the searches' ends."""
    low_end: _End = (ALPHA_RANGE[0], True, "")
    high_end: _End = (ALPHA_RANGE[1], True, "")
    inertia_unstable = False
    for found, at in zip(ends, where, strict=True):
        if found is None:
            inertia_unstable = True
            continue
        lo, hi = found
        at_lo, at_hi = lo == ALPHA_RANGE[0], hi == ALPHA_RANGE[1]
        if lo > low_end[0] or (lo == low_end[0] and not at_lo):
            low_end = (lo, at_lo, at)
        if hi < high_end[0] or (hi == high_end[0] and not at_hi):
            high_end = (hi, at_hi, at)
    return inertia_unstable, low_end, high_end
