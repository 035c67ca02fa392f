"""K closed loops in lock step over one reference, their plants stepped together (issue 22,
target 4): one design simulated under K corners of an uncertainty set.

`simulate_together(batch, controllers, reference, options)` runs `simulate`'s loop body
(`ClosedLoop.command`: measure, checks, the controller's step, saturation, delay, recording) for
each corner k against `batch.plants[k]`, and after all K commands of a sample calls
`batch.step()` once: a batch whose plant views' `apply` only records the torque
(`npgmv_robotics.plants.rk4_batch.RK4Batch`) then advances every corner in one call. Each corner's
`SimulationResult` is the one `simulate(plant_k, controller_k, reference, options_k)` gives (the
states and torques bit for bit with RK4Batch: tests/test_batched_plants.py), except what
`simulate` times per sample around the plant (plant_time_s, sample_time_s: None here; wall_s is
the batch's whole run, shared).

`options` is one `LoopOptions` for every corner or one per corner (a corner's own actuation
delay or noise seed, e.g. the uncertainty set's extra delay, which is the loop's, not the
plant's). BLAS is held to one thread for the run, as in `simulate`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from npgmv_robotics.errors import BadArgument
from npgmv_robotics.loop.interfaces import Controller, Plant, ReferenceLike
from npgmv_robotics.loop.simulate import ClosedLoop, LoopOptions, SimulationResult

__all__ = ["PlantBatch", "simulate_together"]


class PlantBatch(Protocol):
    """K plant views and the call that advances them all one control sample."""

    plants: Sequence[Plant]

    def step(self) -> None: ...


def simulate_together(
    batch: PlantBatch,
    controllers: Sequence[Controller],
    reference: ReferenceLike,
    options: LoopOptions | Sequence[LoopOptions] = LoopOptions(),
    q0: np.ndarray | None = None,
) -> list[SimulationResult]:
    """Run K closed loops in lock step over the whole reference (module docstring): controller
    k against `batch.plants[k]`, `batch.step()` once per sample; one `SimulationResult` per
    corner, in order. q0: every corner's start (default the reference's first sample), at
    rest."""
    from npgmv_robotics.loop.blas import one_blas_thread

    plants = list(batch.plants)
    controllers = list(controllers)
    K = len(plants)
    if len(controllers) != K:
        raise BadArgument(
            "controllers", f"must be one per corner: {K} plants, {len(controllers)} controllers"
        )
    each = [options] * K if isinstance(options, LoopOptions) else list(options)
    if len(each) != K:
        raise BadArgument(
            "options", f"must be one LoopOptions or one per corner ({K}), got {len(each)}"
        )
    loops = [ClosedLoop(p, c, reference, o, q0) for p, c, o in zip(plants, controllers, each)]
    commands = [loop.command for loop in loops]
    applies = [p.apply for p in plants]
    pairs = list(zip(commands, applies))
    step, ts, T = batch.step, reference.ts, reference.n_samples
    with one_blas_thread():
        wall0 = time.perf_counter()
        for i in range(T):
            for command, apply in pairs:
                apply(command(i), ts)
            step()
        wall = time.perf_counter() - wall0
    return [loop.result(T, wall) for loop in loops]
