"""The closed-loop margins of a scenario's NPGMV design and of the baselines on the same plant,
worst over the poses (npgmv_robotics.analysis.margins), as a plain-data report; and the start-up
check of a run. `npgmv-robotics analyze` prints and plots the report (app/margins_table.py)."""

from __future__ import annotations

import warnings
from typing import Any, cast

import numpy as np

from npgmv_robotics.analysis.margins import (
    PoseMargins,
    linearisations_at,
    pose_margins_search,
    poses_to_analyze,
)
from npgmv_robotics.analysis.robust import RobustMargins, UncertaintySet, robust_margins_search
from npgmv_robotics.analysis.stacked import Loops, Search, together
from npgmv_robotics.errors import ConfigError
from npgmv_robotics.loop.blas import one_blas_thread
from npgmv_robotics.scenario.schema import Config
from npgmv_robotics.scenario.setup import Setup, build_controller, plant_damping

__all__ = ["KINDS", "analyze", "check_closed_loop"]

KINDS = ("npgmv", "pd", "computed_torque")


def _unchecked(config: Config) -> Config:
    """The config with controller.stability_check = "off": the analysis analyses any design."""
    return config.with_values(**{"controller.stability_check": "off"})


def uncertainty_of(setup: Setup) -> UncertaintySet:
    """The scenario's [uncertainty] set, its payload's default from the controller's model."""
    return UncertaintySet.from_settings(setup.config.uncertainty, setup.robot)


def robust_row(setup: Setup, controller, poses, margins: bool = True) -> dict:
    """The robust margins (analysis/robust.py) of a built controller over the scenario's
    [uncertainty] set around the controller's model, as plain data."""
    loops = Loops()
    return loops.run(_robust_search(loops, setup, controller, poses, margins)).as_dict()


def _robust_search(
    loops: Loops, setup: Setup, controller, poses, margins: bool, linearisations=None
) -> Search[RobustMargins]:
    """`robust_row`'s margins as a search (analysis/stacked.py) that `loops` answers."""
    dynamics = getattr(setup.plant, "linearised_dynamics", None)
    return robust_margins_search(
        loops,
        controller,
        setup.robot,
        poses,
        setup.reference.ts,
        plant_damping(setup.config, setup.robot),
        uncertainty_of(setup),
        plant_delay=setup.loop.actuation_delay,
        margins=margins,
        dynamics=dynamics,
        dynamics_robot=setup.plant_robot if dynamics is not None else None,
        linearisations=linearisations,
    )


def _controller_margins(
    setup: Setup,
    kind: str,
    horizon: int | None,
    poses,
    margins: bool,
    robust: bool = False,
    robust_detail: bool = True,
    frequency: bool = False,
) -> dict:
    config = _unchecked(setup.config)
    controller = build_controller(config, setup.robot, kind, horizon)
    # the plant's own H and dg/dq where it has them (MuJoCo's compiled inertias), else Pinocchio's
    dynamics = getattr(setup.plant, "linearised_dynamics", None)
    # linearised once per pose: the nominal and the robust analyses change only the plant; the
    # searches of both run side by side, each step's closed loops solved in one batch
    linearisations = linearisations_at(controller, poses)
    loops = Loops()
    searches: list[Search[Any]] = [
        pose_margins_search(
            loops,
            controller,
            setup.plant_robot,
            poses,
            setup.reference.ts,
            plant_damping(setup.config, setup.plant_robot),
            setup.loop.actuation_delay,
            margins=margins,
            plant_dynamics=dynamics,
            linearisations=linearisations,
        )
    ]
    if robust:
        searches.append(
            _robust_search(loops, setup, controller, poses, robust_detail, linearisations)
        )
    found = loops.run(together(searches))
    results: list[PoseMargins] = found[0]
    worst = max(results, key=lambda r: r.radius)
    plan = getattr(controller, "plan", None)  # NPGMV's step plan (law/step_plan.py)
    row: dict[str, Any] = {
        "controller": kind,
        "horizon": horizon if kind == "npgmv" else None,
        # how the online step runs: the solve of condition (40), and the fused linear part
        "solve_path": None if plan is None else plan.describe(),
        "fused_channels": None if plan is None or not plan.fused else plan.channels,
        "worst_radius": worst.radius,
        "worst_pose": worst.label,
        "worst_q": [float(x) for x in worst.q],
        "mode_joints": worst.mode_joints,
        "stable": bool(worst.radius < 1.0),
        "poles_at_worst": [[float(p.real), float(p.imag)] for p in worst.poles],
        "per_pose": [],
    }
    for r in results:
        entry = {"pose": r.label, "radius": r.radius}
        if margins:
            entry["delay_margin"] = r.delay_margin
            entry["inertia_margin"] = None if r.inertia_margin is None else list(r.inertia_margin)
        row["per_pose"].append(entry)
    if margins:
        delays = [(r.delay_margin if r.delay_margin is not None else -1, r.label) for r in results]
        d, at = min(delays)
        row["delay_margin"], row["delay_margin_pose"] = (None if d < 0 else d), at
        intervals = [r.inertia_margin for r in results]
        if any(i is None for i in intervals):
            row["inertia_margin"] = None
        else:
            bounds = cast("list[tuple[float, float]]", intervals)  # none is None
            row["inertia_margin"] = [max(i[0] for i in bounds), min(i[1] for i in bounds)]
    if robust:
        row["robust"] = found[1].as_dict()
    if frequency:  # analysis/frequency_report.py (python-control)
        from npgmv_robotics.analysis.frequency_report import frequency_row

        row["frequency"] = frequency_row(
            controller,
            setup.plant_robot,
            poses,
            [r.radius for r in results],
            setup.reference.ts,
            plant_damping(setup.config, setup.plant_robot),
            setup.loop.actuation_delay,
            dynamics,
        )
    return row


