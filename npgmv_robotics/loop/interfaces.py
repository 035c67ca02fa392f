"""The small interface every controller has, and what the simulator hands it each step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Preview:
    """The reference as a controller sees it at step i (time t = i Ts).

    q: (L+1, nv) desired joint coordinates (`Robot.coordinates`: joint angles in rad, prismatic
    displacements in m, a continuous joint's angle; never Pinocchio's nq-sized configuration)
    at t, t+Ts, ..., t+L Ts (held after the reference ends);
    v, a: (nv,) desired velocity (rad/s) and acceleration (rad/s^2) at t.
    """

    index: int
    t: float
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray


_new_object = object.__new__


def make_preview(index: int, t: float, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> Preview:
    """`Preview(index, t, q, v, a)`, the same object, at a third of the cost: the fields go
    into the instance's dict at once instead of through the frozen dataclass's five
    `object.__setattr__` calls (Preview has no `__post_init__` to skip). The loop makes one per
    sample."""
    preview = _new_object(Preview)
    fields = preview.__dict__
    fields["index"], fields["t"], fields["q"], fields["v"], fields["a"] = index, t, q, v, a
    return preview


@dataclass(frozen=True)
class LinearController:
    """A controller linearised about a pose held at rest (constant reference q* = the pose):

        x_c(t+1) = A x_c(t) + B dq(t),    dtau(t) = C x_c(t) + D dq(t),

    dq the measured joint coordinates less q*, dtau the torque less its value at the pose
    (N·m or N). A controller that offers `linearised(q_star) -> LinearController` can be
    analysed (`npgmv_robotics.analysis.margins`)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


class Controller(Protocol):
    """Anything with `reset()` and `step(q_measured, preview) -> tau` (N·m or N).

    A controller may also offer `estimate() -> ndarray`, its belief of [q, q_dot] (2 nv,) after
    the last step (the state estimate its torque was computed from); the loop then records it
    (`SimulationResult.q_hat`, `v_hat`)."""

    name: str
    preview_samples: int  # L: how many samples beyond t the controller looks at

    def reset(self) -> None:
        """Forget the past: the next step is the first of a run."""

    def step(self, q_measured: np.ndarray, preview: Preview) -> np.ndarray:
        """One control step: the measured joint coordinates (nv,) and the reference preview in,
        the joint torques (nv,) (N·m or N) out."""


class ReferenceLike(Protocol):
    """What the loop reads of a joint reference: a sampled `Reference` or an `OnlineReference`.

    Row i of `q` is the desired joint coordinates at t = i * ts; `sample(i)` is (q, v, a) at
    sample i, each (n,); `window(i, length)` the positions at samples i..i+length,
    (length + 1, n)."""

    @property
    def ts(self) -> float: ...

    @property
    def n_samples(self) -> int: ...

    @property
    def n_joints(self) -> int: ...

    @property
    def duration_s(self) -> float: ...

    @property
    def times(self) -> np.ndarray: ...

    @property
    def q(self) -> np.ndarray: ...

    def sample(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def window(self, i: int, length: int) -> np.ndarray: ...


@runtime_checkable
class Plant(Protocol):
    """A simulator or a robot driver, in joint coordinates (nv of them: joint angles in rad,
    prismatic displacements in m, a continuous joint's angle accumulated over turns), taking joint
    torques (N·m or N) held over each control interval. The loop owns saturation, actuation delay
    and measurement noise, so a plant implements only these four methods.

    A simulator may also say how much work a sample is, for the scenario's budget
    (npgmv_robotics/scenario/budget.py), before any step: `substeps_for(duration) -> int`, the
    integration steps `apply(tau, duration)` will take (raising BadArgument("substeps") beyond
    what it will ever run), and `work_per_substep`, roughly one step's cost in pinocchio.aba
    calls. A plant without them is counted as plant.substeps RK4 steps."""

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
