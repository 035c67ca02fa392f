"""Metrics of a closed-loop run: the summary numbers of one `SimulationResult` as a JSON-ready
dict (tracking error, torques, saturation, timing) and the run's verdict (ok, saturated,
diverged).

Errors are plain differences q_ref - q, so the arm must have nq == nv (no continuous joints stored
as cos/sin pairs).
"""

from __future__ import annotations

import math

import numpy as np

from npgmv_robotics.errors import BadArgument, show
from npgmv_robotics.loop.simulate import SimulationResult

METRIC_KEYS = (
    "controller",
    "horizon",
    "rms_error_rad",
    "max_error_rad",
    "peak_torque_Nm",
    "saturated_fraction",
    "step_time_us_median",
    "step_time_us_p99",
    "sim_wall_s",
    "duration_s",
    "real_time_factor",
    "status",
    "cause",
)

# A command counts as saturated when |tau_cmd| >= tau_limit * (1 - SAT_RTOL).
SAT_RTOL = 1e-9
# The verdict of a run (`verdict`): "diverged" beyond this tracking error (rad or m) or outside
# the position limits; "saturated" when the torque is at its limit more than this often.
DIVERGED_ERROR = 0.1
SATURATED_FRACTION = 0.2
STATUSES = ("ok", "saturated", "diverged", "stopped")


def tracking_error(result: SimulationResult) -> np.ndarray:
    """(T, nq) error q_ref - q; raises BadArgument unless q and q_ref have the same shape."""
    q, q_ref = np.asarray(result.q, float), np.asarray(result.q_ref, float)
    if q.shape != q_ref.shape or q.ndim != 2:
        raise BadArgument("result.q_ref", f"shape {q_ref.shape} does not match q {q.shape}")
    return q_ref - q


def _plain(value):
    """numpy scalars/arrays (possibly nested in lists, tuples, dicts) to plain Python objects."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def verdict(
    record: dict,
    result: SimulationResult,
    position_limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[str, str | None]:
    """(status, cause) of a finished run: "diverged" when the tracking error exceeds
    DIVERGED_ERROR or a joint left its position limits, "saturated" when the torque was at its
    limit in more than SATURATED_FRACTION of the samples, else "ok" (cause None)."""
    q = np.asarray(result.q, float)
    if position_limits is not None:
        lo, hi = (np.asarray(x, float) for x in position_limits)
        span = np.where(np.isfinite(hi - lo), hi - lo, 0.0)
        outside = (q < lo - 0.01 * span - 1e-6) | (q > hi + 0.01 * span + 1e-6)
        if outside.any():
            i, j = np.argwhere(outside)[0]
            return "diverged", (
                f"joint {j + 1} left its position limits [{lo[j]:.3g}, "
                f"{hi[j]:.3g}] at t = {result.t[i]:.3f} s ({q[i, j]:.3g})"
            )
    if record["max_error_rad"] > DIVERGED_ERROR:
        return "diverged", (
            f"tracking error up to {record['max_error_rad']:.3g} rad, beyond {DIVERGED_ERROR:g}"
        )
    if record["saturated_fraction"] > SATURATED_FRACTION:
        return "saturated", (
            f"the torque is at its limit in {record['saturated_fraction']:.0%} of the samples"
        )
    return "ok", None


def _limits(position_limits, nq: int) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper), each a scalar or (nq,) of real numbers, none NaN, lower <= upper (inf: no
    limit); one BadArgument naming position_limits otherwise."""
    try:
        lo, hi = (np.broadcast_to(np.asarray(x, dtype=float), (nq,)) for x in position_limits)
    except (TypeError, ValueError):
        raise BadArgument(
            "position_limits",
            f"must be a pair (lower, upper) of {nq} numbers each, got {show(position_limits)}",
        ) from None
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
        raise BadArgument(
            "position_limits", f"must have lower <= upper and no NaN, got {show(position_limits)}"
        )
    return lo, hi


def _first_non_finite(
    result: SimulationResult, err: np.ndarray, tau: np.ndarray, tau_cmd: np.ndarray
) -> tuple[int, str] | None:
    """(row, cause) of the first sample with a non-finite q, v, q_ref, tau or tau_cmd, else None."""
    v = np.asarray(result.v, float)
    signals = [("q", result.q), ("q_ref", result.q_ref), ("tau", tau), ("tau_cmd", tau_cmd)]
    if v.shape == err.shape:
        signals.insert(1, ("v", v))
    first: tuple[int, str] | None = None
    for name, values in signals:
        bad = ~np.isfinite(np.asarray(values, float))
        if bad.any():
            i, j = (int(x) for x in np.argwhere(bad)[0])
            if first is None or i < first[0]:
                t = float(result.t[i]) if i < len(result.t) else math.nan
                first = (i, f"non-finite {name} at t = {t:.4f} s (joint {j + 1})")
    return first


