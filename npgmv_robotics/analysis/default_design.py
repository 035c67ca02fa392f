"""The design a user gets with defaults alone, certified for the scenario's [uncertainty] set.

With `controller.design = "robust"` (the `arm` scenario's default, so `run arm`, `run MODEL` and
`run FILE.urdf`) and none of the weighting's keys given, the NPGMV design is replaced before the
run by one certified for the set, checked by the robust analysis (analysis/robust.py):

1. the design kept for this arm and set (analysis/design_cache.py: one `npgmv-robotics design`
   found, shipped for every listed arm and shipped URDF where it beats the closed form, or kept
   by the user with `design --cache`), if it is certified for this scenario too;
2. else the closed form (`controller.design = "closed_form"` takes it directly): the weighting's
   bandwidth w from the delay bound D (`analysis.tune.first_guess`: w0 = 1 / (10 (D + 1) Ts)),
   tried from the more aggressive to the more conservative, w = 2 w0, 1.5 w0, w0, w0 / 1.5,
   w0 / 2, w0 / 3, with rho = 3, damping ratio 0.6 and the gains as accelerations
   (`fc_scaling = "inertia"`): K_D = 2 (0.6) rho w, K_P = rho w^2; one sample of delay modelled
   beyond `plant.delay` (the middle of the bus's 0..2) when D >= 1; the reference fed forward
   (`controller.feedforward`), so the lower feedback gain costs little tracking. The first
   candidate whose robust pole radius is below 1 at every corner and pose is taken.

   A long chain (`lightest_mode` mu < LIGHT_MODE_FLOOR: urdf/chain24.urdf) gets the closed form
   with Lambda_N = K_D Ts (eq. 20: Y^T Y = V_N^T V_N + Lambda_N^2), tried over LIGHT_MODE_STEPS
   (6 w0 down). Why: the inertia scaling F_ck = -rho diag(H(q_ref))^-1 weights the torque of a
   mode of the normalised inertia diag(H)^-1/2 H diag(H)^-1/2 with eigenvalue mu by rho mu (the
   structured solve's (Y_s + mu_i I) z_i, docs/theory.md). Every arm that `robots` lists and
   every other shipped URDF has mu >= 0.014; chain24's lightest mode has mu = 3.1e-4, so its
   weighting there is nearly nil: the law is GPC in that mode, close to deadbeat, and one
   sample of delay mismatch either way puts a pole at 1.7 (w = 2 w0, the nominal plant).
   Lambda_N weights u0 itself, alike in every mode, in V_N's units (the weighted error's
   response to an acceleration, whose one-sample term K_D Ts grows with the weighting).
   Measured on chain24 at D = 2: Lambda = 0.3 at 2 w0 holds the nominal plant at every delay
   0..2 (radius 0.983 at the reference pose), but the set's heaviest corner (its 1.98 kg
   payload is 13x the tip link) binds (Lambda = 0.2: 1.002); with Lambda = K_D Ts the radius
   falls with the bandwidth, to 0.9897 at 6 w0 (10 w0: 1.028).

One line says which design was taken and why. When none is certified the scenario's own design
runs and the line says so, with the most conservative closed form's radius
(`npgmv-robotics design ... --cache` searches further and keeps what it finds). A user who sets any of the keys the choice would set (kp, kd, rho,
delay, feedforward, bandwidth_rad_s, lam, derivative_filter_s, a [weighting], fc_scaling other
than "inertia") keeps the design given, and the line says that instead; one who sets the
horizon or the Kalman noise (KEPT_ONLY_KEYS, which a kept design sets and the closed form does
not) gets the closed form around them. Only NPGMV's design is
chosen: the baselines of `compare` and `analyze` keep the scenario's weighting, as `run --set
controller.type=...` builds them. `sweep` and `tune` start from the scenario's values (a tuned
scenario is written with design = "given"). The set is around the controller's model: the
simulated plant's own `plant.*` model errors are not in it.
"""

from __future__ import annotations

import numpy as np

from npgmv_robotics.analysis.closed_loop import analyze, uncertainty_of
from npgmv_robotics.analysis.design_cache import design_key, find_design
from npgmv_robotics.errors import BadArgument, ConfigError
from npgmv_robotics.scenario.schema import SCHEMA, Config
from npgmv_robotics.scenario.setup import Setup

__all__ = [
    "robust_default",
    "closed_form_gains",
    "lightest_mode",
    "BANDWIDTH_STEPS",
    "LIGHT_MODE_FLOOR",
    "LIGHT_MODE_STEPS",
    "RHO",
    "ZETA",
    "DESIGN_KEYS",
]