def analyze(
    setup: Setup,
    kinds=KINDS,
    horizon: int | None = None,
    margins: bool = True,
    poses=None,
    robust: bool = True,
    robust_detail: bool | None = None,
    frequency: bool = False,
) -> dict:
    """The margins of each controller kind against the scenario's plant, worst over the poses
    (default `poses_to_analyze`: along the reference, the reference pose, limit corners), and
    with `robust` each controller's robust margins over the scenario's [uncertainty] set
    (analysis/robust.py) under "robust" (its delay and inertia margins with `robust_detail`,
    default `margins`; the radius alone otherwise); with `frequency` (python-control:
    `frequency.available()`) the frequency-domain margins under "frequency"
    (analysis/frequency_report.py)."""
    # small matrices: BLAS threads only fight (500x on expm); one_blas_thread keeps the controller
    # that found the BLAS libraries (threadpool_limits resolves them anew: up to 30 ms a call)
    with one_blas_thread():
        return _analyze(setup, kinds, horizon, margins, poses, robust, robust_detail, frequency)


def _analyze(setup, kinds, horizon, margins, poses, robust, robust_detail, frequency=False) -> dict:
    poses = poses_to_analyze(setup.plant_robot, setup.reference) if poses is None else poses
    horizon = setup.config.controller.horizon if horizon is None else horizon
    return {
        "robot": setup.robot.name,
        "ts": setup.reference.ts,
        "plant_delay": setup.loop.actuation_delay,
        "controller_delay": setup.config.controller.delay,
        "poses": [label for label, _ in poses],
        # each pose's joint coordinates, and at a limit corner which limit each joint is at
        "pose_coordinates": [np.asarray(q, float).tolist() for _, q in poses],
        "pose_limits": [_limit_sides(setup.plant_robot, label, q) for label, q in poses],
        "joint_names": list(setup.plant_robot.joint_names_v),
        "uncertainty": uncertainty_of(setup).as_dict() if robust else None,
        "controllers": [
            _controller_margins(
                setup,
                k,
                horizon,
                poses,
                margins,
                robust,
                margins if robust_detail is None else robust_detail,
                frequency,
            )
            for k in kinds
        ],
    }


def _limit_sides(robot, label: str, q) -> list[str | None] | None:
    """At a limit corner of `poses_to_analyze` (label "corner c"), per joint "lower" or "upper"
    (the limit it stands 5 % inside of) or None (an unlimited joint, at the reference pose);
    None for the other poses."""
    if not label.startswith("corner "):
        return None
    lo, hi = robot.coordinate_limits()
    sides: list[str | None] = []
    for j, value in enumerate(np.asarray(q, float)):
        if not (np.isfinite(lo[j]) and np.isfinite(hi[j])):
            sides.append(None)
        else:
            sides.append("upper" if value > 0.5 * (lo[j] + hi[j]) else "lower")
    return sides


def check_closed_loop(setup: Setup, kind: str, horizon: int | None, mode: str) -> float | None:
    """The start-up check of a run: the closed loop linearised at the poses of
    `poses_to_analyze` must have every pole inside the unit circle; mode "error" refuses a design
    that fails it (one line naming the pose and the joints of the unstable mode), "warn" warns,
    "off" skips. Returns the worst pole radius (None when skipped)."""
    if mode == "off":
        return None
    with warnings.catch_warnings():
        if mode == "warn":
            warnings.simplefilter("ignore")  # the run builds it again and warns then
        build_controller(setup.config, setup.robot, kind, horizon)  # Theorem 4.1 first
    row = analyze(setup, (kind,), horizon, margins=False, robust=False)["controllers"][0]
    if row["stable"]:
        return row["worst_radius"]
    hint = {
        "npgmv": "raise controller.rho or controller.horizon, lower the weighting's gains "
        "(controller.kd, controller.kp), or model the delay (controller.delay)",
        "pd": "lower controller.kd and controller.kp",
        "computed_torque": "lower controller.kd and controller.kp",
    }[kind]
    message = (
        f"{kind}: the closed loop is predicted unstable (pole radius "
        f"{row['worst_radius']:.4f} >= 1 at the pose {row['worst_pose']}, mode in "
        f"{', '.join(row['mode_joints']) or 'all joints'}); {hint}"
    )
    if mode == "error":
        raise ConfigError(
            "controller.stability_check",
            message + ', or set controller.stability_check = "warn" to run it anyway',
        )
    warnings.warn(message + "; running it anyway", stacklevel=2)
    return row["worst_radius"]
