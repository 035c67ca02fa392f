"""What every plant shares: the boundary checks of its inputs and the error it stops with. The
`Plant` protocol itself sits beside `Controller` in npgmv_robotics/loop/interfaces.py (the loop
is what drives both); it is re-exported here.

A plant works in joint coordinates (nv of them: joint angles in rad, prismatic displacements
in m, a continuous joint's angle accumulated over turns like a multi-turn encoder) and takes
joint torques (N·m or N) held constant over each control interval (zero-order hold). The loop
(`npgmv_robotics.loop.simulate`) owns torque saturation, actuation delay and measurement noise,
so a plant implements only these four methods and applies exactly the torque it is given.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from npgmv_robotics.errors import BadArgument, RunStopped, show
from npgmv_robotics.loop.interfaces import Plant

__all__ = [
    "MAX_SUBSTEPS",
    "Plant",
    "PlantStopped",
    "checked_substeps",
    "checked_vector",
    "per_joint_friction",
]

#: The most integration steps a plant takes per `apply`, whether asked for (`substeps`) or chosen
#: by the plant itself (the MuJoCo plant's RK4 on stiff damping): beyond it one sample is
#: minutes of work, and a plant refuses rather than runs it.
MAX_SUBSTEPS = 100_000


def checked_substeps(value) -> int:
    """`value` as a substep count in [1, MAX_SUBSTEPS]; one BadArgument naming substeps
    otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise BadArgument("substeps", f"must be an integer >= 1, got {show(value)}")
    if value > MAX_SUBSTEPS:
        raise BadArgument(
            "substeps", f"{value} integration steps per sample; the limit is {MAX_SUBSTEPS}"
        )
    return int(value)


def _real(name: str, value) -> np.ndarray:
    """`value` as a float array when it holds real numbers (ints or floats: not bool, complex,
    strings or objects, which NumPy would convert or half-convert); one BadArgument otherwise."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):  # ragged
        raise BadArgument(name, f"must be real numbers, got {show(value)}") from None
    if raw.dtype.kind not in "iuf":
        raise BadArgument(name, f"must be real numbers, got {show(value)}")
    return np.asarray(raw, dtype=float)


def per_joint_friction(name: str, value, nv: int) -> np.ndarray:
    """A friction coefficient (scalar or per joint) as a finite, non-negative (nv,) array; one
    BadArgument naming `name` (the plant's argument) otherwise."""
    array = _real(name, value)
    if array.ndim == 0:
        array = np.full(nv, float(array))
    if array.shape != (nv,):
        raise BadArgument(name, f"has {array.size} values, the robot has {nv} joints")
    if not np.all(np.isfinite(array)) or np.any(array < 0):
        raise BadArgument(name, f"must be finite and >= 0, got {array.tolist()}")
    return array


def checked_vector(name: str, x, nv: int) -> np.ndarray:
    """`x` as a float (nv,) array, finite; one BadArgument naming `name` otherwise (the boundary
    check of every plant's reset and apply)."""
    x = _real(name, x)
    if x.shape != (nv,):
        raise BadArgument(name, f"must have shape ({nv},), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise BadArgument(name, "contains NaN or infinite entries")
    return x


class PlantStopped(RunStopped):
    """The plant cannot go on: it became unstable or returned something non-finite. The message
    says what, where and when."""


def checked_duration(duration: Any) -> float:
    """`duration` as a float number of seconds, > 0 and finite; one BadArgument otherwise."""
    try:
        duration = float(duration)
    except (TypeError, ValueError):
        raise BadArgument(
            "duration", f"must be a number of seconds > 0, got {show(duration)}"
        ) from None
    if not (duration > 0 and math.isfinite(duration)):
        raise BadArgument("duration", f"must be > 0 s and finite, got {show(duration)}")
    return duration