BANDWIDTH_STEPS = (2.0, 1.5, 1.0, 1 / 1.5, 0.5, 1 / 3)  # x w0, aggressive first
# a long chain: the lightest mode of the normalised inertia below this gets Lambda_N = K_D Ts
# (module docstring; chain24 3.1e-4, every other listed arm and shipped URDF >= 0.014)
LIGHT_MODE_FLOOR = 3e-3
LIGHT_MODE_STEPS = (6.0, 4.0, 3.0, *BANDWIDTH_STEPS)
RHO = 3.0
ZETA = 0.6
DESIGN_KEYS = (
    "controller.kp",
    "controller.kd",
    "controller.rho",
    "controller.delay",
    "controller.feedforward",
    "controller.bandwidth_rad_s",
    "controller.lam",
    "controller.derivative_filter_s",
)


def closed_form_bandwidth(ts: float, delay_samples: int, scale: float = 1.0) -> float:
    """w = scale / (10 (D + 1) Ts), rad/s: each sample of delay costs w Ts of phase at the
    crossover."""
    return scale / (10.0 * (delay_samples + 1) * ts)


def closed_form_gains(ts: float, delay_samples: int, scale: float = 1.0) -> tuple[float, float]:
    """(K_P, K_D) of the closed form, acceleration units: K_D = 2 ZETA RHO w, K_P = RHO w^2 at
    w = `closed_form_bandwidth`."""
    w = closed_form_bandwidth(ts, delay_samples, scale)
    return RHO * w * w, 2.0 * ZETA * RHO * w


def lightest_mode(robot) -> float:
    """mu, the smallest eigenvalue of the normalised inertia diag(H)^-1/2 H diag(H)^-1/2 at the
    arm's reference pose (H of eq. 47; 1 for decoupled joints): under the inertia scaling the
    torque of that mode is weighted by rho mu, a joint's own by rho (module docstring)."""
    H = robot.mass_matrix(robot.reference_pose())
    H = 0.5 * (H + H.T)
    d = np.sqrt(np.diag(H))
    return float(np.linalg.eigvalsh(H / np.outer(d, d))[0])


# what a kept design sets besides DESIGN_KEYS (the closed form leaves them as the user set them):
# a user who gives one keeps it, and the closed form is taken around it
KEPT_ONLY_KEYS = ("controller.horizon", "estimator.accel_noise_std", "estimator.disturbance_std")


def _set_by_user(config: Config, keys: tuple[str, ...]) -> list[str]:
    """Those of `keys` the user gave (a value other than the schema's default)."""
    given = []
    for key in keys:
        section, _, name = key.rpartition(".")
        value, default = config.get(key), SCHEMA[section][name][1]
        if value is not None and value != default:
            given.append(key)
    return given


def _given(config: Config) -> list[str]:
    """The design keys the user gave: DESIGN_KEYS, a [weighting], non-inertia gains."""
    given = _set_by_user(config, DESIGN_KEYS)
    if config.weighting.given:
        given.append("weighting")
    if config.controller.fc_scaling != "inertia":  # the closed form's gains are accelerations
        given.append("controller.fc_scaling")
    return given


def _candidate(config: Config, scale: float, long_chain: bool = False) -> Config:
    """The closed form at `scale` x w0; `long_chain` adds Lambda_N = K_D Ts (module docstring)."""
    u = config.uncertainty
    kp, kd = closed_form_gains(config.controller.ts, u.delay_samples, scale)
    extra = {"controller.lam": kd * config.controller.ts} if long_chain else {}
    return config.with_values(
        **{
            "controller.kd": kd,
            "controller.kp": kp,
            "controller.rho": RHO,
            "controller.fc_scaling": "inertia",
            "controller.delay": config.plant.delay + (1 if u.delay_samples >= 1 else 0),
            "controller.feedforward": True,
            "controller.design": "given",
            **extra,
        }
    )


