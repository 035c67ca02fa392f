"""The Plant interface: what the closed loop drives, be it a simulator or a robot.

A plant works in joint coordinates (nv of them: joint angles in rad, prismatic displacements
in m, a continuous joint's angle accumulated over turns like a multi-turn encoder) and takes
joint torques (N·m or N) held constant over each control interval (zero-order hold). The loop
(`npgmv_robotics.loop.simulate`) owns torque saturation, actuation delay and measurement noise,
so a plant implements only these four methods and applies exactly the torque it is given.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from npgmv_robotics.errors import RunStopped

__all__ = ["Plant", "PlantStopped", "checked_vector", "per_joint_friction"]


def per_joint_friction(name: str, value, nv: int) -> np.ndarray:
    """A friction coefficient (scalar or per joint) as a finite, non-negative (nv,) array; one
    ConfigError naming `name` (the config key) otherwise."""
    from npgmv_robotics.errors import ConfigError

    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(nv, float(array))
    if array.shape != (nv,):
        raise ConfigError(name, f"has {array.size} values, the robot has {nv} joints")
    if not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ConfigError(name, f"must be finite and >= 0, got {array.tolist()}")
    return array


def checked_vector(name: str, x, nv: int) -> np.ndarray:
    """`x` as a float (nv,) array, finite; one ConfigError on "plant" naming `name` otherwise
    (the boundary check of every plant's reset and apply)."""
    from npgmv_robotics.errors import ConfigError

    x = np.asarray(x, dtype=float)
    if x.shape != (nv,):
        raise ConfigError("plant", f"{name} must have shape ({nv},), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ConfigError("plant", f"{name} contains NaN or infinite entries")
    return x


@runtime_checkable
class Plant(Protocol):
    """A simulator or a robot driver, in joint coordinates."""

    def reset(self, q0: np.ndarray, v0: np.ndarray) -> None:
        """Start from joint coordinates q0 (nv,) and joint velocities v0 (nv,) (rad, rad/s)."""

    def measure(self) -> np.ndarray:
        """The joint coordinates now, shape (nv,), as the encoders read them (noise-free: the
        loop adds measurement noise)."""

    def apply(self, tau: np.ndarray, duration: float) -> None:
        """Apply the joint torques tau (nv,) (N·m or N) for `duration` seconds (zero-order hold),
        then return: the time of the plant has advanced by `duration`."""

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) now: joint coordinates and velocities, shape (nv,) each, for the metrics."""


class PlantStopped(RunStopped):
    """The plant cannot go on: it became unstable or returned something non-finite. The message
    says what, where and when."""