def metrics(
    result: SimulationResult,
    tau_limit: np.ndarray | float,
    horizon: int | None = None,
    extra: dict | None = None,
    position_limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """Summary numbers of one run, as a JSON-serialisable dict of plain Python values.

    Keys (see METRIC_KEYS), plus those of `extra` (numpy values in it are converted):
      controller, horizon (the NPGMV prediction horizon N of the paper's Figs. 6-7, None for
      baselines); rms_error_rad (per joint, RMS of q_ref - q over all samples); max_error_rad
      (max |q_ref - q| over joints and samples); peak_torque_Nm (per joint, max |tau| applied);
      saturated_fraction (fraction of samples where any joint's |tau_cmd| >= tau_limit (1 - 1e-9));
      step_time_us_median, step_time_us_p99 (controller step wall time, µs); sim_wall_s;
      duration_s (t[-1]); real_time_factor (duration_s / sim_wall_s; None if sim_wall_s <= 0);
      status and cause (`verdict`, with the joints' position_limits when given). A non-finite
      q, v, q_ref, tau or tau_cmd makes the run "diverged", its cause naming the signal, the
      sample time and the joint; the numbers are then those of the samples before it (None
      when there are none).

    tau_limit: scalar or (nv,) symmetric torque limit (N·m or N), as in LoopOptions.
    """
    if horizon is not None and (
        isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 0
    ):
        raise BadArgument("horizon", f"must be an integer >= 0 or None, got {show(horizon)}")
    err = tracking_error(result)
    if position_limits is not None:
        position_limits = _limits(position_limits, err.shape[1])
    tau = np.asarray(result.tau, float)
    tau_cmd = np.asarray(result.tau_cmd, float)
    steps = np.asarray(result.step_time_s, float)
    T = err.shape[0]
    if T == 0:
        raise BadArgument("result", "empty run (no samples)")
    if tau.shape != tau_cmd.shape or tau.shape[0] != T or steps.shape != (T,):
        raise BadArgument(
            "result",
            f"inconsistent shapes: q {err.shape}, tau {tau.shape}, "
            f"tau_cmd {tau_cmd.shape}, step_time_s {steps.shape}",
        )
    nv = tau.shape[1]
    # a non-finite signal ends what can be measured: the numbers are those of the samples before
    # it (None where there are none), and the run has diverged
    broken = _first_non_finite(result, err, tau, tau_cmd)
    if broken is not None:
        T = broken[0]
        err, tau, tau_cmd, steps = err[:T], tau[:T], tau_cmd[:T], steps[:T]
    limit = np.asarray(tau_limit, float)
    if limit.shape not in ((), (nv,)) or np.any(~(limit > 0)):
        raise BadArgument(
            "tau_limit",
            f"must be a positive scalar or ({nv},) array, got {show(tau_limit)}",
        )
    saturated = np.any(np.abs(tau_cmd) >= limit * (1.0 - SAT_RTOL), axis=1)
    duration = float(result.t[-1])
    wall = float(result.wall_s)
    measured = T > 0
    out = {
        "controller": str(result.controller),
        "horizon": None if horizon is None else int(horizon),
        "rms_error_rad": np.sqrt(np.mean(err**2, axis=0)).tolist() if measured else None,
        "max_error_rad": float(np.max(np.abs(err))) if measured else None,
        "peak_torque_Nm": np.max(np.abs(tau), axis=0).tolist() if measured else None,
        "saturated_fraction": float(np.count_nonzero(saturated)) / T if measured else None,
        "step_time_us_median": float(np.median(steps)) * 1e6 if measured else None,
        "step_time_us_p99": float(np.percentile(steps, 99)) * 1e6 if measured else None,
        "sim_wall_s": wall,
        "duration_s": duration,
        "real_time_factor": duration / wall if wall > 0 and math.isfinite(wall) else None,
    }
    if broken is not None:
        out["status"], out["cause"] = "diverged", broken[1]
    else:
        out["status"], out["cause"] = verdict(out, result, position_limits)
    if extra:
        clash = sorted(set(extra) & set(METRIC_KEYS))
        if clash:
            raise BadArgument("extra", f"keys {clash} would overwrite computed metrics")
        out.update(_plain(dict(extra)))
    return out