def robust_default(setup: Setup) -> tuple[Setup, str | None]:
    """The setup with the robust default design (module docstring) when the scenario asks for
    it (`controller.design = "robust"`), and the one line that says what was taken (None when
    the scenario's design is given)."""
    config = setup.config
    if config.controller.design not in ("robust", "closed_form"):
        return setup, None
    if config.controller.type != "npgmv":
        return setup, None
    name = setup.robot.name
    given = _given(config)
    if given:
        kept = setup.replace(config=config.with_values(**{"controller.design": "given"}))
        return kept, (
            f"{name}: the design given ({', '.join(given)}) is kept; controller.design = "
            f'"{config.controller.design}" picks one only from defaults'
        )
    u = config.uncertainty
    cached, passed_over = _cached(setup) if config.controller.design == "robust" else (None, "")
    if cached is not None:
        return cached
    chosen = None
    mu = lightest_mode(setup.robot)
    long_chain = mu < LIGHT_MODE_FLOOR
    for step in LIGHT_MODE_STEPS if long_chain else BANDWIDTH_STEPS:
        candidate = setup.replace(config=_candidate(config, step, long_chain))
        report = analyze(candidate, ("npgmv",), margins=False, robust_detail=False)
        radius = report["controllers"][0]["robust"]["radius"]
        chosen = (candidate, step, radius)
        if radius < 1.0:
            break
    assert chosen is not None
    candidate, step, radius = chosen
    c = candidate.config.controller
    w = closed_form_bandwidth(c.ts, u.delay_samples, step)
    design = (
        f"K_P {c.kp:.4g} 1/s², K_D {c.kd:.4g} 1/s (bandwidth {w:.3g} rad/s), rho {c.rho:g}, "
        f"{c.delay} sample{'s' * (c.delay != 1)} of delay modelled, the reference fed forward"
    )
    if long_chain:
        design += (
            f", lambda {c.lam:.3g} (K_D Ts: a long chain, its lightest normalised-inertia mode "
            f"{mu:.2g} < {LIGHT_MODE_FLOOR:g})"
        )
    bounds = _bounds(candidate)
    if radius < 1.0:
        return candidate, (
            f"{name}: the robust default design: {design}; certified for the [uncertainty] set "
            f"({bounds}): robust pole radius {radius:.4f}{passed_over} (set controller.design "
            '= "given" for the nominal design)'
        )
    # none certified: the scenario's own design runs (a closed form that holds nowhere in the
    # set may not hold at its nominal either: without Lambda, chain24's diverged)
    kept = setup.replace(config=config.with_values(**{"controller.design": "given"}))
    return kept, (
        f"{name}: no closed-form design is certified for the [uncertainty] set ({bounds}): "
        f"the most conservative tried, {design}, has a robust pole radius {radius:.4f}"
        f"{passed_over}; the scenario's own design runs; `npgmv-robotics design ... --cache` "
        "searches further and keeps what it finds for the next runs"
    )


def _bounds(setup: Setup) -> str:
    u = setup.config.uncertainty
    return (
        f"delay 0-{u.delay_samples} samples, mass x[{u.mass_scale[0]:g}, {u.mass_scale[1]:g}], "
        f"payload 0-{uncertainty_of(setup).payload_kg:.3g} kg, friction "
        f"x[{u.friction_scale[0]:g}, {u.friction_scale[1]:g}]"
    )


def _cached(setup: Setup) -> tuple[tuple[Setup, str] | None, str]:
    """The design kept for this arm and set (analysis/design_cache.py) with its line, when it is
    certified for this scenario too; else (None, the clause saying why it was passed over, or ""
    when none is kept)."""
    config = setup.config
    found = find_design(design_key(config, setup.robot.urdf_path))
    if found is None:
        return None, ""
    own = _set_by_user(config, KEPT_ONLY_KEYS)
    if own:  # the kept design would replace them
        return None, f" (the design kept for this arm is passed over: {', '.join(own)} given)"
    values = {**found.values, "controller.design": "given"}
    try:
        candidate = setup.replace(config=config.with_values(**values))
        report = analyze(candidate, ("npgmv",), margins=False, robust_detail=False)
    except (ConfigError, BadArgument) as exc:  # a kept file with a value out of range
        return None, f" (the design kept in {found.path.name} is passed over: {exc})"
    radius = report["controllers"][0]["robust"]["radius"]
    if not radius < 1.0:
        return None, f" (the design kept for this arm has radius {radius:.4f} here: passed over)"
    where = "shipped" if found.shipped else "made by `design --cache`"
    c = candidate.config.controller
    return (
        candidate,
        f"{setup.robot.name}: the robust default design: the one kept for this arm ({where}, "
        f"design score {found.score_rad:.2g} rad): rho {c.rho:.3g}, N {c.horizon}, K_P "
        f"{c.kp:.4g}, K_D {c.kd:.4g} ({c.fc_scaling} units), lambda {c.lam:.3g}, modelled "
        f"delay {c.delay} sample{'s' * (c.delay != 1)}; certified for the [uncertainty] set ({_bounds(candidate)}): "
        f"robust pole radius {radius:.4f}",
    ), ""
