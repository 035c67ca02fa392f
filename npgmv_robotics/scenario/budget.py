"""Bounds from a budget: every size a scenario implies (horizon, delays, substeps, reference
samples) is checked against the memory and time it would take, before anything is allocated.

The estimates are deliberately simple, and generous to the user:

- a general NPGMV design holds about 8 dense (m(N+1))² matrices (V_N, Y, P_CN, F_CN⁰, ...) and
  costs about (m(N+1))³ flops to factor, plus one Python iteration per block pair (N+1)²; its
  online step about 2 (m(N+1))² flops;
- a structured design (the same gains on every joint: law/structured.py, law/fused.py) holds
  about 14 single-channel (N+1)² matrices and the m(N+1) x n_x predictions, costs about
  4 (N+1)³ flops to build and its step about 2 m (N+1)² flops;
- the predictor holds k blocks n_x × m; the closed-loop analysis eigen-solves matrices of size
  2m + d_p m + n_x + k m at each pose;
- a run holds about 10 arrays of T × nv samples and costs T (a step + the plant's sample): the
  plant's sample is the substeps it takes (`substeps_for(ts)`: the MuJoCo plant raises its own for
  RK4 on stiff damping) times its work per substep (`work_per_substep`, in pinocchio.aba calls);
  without a plant, plant.substeps RK4 steps of 4 aba calls.

A size beyond the budget is refused in one line giving the estimate and the limit; a run
estimated to take more than `WARN_RUN_S` is warned about.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from npgmv_robotics.errors import BadArgument, ConfigError, notify
from npgmv_robotics.law.npgmv import MAX_STACKED_SIZE, design_bytes
from npgmv_robotics.plants.base import MAX_SUBSTEPS

if TYPE_CHECKING:
    from npgmv_robotics.scenario.schema import Config

__all__ = [
    "MEMORY_LIMIT_BYTES",
    "TIME_LIMIT_S",
    "WARN_RUN_S",
    "check_design_sizes",
    "check_plant_work",
    "plant_substeps",
    "max_reference_samples",
    "estimate_run_s",
    "warn_if_long",
]

MEMORY_LIMIT_BYTES = 2 * 1024**3  # what one run may allocate
TIME_LIMIT_S = 6 * 3600.0  # what one run may take
WARN_RUN_S = 60.0
MAX_BUILD_S = 60.0  # the controller's offline design
_FLOPS = 1e9  # a conservative dense-algebra rate on one core
_ABA_S = 3e-6  # one pinocchio.aba call on a 7-DOF arm, Python included
_COUPLED_BLOCK_S = 10e-6  # one predicted state of the coupled step: Pinocchio calls and Python
_MAX_ANALYSIS_SIZE = 2000  # closed-loop matrices the margins analysis eigen-solves


def _gib(b: float) -> str:
    return f"{b / 1024**3:.3g} GiB"


def duration_text(s: float) -> str:
    return f"{s:.3g} s" if s < 120 else f"{s / 60:.3g} min" if s < 7200 else f"{s / 3600:.3g} h"


def _design_memory(nv: int, N: int, structured: bool) -> float:
    """The law's own estimate (`law.npgmv.design_bytes`), plus the structured design's
    m(N+1) x n_x predictions."""
    per_channel = design_bytes(N + 1, nv * (N + 1), structured, False)
    return per_channel + (8.0 * 3 * nv * (N + 1) * 4 * nv if structured else 0.0)


def check_design_sizes(
    config: Config,
    nv: int,
    horizon: int | None = None,
    key: str = "controller.horizon",
    structured: bool = False,
) -> None:
    """Refuse a horizon or delays whose design would not fit the budget (before any
    allocation). structured: the design takes the structured solve
    (`scenario.npgmv_is_structured`), whose matrices are per joint."""
    c, p = config.controller, config.plant
    N = c.horizon if horizon is None else horizon
    size = (N + 1) if structured else nv * (N + 1)
    memory = _design_memory(nv, N, structured)
    build_s = _build_s(nv, N, structured)
    if nv * (N + 1) > MAX_STACKED_SIZE:
        raise ConfigError(
            key,
            f"N = {N} with {nv} joints stacks {nv * (N + 1)} values over the horizon; the "
            f"limit is {MAX_STACKED_SIZE}: choose N <= {max_horizon(nv, structured)}",
        )
    if memory > MEMORY_LIMIT_BYTES or build_s > MAX_BUILD_S:
        kind = "per-joint matrices" if structured else "matrices"
        raise ConfigError(
            key,
            f"N = {N} with {nv} joints needs about {_gib(memory)} and "
            f"{duration_text(build_s)} to build ({kind} of size {size}); the limit "
            f"is {_gib(MEMORY_LIMIT_BYTES)} and {duration_text(MAX_BUILD_S)}: choose "
            f"N <= {max_horizon(nv, structured)}",
        )
    n_x = nv * 4
    analysis = 2 * nv + p.delay * nv + n_x + c.delay * nv
    if analysis > _MAX_ANALYSIS_SIZE:
        room = max(0, (_MAX_ANALYSIS_SIZE - 2 * nv - n_x) // nv)
        if c.delay_given:
            name, d = (
                ("plant.delay", p.delay) if p.delay >= c.delay else ("controller.delay", c.delay)
            )
            advice = f"plant.delay + controller.delay at most {room} samples"
        else:  # controller.delay follows plant.delay
            name, d = "plant.delay", p.delay
            advice = (
                f"at most {room // 2} samples (controller.delay follows it), or set "
                "controller.delay"
            )
        raise ConfigError(
            name,
            f"{d} samples with {nv} joints makes a closed loop of "
            f"{analysis} states to analyse; the limit is {_MAX_ANALYSIS_SIZE}: "
            f"choose {advice}",
        )
    if p.substeps > MAX_SUBSTEPS:
        raise ConfigError(
            "plant.substeps",
            f"{p.substeps} integration steps per sample; the limit is {MAX_SUBSTEPS}",
        )


def plant_substeps(config: Config, plant: Any = None) -> int:
    """The integration steps per sample the plant will take: what it says it chooses for the
    sample time (`plant.substeps_for(controller.ts)`), else plant.substeps (a plant without
    `substeps_for`, e.g. a robot driver, is counted as plant.substeps)."""
    substeps_for = getattr(plant, "substeps_for", None)
    if substeps_for is None:
        return config.plant.substeps
    return int(substeps_for(config.controller.ts))


def _damping_key(config: Config) -> str:
    """The key that gave the plant its damping: plant.viscous_friction when set, else the URDF's
    <dynamics damping> (robot.urdf, or robot.model for an example-robot-data arm)."""
    if np.any(np.asarray(config.plant.viscous_friction, dtype=float) > 0):
        return "plant.viscous_friction"
    return "robot.urdf" if config.robot.urdf is not None else "robot.model"


def check_plant_work(
    config: Config,
    plant: Any,
    nv: int,
    n_samples: int,
    structured: bool = False,
    coupled: bool = False,
) -> int:
    """Refuse, before the run, a plant that would choose more than MAX_SUBSTEPS integration steps
    per sample, or whose run would take beyond TIME_LIMIT_S at the substeps it chooses (the
    MuJoCo plant's RK4 raises them on stiff damping: 1e6 N·m·s/rad on a light link is millions);
    one ConfigError naming the damping's key and suggesting implicitfast. Returns the substeps."""
    damping = _damping_key(config)
    advice = (
        'set plant.mujoco_integrator = "implicitfast" (damping taken implicitly, no step limit '
        "from it) or lower the damping"
    )
    try:
        n = plant_substeps(config, plant)
    except BadArgument as exc:
        if exc.argument != "substeps":
            raise
        # the plant's own advice is its message's last clause: the scenario's keys instead
        raise ConfigError(damping, exc.message.rsplit(": ", 1)[0] + ": " + advice) from None
    seconds = n_samples * _sample_cost_s(config, nv, structured, plant, coupled)
    if seconds > TIME_LIMIT_S:
        raised = n > config.plant.substeps
        key = damping if raised else "plant.substeps"
        why = (
            f"the plant takes {n} integration steps per sample (raised from plant.substeps = "
            f"{config.plant.substeps} for its stiff damping)"
            if raised
            else f"{n} integration steps per sample"
        )
        raise ConfigError(
            key,
            f"{why}: {n_samples} samples would take about {duration_text(seconds)}; the limit is "
            f"{duration_text(TIME_LIMIT_S)}" + (f": {advice}" if raised else ""),
        )
    return n


def _build_s(nv: int, N: int, structured: bool = False) -> float:
    if structured:  # the single-channel factor, P_s and the fused product: a few (N+1)^3
        return 4.0 * (N + 1) ** 3 / _FLOPS + (N + 1) * 2e-6
    # Cholesky, two triangular solves with many right sides, products: a few size^3; and the
    # Python loops over block pairs
    size = nv * (N + 1)
    return 3.0 * size**3 / _FLOPS + (N + 1) ** 2 * 2e-6


def max_horizon(nv: int, structured: bool = False) -> int:
    """The largest N whose design fits the budget (and NPGMV's MAX_STACKED_SIZE)."""
    cap = MAX_STACKED_SIZE // max(nv, 1) - 1
    N = 1
    while (
        _design_memory(nv, 2 * N, structured) <= MEMORY_LIMIT_BYTES
        and _build_s(nv, 2 * N, structured) <= MAX_BUILD_S
    ):
        N *= 2
    lo, hi = N, 2 * N  # lo fits, hi does not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        fits = (
            _design_memory(nv, mid, structured) <= MEMORY_LIMIT_BYTES
            and _build_s(nv, mid, structured) <= MAX_BUILD_S
        )
        lo, hi = (mid, hi) if fits else (lo, mid)
    return min(lo, cap)


