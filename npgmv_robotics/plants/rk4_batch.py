"""Several rk4 plants stepped together in batched state (issue 22, target 4): the K corners of an
uncertainty set a design is simulated under, one `step()` per control sample.

`RK4Batch(plants, duration)` takes K `RK4Plant`s (one per corner: each its own Pinocchio model,
e.g. `Robot.with_model_error`'s mass scale and payload, and its own friction) and the control
sample's duration. The corners' joint coordinates and velocities are the rows of (K, nv) arrays;
each RK4 stage of eq. (47) is K `pinocchio.aba` calls (aba takes one model, so the corners' calls
cannot be merged; `pinocchio.abaInParallel` batches states of one model only) and one NumPy
expression over all K rows for the rest of the substep, in `RK4Plant`'s order of operations:
each corner's states equal its plant's own `apply` bit for bit (tests/test_batched_plants.py).
What the batch saves is `RK4Plant.apply`'s Python around its aba calls, paid once for K corners
instead of K times (on Panda, 8 aba calls are 23 of the 57 µs of an apply): the whole loop of
K corners ran faster than K `simulate` runs by 1.1x-1.2x at K = 2, 1.2x-1.4x at K = 4 and
1.4x-1.8x at K = 8, Panda and the two-link arm, in wall and CPU time
(`npgmv_robotics.app.bench_batch`, benchmarks/batched_plants.py).

`batch.plants[k]` is corner k's plant view (`reset`, `measure`, `state`, `apply`: `apply` only
records the torque) for `npgmv_robotics.loop.together.simulate_together`, which runs the K closed
loops in lock step and calls `step()` once per sample.

Only the explicit part of `RK4Plant` is batched: joints whose configuration is their coordinate
(`Robot.is_euclidean`: revolute and prismatic joints), no Coulomb friction, and viscous damping
mild enough that `RK4Plant` keeps it inside the RK4 stages (h λ_max(H⁻¹ B_v) < `MILD_DAMPING`,
Panda's 0.003 N·m·s/rad); a corner that needs the implicit friction step is refused, naming it.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from npgmv_robotics.errors import BadArgument, show
from npgmv_robotics.plants.base import PlantStopped, checked_vector
from npgmv_robotics.plants.rk4 import RK4Plant, rk4_step

__all__ = ["RK4Batch", "CornerPlant"]


class RK4Batch:
    """K `RK4Plant`s advanced together (module docstring): `plants[k]` is corner k's plant view,
    `step()` takes one control sample of `duration` s for all of them."""

    def __init__(self, plants: Sequence[RK4Plant], duration: float) -> None:
        plants = list(plants)
        if not plants or not all(isinstance(p, RK4Plant) for p in plants):
            raise BadArgument("plants", f"must be one or more RK4Plants, got {show(plants)}")
        if not (isinstance(duration, (int, float)) and duration > 0 and math.isfinite(duration)):
            raise BadArgument("duration", f"must be > 0 s and finite, got {show(duration)}")
        nv = plants[0].nv
        sizes = sorted({p.nv for p in plants})
        if len(sizes) != 1:
            raise BadArgument("plants", f"have different joint counts ({sizes})")
        substeps = sorted({p.substeps_for(duration) for p in plants})
        if len(substeps) != 1:
            raise BadArgument(
                "plants",
                f"take different substeps per sample ({substeps}): one step() takes the same "
                "substeps for every corner",
            )
        self.duration, self.substeps, self.nv = float(duration), substeps[0], nv
        for k, p in enumerate(plants):
            # RK4Plant's own switches (_substep): implicit friction when stiff or Coulomb
            why = (
                "non-Euclidean joints (continuous or floating)"
                if not p.robot.is_euclidean
                else p.implicit_part(self.duration)
            )
            if why:
                raise BadArgument(
                    "plants",
                    f"corner {k} ({p.robot.name}) has {why}: RK4Batch steps only what "
                    "RK4Plant keeps explicit; simulate that corner on its own",
                )
        self._models = [p.robot.model for p in plants]
        self._datas = [m.createData() for m in self._models]
        self._damped = [bool(np.any(p.viscous)) for p in plants]
        self._b = np.stack([np.asarray(p.viscous, dtype=float) for p in plants])  # (K, nv)
        K = len(plants)
        self.q, self.v, self.tau = np.zeros((K, nv)), np.zeros((K, nv)), np.zeros((K, nv))
        self.t = 0.0
        self.plants = [CornerPlant(self, k, p) for k, p in enumerate(plants)]

    def _accelerations(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Each corner's aba at its row of (q, v) under tau, less B_v v where it is damped."""
        aba, out = pin.aba, np.empty_like(q)
        forces = tau - self._b * v  # RK4Plant's tau - b * v, every row at once
        for k, (m, d, damped) in enumerate(zip(self._models, self._datas, self._damped)):
            out[k] = aba(m, d, q[k], v[k], forces[k] if damped else tau[k])
        return out

    def step(self) -> None:
        """Advance every corner one control sample under the torque its view was given:
        `substeps` RK4 steps, `RK4Plant`'s own (`rk4_step`) on the rows at once."""
        h = self.duration / self.substeps
        q, v, tau, acc = self.q, self.v, self.tau, self._accelerations
        for _ in range(self.substeps):
            q, v = rk4_step(q, v, tau, h, acc, operator.add)
        if not (math.isfinite(float(q.sum())) and math.isfinite(float(v.sum()))):
            bad = [k for k in range(len(q)) if not np.all(np.isfinite(q[k]) & np.isfinite(v[k]))]
            raise PlantStopped(
                f"rk4 plant (batched): non-finite state in corner(s) {bad or 'unknown'} at "
                f"t = {self.t + self.duration:.4f} s; the run was stopped"
            )
        self.q[:], self.v[:] = q, v
        self.t += self.duration


