"""Step times measured side by side, for the bench's targets: every entrant (a controller's step,
pinocchio.aba) is timed at every sample of one recorded closed loop, the entrants in turn at
each sample, so that a slow stretch of a shared machine falls on all of them alike.

A closed loop's rows time each controller in its own run, seconds or minutes apart; on a shared
VM the speed of the machine can change markedly between them (docs/benchmarks.md), and a ratio of
two such medians then says as much about the machine as about the controllers. Here the ratio of two medians is
taken over the same moments.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import pinocchio as pin

from npgmv_robotics.loop.interfaces import Controller, Preview, ReferenceLike


class RecordingController:
    """A controller that keeps the measurement of every step it is given, and otherwise is
    `inner` (its attributes read through)."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.measurements: list[np.ndarray] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def reset(self) -> None:
        self.inner.reset()
        self.measurements = []

    def step(self, q_measured: np.ndarray, preview: Preview) -> np.ndarray:
        self.measurements.append(np.array(q_measured, dtype=float))
        return self.inner.step(q_measured, preview)


def controller_entrant(
    controller: Controller, measurements: list[np.ndarray], reference: ReferenceLike
) -> Callable[[int], object]:
    """`entrant(i)`: the controller's step on recorded measurement i with the preview of sample i
    that the simulator would give it (its own preview length; all formed beforehand, outside the
    timing). The controller is reset first; the samples must then be given in order, as
    `interleaved_times` does."""
    L, ts = controller.preview_samples, reference.ts
    previews = [
        Preview(i, i * ts, reference.window(i, L), *reference.sample(i)[1:])
        for i in range(len(measurements))
    ]
    controller.reset()

    def entrant(i: int) -> object:
        return controller.step(measurements[i], previews[i])

    return entrant


ABA_CALLS_PER_SAMPLE = 8  # aba is timed as the mean of a block of calls: a warm aba, as bench's


def aba_entrant(robot, measurements: list[np.ndarray]) -> Callable[[int], object]:
    """`entrant(i)`: ABA_CALLS_PER_SAMPLE pinocchio.aba calls at the measured pose of sample
    i, at rest, with the gravity torque (the configurations formed beforehand, outside the
    timing); divide its time by ABA_CALLS_PER_SAMPLE. A block rather than one call, so that the
    unit is a warm aba as `bench.time_aba` measures it, not one slowed by the other entrants
    having used the caches just before (which would make every ratio to it look smaller)."""
    model, data = robot.model, robot.data
    qs = [np.array(robot.configuration(q), dtype=float) for q in measurements]
    v = np.zeros(robot.nv)
    taus = [pin.computeGeneralizedGravity(model, data, q).copy() for q in qs]
    aba, block = pin.aba, range(ABA_CALLS_PER_SAMPLE)

    def entrant(i: int) -> object:
        q, tau = qs[i], taus[i]
        for _ in block:
            aba(model, data, q, v, tau)
        return None

    return entrant


def interleaved_times(
    entrants: Mapping[str, Callable[[int], object]],
    samples: int,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, np.ndarray]:
    """The seconds of every entrant's call `entrant(i)`, i = 0 .. samples - 1, as one array per
    entrant: at each sample every entrant is called once, in an order rotated by one from one
    sample to the next (no entrant always first after the others)."""
    names = list(entrants)
    calls = [entrants[name] for name in names]
    k = len(names)
    times = np.empty((k, samples))
    for i in range(samples):
        for j in range(k):
            e = (i + j) % k
            t0 = clock()
            calls[e](i)
            times[e, i] = clock() - t0
    return {name: times[e] for e, name in enumerate(names)}