def _sample_cost_s(
    config: Config, nv: int, structured: bool = False, plant: Any = None, coupled: bool = False
) -> float:
    """Seconds per sample: the controller's step (coupled: W_1k,N evaluated by Pinocchio at
    each of the N+1 predicted states, `_COUPLED_BLOCK_S` each) and the plant's substeps
    (`plant_substeps`) times its work per substep (`work_per_substep` aba calls; 4 without a
    plant)."""
    N1 = config.controller.horizon + 1
    flops = 2 * nv * N1**2 if structured else 4 * (nv * N1) ** 2
    step = 40e-6 + flops / _FLOPS + (N1 * _COUPLED_BLOCK_S if coupled else 0.0)
    work = float(getattr(plant, "work_per_substep", 4.0))
    plant_s = plant_substeps(config, plant) * work * _ABA_S * max(1.0, nv / 7)
    return step + plant_s


def max_reference_samples(
    config: Config, nv: int, structured: bool = False, plant: Any = None, coupled: bool = False
) -> int:
    """The most reference samples a run may have: its arrays within the memory limit and its
    estimated time within the time limit (with the plant's own substeps when it is given, and
    the coupled step's cost when `coupled`)."""
    by_memory = MEMORY_LIMIT_BYTES / (10 * 8 * max(nv, 1))
    by_time = TIME_LIMIT_S / _sample_cost_s(config, nv, structured, plant, coupled)
    return int(min(by_memory, by_time))


