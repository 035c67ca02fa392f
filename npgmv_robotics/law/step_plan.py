"""The step plan: which path one online sample of the NPGMV loop takes, decided in one place.

Condition (40) (Theorem 4.1) is solved one of three ways (law/npgmv.py, law/structured.py):

- structured: m identical decoupled channels (Y = Y_s (x) I_m, eq. 20 built per channel), a
  negative diagonal F_ck = -diag(d), no saturation-aware weighting, no damping propagated over
  the horizon, and an input with `inverse_affine_at` (u = H u0 + n): one eigendecomposition of
  size m and m shifted triangular systems of size N+1, never a matrix of size (m (N+1))^2;
- coupled: the damping is propagated over the horizon (`input_coupling`): one dense solve of
  size m (N+1), Newton on it with a saturation-aware weighting;
- general: block back-substitution from u(t+N) down to u(t) (eq. 44), Newton per block with a
  nonlinear or saturation-aware weighting.

Around the solve, an arm's controller (arm/controller.py) runs the linear part of the sample
either fused into one product (law/fused.py), on `channels` identical channels or at once, or
operation by operation (the reference step). For a structured design on a fused step with the
arm's own input and mild or no damping, the whole sample is one structured arm step
(law/structured_step.py): the compiled kernel (law/compiled.py) where it was built and asked
for, else its NumPy twin (for revolute and prismatic joints only; with continuous joints the
kernel forms the configuration itself, the NumPy path goes through `NPGMV.control_at`).

`plan_step` is a pure function of plain facts: NPGMV asks it which solve to build, the
controller which step to run, the scenario layer's budget (`npgmv_is_structured`) predicts the
solve from the config before anything is built, and the closed-loop analysis reports
`StepPlan.describe()`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from npgmv_robotics.law.structured import uses_one_triangular_system

Solve = Literal["structured", "coupled", "general"]
ArmStep = Literal["compiled", "numpy"]


@dataclass(frozen=True)
class StepFacts:
    """What decides the step plan, as plain facts (each False where unknown: the conservative
    plan).

    The law's (law/npgmv.py): identical_channels (every Markov parameter a multiple of I_m, so
    that Y = Y_s (x) I_m), negative_diagonal_fc (F_ck a matrix, diagonal, every entry < 0),
    nonlinear_fc (F_ck a callable), saturation_aware (the weighting knows the actuator limit),
    coupled_input (W_1k,N propagated over the horizon: damping with N Ts lambda_max above the
    threshold, and N > 0), invertible_input (the input offers u = H u0 + n), m inputs and
    n_blocks = N + 1.

    The controller's (arm/controller.py): fused (the linear part as one product),
    per_joint_model (the linear model, the weighting and the measurement noise the same on every
    joint), arm_input (W_1k is the arm's `ManipulatorInput`), exact_damping (the damping too
    stiff for H + B_v Ts / 2), euclidean (no continuous joints: coordinates are
    configurations), kernel_available (the C kernel was built and matches), compiled (asked
    for).
    """

    identical_channels: bool
    negative_diagonal_fc: bool
    m: int
    n_blocks: int
    nonlinear_fc: bool = False
    saturation_aware: bool = False
    coupled_input: bool = False
    invertible_input: bool = True
    fused: bool = False
    per_joint_model: bool = False
    arm_input: bool = False
    exact_damping: bool = False
    euclidean: bool = True
    kernel_available: bool = False
    compiled: bool = False


@dataclass(frozen=True)
class StepPlan:
    """The path of one online sample (module docstring).

    solve: "structured", "coupled" or "general"; newton: the weighting is solved by Newton's
    method (nonlinear or saturation-aware); one_system: the structured solve takes one
    triangular system of size m (N+1) rather than m of size N+1 (law/structured.py's rule);
    fused: the linear part is one product; channels: the identical channels the fused product
    is built for (1: at once, or not fused); arm_step: "compiled" or "numpy" when the
    whole sample is one structured arm step (law/structured_step.py), None otherwise;
    configuration: that step forms Pinocchio configurations from the coordinates (continuous
    joints); m, n_blocks: the sizes.
    """

    solve: Solve
    newton: bool
    one_system: bool
    fused: bool
    channels: int
    arm_step: ArmStep | None
    configuration: bool
    m: int
    n_blocks: int

    @property
    def structured(self) -> bool:
        """True when condition (40) takes the structured solve."""
        return self.solve == "structured"

    def describe(self) -> str:
        """How the online step solves condition (40), in words (the controller's `step_path`,
        the analysis's and the bench's rows)."""
        m, N1 = self.m, self.n_blocks
        if self.arm_step == "compiled":
            return (
                f"structured: {m} triangular systems of size {N1}, one back-substitution, "
                "in the compiled kernel"
            )
        if self.solve == "structured":
            if self.one_system:
                return f"structured: one triangular system of size {m * N1}"
            return f"structured: {m} triangular systems of size {N1}"
        size = N1 * m
        if self.solve == "coupled":
            return f"coupled: one dense solve of size {size}"
        if self.newton:
            return f"general: block back-substitution, Newton per block ({size} values)"
        return f"general: block back-substitution ({size} values)"


def plan_step(facts: StepFacts) -> StepPlan:
    """The step plan for `facts` (module docstring): the one place the path is decided."""
    structured = (
        facts.identical_channels
        and facts.negative_diagonal_fc
        and not facts.nonlinear_fc
        and not facts.saturation_aware
        and not facts.coupled_input
        and facts.invertible_input
    )
    solve: Solve = "structured" if structured else "coupled" if facts.coupled_input else "general"
    arm_step: ArmStep | None = None
    if structured and facts.fused and facts.arm_input and not facts.exact_damping:
        if facts.kernel_available and facts.compiled:
            arm_step = "compiled"
        elif facts.euclidean:
            arm_step = "numpy"
    channels = (
        facts.m
        if facts.m > 1 and facts.per_joint_model and facts.identical_channels and facts.fused
        else 1
    )
    return StepPlan(
        solve=solve,
        newton=facts.nonlinear_fc or facts.saturation_aware,
        one_system=structured and uses_one_triangular_system(facts.m, facts.n_blocks),
        fused=facts.fused,
        channels=channels,
        arm_step=arm_step,
        configuration=arm_step == "compiled" and not facts.euclidean,
        m=facts.m,
        n_blocks=facts.n_blocks,
    )
