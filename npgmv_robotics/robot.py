"""The robot arm: a thin, fast layer over a Pinocchio model.

The manipulator dynamics are those of the paper's eq. (47),

    H(q) q̈ + C(q, q̇) q̇ + g(q) = τ,

with H the joint-space inertia (mass) matrix, C(q, q̇) q̇ the Coriolis and centripetal torques and g(q)
the gravity torques. Pinocchio's names are kept: q (configuration, size nq), v (velocity, size nv),
a (acceleration), tau (torque), nle = C(q, v) v + g(q).

`Robot` keeps the Pinocchio `model` (constant description) apart from its `data` (scratch space that
every algorithm writes into). One `Robot` owns one `data`, so a `Robot` must not be used from two threads
at once; make a second `Robot` (or `Robot(robot.model)`) for that.

The dynamics methods are meant for a 1 kHz loop: each one is one or two Pinocchio calls, and every array
returned is a fresh array owned by the caller (never a view into `data`, which the next call overwrites).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from npgmv_robotics.errors import ConfigError

__all__ = ["Robot"]


def _owned(x: np.ndarray) -> np.ndarray:
    """`x` if it owns its memory (Pinocchio 4 returns copies), else a copy (a view into `data`)."""
    return x if x.flags.owndata else x.copy()


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


class Robot:
    """A rigid-body arm on Pinocchio: loading, limits and the terms of eq. (47).

    Parameters
    ----------
    model:
        The Pinocchio kinematic/dynamic model. It is used as given (not copied).
    name:
        A label for reports; defaults to ``model.name``.
    visual_model, collision_model:
        Optional ``pin.GeometryModel`` objects, for drawing (meshcat) and collision checking.
    urdf_path:
        The URDF the model came from, if any (kept for viewers and reports).
    package_dirs:
        Directories searched for ``package://`` mesh paths, kept for rebuilding geometry.
    """

    def __init__(
        self,
        model: pin.Model,
        name: str = "",
        visual_model: pin.GeometryModel | None = None,
        collision_model: pin.GeometryModel | None = None,
        urdf_path: str | None = None,
        package_dirs: Sequence[str] | str | None = None,
    ) -> None:
        self.model: pin.Model = model
        self.data: pin.Data = model.createData()
        self.name: str = name or model.name
        self.visual_model = visual_model
        self.collision_model = collision_model
        self.urdf_path = urdf_path
        self.package_dirs = package_dirs
        # Constant scratch for the hot path.
        nv = model.nv
        self._lower_mask = np.tril(np.ones((nv, nv), dtype=bool), -1)

    # ------------------------------------------------------------------ loading

    @classmethod
    def from_urdf(
        cls,
        path: str | os.PathLike[str],
        package_dirs: Sequence[str] | str | None = None,
        name: str | None = None,
    ) -> Robot:
        """Load a fixed-base arm from a URDF file.

        The visual and collision geometry are built too when they can be (meshes found); otherwise the
        robot has ``visual_model = collision_model = None`` and the dynamics are still available.
        ``package_dirs`` defaults to the URDF's folder and its parent (for ``package://`` meshes).

        Raises
        ------
        ConfigError
            ``robot.urdf``: the file does not exist, or is not a URDF that Pinocchio can parse.
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise ConfigError("robot.urdf", f"URDF file not found: {path!r}")
        # Check the XML ourselves first: the message is clearer, and urdfdom would print to stderr.
        try:
            root = ET.parse(path).getroot()
        except ET.ParseError as exc:
            raise ConfigError("robot.urdf", f"{path!r} is not valid XML ({_one_line(exc)})") from None
        except OSError as exc:
            raise ConfigError("robot.urdf", f"cannot read {path!r} ({_one_line(exc)})") from None
        if root.tag != "robot":
            raise ConfigError(
                "robot.urdf", f"{path!r} is not a URDF (root element <{root.tag}>, expected <robot>)"
            )

        if package_dirs is None:
            here = os.path.dirname(os.path.abspath(path))
            package_dirs = [here, os.path.dirname(here)]
        elif isinstance(package_dirs, (str, os.PathLike)):
            package_dirs = [os.fspath(package_dirs)]
        else:
            package_dirs = [os.fspath(p) for p in package_dirs]

        try:
            model = pin.buildModelFromUrdf(path)
        except Exception as exc:  # Pinocchio raises ValueError/RuntimeError with multi-line text
            raise ConfigError("robot.urdf", f"cannot parse {path!r}: {_one_line(exc)}") from None

        visual_model = collision_model = None
        try:
            collision_model = pin.buildGeomFromUrdf(
                model, path, pin.GeometryType.COLLISION, package_dirs=package_dirs
            )
            visual_model = pin.buildGeomFromUrdf(
                model, path, pin.GeometryType.VISUAL, package_dirs=package_dirs
            )
        except Exception:  # missing meshes or no collision support: dynamics only
            visual_model = collision_model = None

        return cls(
            model,
            name=name or model.name,
            visual_model=visual_model,
            collision_model=collision_model,
            urdf_path=os.path.abspath(path),
            package_dirs=package_dirs,
        )

    @classmethod
    def from_example_robot_data(cls, name: str) -> Robot:
        """Load a model shipped by example-robot-data, by its name (e.g. ``"ur5"``, ``"panda"``).

        The model is taken as the loader builds it (free flyers and gripper joints included; see
        DESIGN.md for the models that need joints locked).

        Raises
        ------
        ConfigError
            ``robot.model``: the name is unknown, or the loader fails.
        """
        import example_robot_data

        known = example_robot_data.ROBOTS
        if name not in known:
            raise ConfigError(
                "robot.model",
                f"unknown example-robot-data model {name!r}; known: {', '.join(sorted(known))}",
            )
        try:
            wrapper = example_robot_data.load(name)
        except Exception as exc:
            raise ConfigError(
                "robot.model", f"example-robot-data could not load {name!r}: {_one_line(exc)}"
            ) from None
        urdf = getattr(wrapper, "urdf", None)
        return cls(
            wrapper.model,
            name=name,
            visual_model=getattr(wrapper, "visual_model", None),
            collision_model=getattr(wrapper, "collision_model", None),
            urdf_path=os.path.normpath(urdf) if isinstance(urdf, str) else None,
        )

    @classmethod
    def load(cls, spec: str | os.PathLike[str], package_dirs: Sequence[str] | str | None = None) -> Robot:
        """A path ending in ``.urdf`` → :meth:`from_urdf`; anything else → an example-robot-data name."""
        text = os.fspath(spec)
        if text.lower().endswith(".urdf"):
            return cls.from_urdf(text, package_dirs=package_dirs)
        return cls.from_example_robot_data(text)

    # --------------------------------------------------------------- description

    @property
    def nq(self) -> int:
        """Size of the configuration q."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Size of the velocity v (and of a, tau)."""
        return self.model.nv

    @property
    def joint_names(self) -> list[str]:
        """The model's joint names in order, without Pinocchio's ``'universe'``.

        For a fixed-base arm these are the actuated joints; a free-flyer root (``root_joint``) would be
        listed first.
        """
        return list(self.model.names)[1:]

    @property
    def effort_limit(self) -> np.ndarray:
        """Maximum joint torque/force, shape (nv,), from the URDF ``<limit effort>``."""
        return np.array(self.model.effortLimit, dtype=float)

    @property
    def velocity_limit(self) -> np.ndarray:
        """Maximum joint speed, shape (nv,), from the URDF ``<limit velocity>``."""
        return np.array(self.model.velocityLimit, dtype=float)

    @property
    def lower_position_limit(self) -> np.ndarray:
        """Lower configuration limit, shape (nq,)."""
        return np.array(self.model.lowerPositionLimit, dtype=float)

    @property
    def upper_position_limit(self) -> np.ndarray:
        """Upper configuration limit, shape (nq,)."""
        return np.array(self.model.upperPositionLimit, dtype=float)

    def neutral(self) -> np.ndarray:
        """The neutral configuration (zeros for revolute joints), shape (nq,)."""
        return pin.neutral(self.model)

    # ------------------------------------------------------------------ dynamics

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """H(q) of eq. (47), shape (nv, nv), symmetric (CRBA).

        Pinocchio's CRBA is only guaranteed to fill the upper triangle; the lower one is copied from it.
        """
        M = _owned(pin.crba(self.model, self.data, q))
        np.copyto(M, M.T, where=self._lower_mask)
        return M

    def coriolis(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """C(q, q̇) q̇ of eq. (47), shape (nv,): the nonlinear effects less gravity."""
        c = _owned(pin.nonLinearEffects(self.model, self.data, q, v))
        np.subtract(c, pin.computeGeneralizedGravity(self.model, self.data, q), out=c)
        return c

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q) of eq. (47), shape (nv,)."""
        return _owned(pin.computeGeneralizedGravity(self.model, self.data, q))

    def nle(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """C(q, q̇) q̇ + g(q) of eq. (47), shape (nv,)."""
        return _owned(pin.nonLinearEffects(self.model, self.data, q, v))

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q̈ = H(q)⁻¹ (τ − C(q, q̇) q̇ − g(q)) of eq. (47), shape (nv,), by the ABA."""
        return _owned(pin.aba(self.model, self.data, q, v, tau))

    def integrate(self, q: np.ndarray, dv: np.ndarray) -> np.ndarray:
        """q ⊕ dv on the configuration manifold, shape (nq,)."""
        return pin.integrate(self.model, q, dv)

    def difference(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """q1 ⊖ q0: the velocity that integrates q0 to q1 in unit time, shape (nv,)."""
        return pin.difference(self.model, q0, q1)

    def __repr__(self) -> str:
        return f"Robot(name={self.name!r}, nq={self.nq}, nv={self.nv})"
