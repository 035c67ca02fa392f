"""A reference for any arm when the scenario names no trajectory file, and the reference limits
derived from the URDF.

From the model's reference pose (its SRDF posture, else neutral, inside the limits) every joint
moves by `amplitude` (rad, or m for a prismatic joint) towards the inside of its range, dwells,
and comes back, all through ruckig. Limits: velocity a fraction of the URDF's velocityLimit,
acceleration reaching that speed in ACCEL_TIME_S, jerk reaching that acceleration in JERK_TIME_S.
"""

from __future__ import annotations

import numpy as np

from npgmv_robotics.arm.robot import usable_limit
from npgmv_robotics.errors import BadArgument
from npgmv_robotics.loop.reference import RUCKIG_MAX_DURATION_S, TrajectorySpec, slowest_joint

DEFAULT_VELOCITY = 1.0  # rad/s (m/s): where the URDF gives no usable velocity limit
ACCEL_TIME_S = 0.2  # s from rest to the velocity limit at the acceleration limit
JERK_TIME_S = 0.1  # s from zero to the acceleration limit at the jerk limit
LIMIT_MARGIN = 0.05  # rad (m) kept from each position limit


def reference_velocity_limit(robot, scale: float) -> np.ndarray:
    """scale x the URDF velocityLimit, DEFAULT_VELOCITY where it is zero or infinite (nv,)."""
    vel = robot.velocity_limit
    usable = usable_limit(vel)
    return np.where(usable, scale * np.where(usable, vel, 1.0), DEFAULT_VELOCITY)


def default_trajectory(
    robot, amplitude: float = 0.3, velocity_scale: float = 0.5, dwell_s: float = 0.5
) -> TrajectorySpec:
    """Reference pose -> pose moved by `amplitude` inside the limits -> reference pose."""
    start = robot.coordinates(robot.reference_pose())
    lo, hi = robot.coordinate_limits()
    lo_m, hi_m = lo + LIMIT_MARGIN, hi - LIMIT_MARGIN
    if np.any(start < lo_m - 1e-12) or np.any(start > hi_m + 1e-12):
        start = np.clip(start, lo_m, hi_m)
    room_up, room_down = hi_m - start, start - lo_m
    step = np.where(
        room_up >= room_down, np.minimum(amplitude, room_up), -np.minimum(amplitude, room_down)
    )
    if np.any(np.abs(step) < 1e-3):
        bad = [robot.joint_names_v[i] for i in np.flatnonzero(np.abs(step) < 1e-3)]
        raise BadArgument(
            "robot",
            f"joint range too small for a default reference: "
            f"{', '.join(bad)}; lock them with robot.locked_joints or give "
            "trajectory.file",
        )
    v = reference_velocity_limit(robot, velocity_scale)
    a = v / ACCEL_TIME_S
    j, t_min = slowest_joint(step, v, a, a / JERK_TIME_S)
    if t_min > RUCKIG_MAX_DURATION_S:  # ruckig plans no motion that long
        name = robot.joint_names_v[j]
        full = reference_velocity_limit(robot, 1.0)
        _, t_full = slowest_joint(
            step, full, full / ACCEL_TIME_S, full / ACCEL_TIME_S / JERK_TIME_S
        )
        where = (
            f"velocity_scale {velocity_scale:g} x the velocity limit {full[j]:.6g} of joint {name}"
        )
        raise BadArgument(
            "velocity_scale" if t_full <= RUCKIG_MAX_DURATION_S else "robot",
            f"the default reference moves joint {name} by {step[j]:.6g} at {v[j]:.6g} per s "
            f"({where}): at least {t_min:.4g} s, beyond ruckig's limit of "
            f"{RUCKIG_MAX_DURATION_S:g} s for one motion; "
            + (
                "raise trajectory.velocity_scale"
                if t_full <= RUCKIG_MAX_DURATION_S
                else "raise the URDF's <limit velocity> or give trajectory.file"
            ),
        )
    return TrajectorySpec(
        np.vstack([start, start + step, start]),
        dwell_s=np.array([0.2, dwell_s, dwell_s]),
        max_velocity=v,
        max_acceleration=a,
        max_jerk=a / JERK_TIME_S,
        name=f"default reference of {robot.name}",
    )