class CornerPlant:
    """Corner k of an `RK4Batch` through the `Plant` methods; `apply` records the torque for
    the batch's next `step()`."""

    name = "rk4"

    def __init__(self, batch: RK4Batch, k: int, plant: RK4Plant) -> None:
        self.batch, self.k, self.plant, self.nv = batch, k, plant, plant.nv
        self.robot = plant.robot

    @property
    def t(self) -> float:
        return self.batch.t

    def reset(self, q0: np.ndarray, v0: np.ndarray) -> None:
        """Start this corner at joint coordinates q0 and velocities v0 (nv each); the batch's
        time restarts at 0 (the corners run in lock step)."""
        self.batch.q[self.k] = checked_vector("q0", q0, self.nv)
        self.batch.v[self.k] = checked_vector("v0", v0, self.nv)
        self.batch.t = 0.0

    def measure(self) -> np.ndarray:
        """The joint coordinates now (nv,)."""
        return self.batch.q[self.k].copy()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) now, joint coordinates and velocities."""
        return self.batch.q[self.k].copy(), self.batch.v[self.k].copy()

    def apply(self, tau: np.ndarray, duration: float) -> None:
        """Record tau (nv,) for the batch's next `step()`, which takes the `duration` s."""
        if duration != self.batch.duration:
            raise BadArgument(
                "duration",
                f"must be the batch's control sample, {self.batch.duration:g} s; got "
                f"{show(duration)}",
            )
        tau = np.asarray(tau)
        if tau.shape != (self.nv,) or tau.dtype != np.float64 or not math.isfinite(tau.sum()):
            tau = checked_vector("tau", tau, self.nv)
        self.batch.tau[self.k] = tau

    def substeps_for(self, duration: float) -> int:
        """The RK4 steps a sample takes (the corner's plant's)."""
        return self.plant.substeps_for(duration)

    @property
    def work_per_substep(self) -> float:
        """The corner's plant's figure (for the scenario's time budget)."""
        return self.plant.work_per_substep