def estimate_run_s(
    config: Config,
    nv: int,
    n_samples: int,
    structured: bool = False,
    plant: Any = None,
    coupled: bool = False,
) -> float:
    """Seconds for one run: the design and the samples (each at the substeps and work the plant
    says it takes, when `plant` is given, and with the coupled step's Pinocchio calls when
    `coupled`: `Setup.estimate_run_s` passes both)."""
    N = config.controller.horizon
    per_sample = _sample_cost_s(config, nv, structured, plant, coupled)
    return _build_s(nv, N, structured) + n_samples * per_sample


def warn_if_long(
    config: Config,
    nv: int,
    n_samples: int,
    runs: int = 1,
    structured: bool = False,
    plant: Any = None,
    coupled: bool = False,
) -> float:
    """Notify when the runs are estimated to take more than WARN_RUN_S; returns the estimate.
    n_samples: the reference's own count (`Setup.reference.n_samples`, after it is planned);
    plant: the plant that will run, whose own substeps the estimate then uses; coupled: the
    NPGMV step takes the coupled solve (`Setup.warn_if_long` passes all three)."""
    estimate = runs * estimate_run_s(config, nv, n_samples, structured, plant, coupled)
    if estimate > WARN_RUN_S:
        notify(
            f"this will take about {duration_text(estimate)} ({runs} run{'s' * (runs > 1)} of "
            f"{n_samples} samples, {plant_substeps(config, plant)} substeps each)"
        )
    return estimate
