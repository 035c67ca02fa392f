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

import contextlib
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from npgmv_robotics.arm.urdf_checks import (
    GRIPPER_WORDS,
    TINY_PRISMATIC_RANGE_M,
    UrdfDocument,
    check_bodies,
    check_inertias,
    check_limits,
    check_structure,
    default_locked_joints,
    joint_kind,
    mimics,
    read_urdf,
)
from npgmv_robotics.errors import BadArgument, folded_c_output, notify, one_line

__all__ = [
    "Robot",
    "DEFAULT_LOCKED_JOINTS",
    "MODEL_ALIASES",
    "KNOWN_MODELS",
    "usable_limit",
    "default_locked_joints",
    "GRIPPER_WORDS",
    "TINY_PRISMATIC_RANGE_M",
]

# What `default_locked_joints` gives for the example-robot-data arms that have a gripper (checked
# by tests/test_urdf_checks.py): the joints that are not part of the arm, locked by default at the
# reference pose. Every other known model locks nothing.
DEFAULT_LOCKED_JOINTS: dict[str, tuple[str, ...]] = {
    "panda": ("panda_finger_joint1", "panda_finger_joint2"),
    "z1": ("jointGripper",),
    "talos_arm": ("gripper_left_joint",),
    "so100": ("gripper",),
    "so101": ("gripper",),
}
# The example-robot-data arms the project is tested on, and a few more fixed-base ones it knows.
KNOWN_MODELS: tuple[str, ...] = (
    "double_pendulum",
    "double_pendulum_continuous",
    "ur3",
    "ur3_limited",
    "ur5",
    "ur5_limited",
    "ur10",
    "ur10_limited",
    "panda",
    "kinova",
    "z1",
    "xarm7",
    "so100",
    "so101",
    "talos_arm",
    "bravo7_no_ee",
)
# example-robot-data's "ur3" loads the UR5 file; the UR3 model is "ur3_limited".
MODEL_ALIASES: dict[str, str] = {"ur3": "ur3_limited"}

_CHECK_INERTIA = ("error", "warn")


@contextlib.contextmanager
def _quiet():
    """Silence C++ and Python output on stdout (readParamsFromSrdf prints)."""
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        yield


def _missing_meshes(urdf: UrdfDocument, package_dirs: Sequence[str]) -> list[str]:
    """The <mesh filename=...> of a URDF that cannot be found: package://pkg/... in a package
    directory (as pkg/... or ...), file:// or absolute paths as given, others beside the URDF."""
    here = os.path.dirname(os.path.abspath(urdf.path))
    missing = []
    for name in urdf.mesh_files():
        if name.startswith("package://"):
            rest = name[len("package://") :]
            candidates = [os.path.join(d, rest) for d in package_dirs]
            candidates += [os.path.join(d, rest.split("/", 1)[-1]) for d in package_dirs]
        elif name.startswith("file://"):
            candidates = [name[len("file://") :]]
        else:
            candidates = [name if os.path.isabs(name) else os.path.join(here, name)]
        if not any(os.path.isfile(c) for c in candidates):
            missing.append(name)
    return missing


def usable_limit(limit: np.ndarray) -> np.ndarray:
    """Mask of the limits a URDF really declares: finite, > 0 and below the 1.8e308 that
    Pinocchio gives a free flyer (0 and inf mean "not given", as in double_pendulum, bravo7)."""
    limit = np.asarray(limit, dtype=float)
    return np.isfinite(limit) & (limit > 0) & (limit < 1e300)


def inside_limits(model: pin.Model, q: np.ndarray) -> np.ndarray:
    """q with each single-coordinate joint moved into its position limits (the midpoint when q is
    outside); continuous joints and joints with empty limits are left as they are."""
    q = np.array(q, dtype=float)
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    for joint in model.joints[1:]:
        if joint.nq != 1 or joint.nv != 1:
            continue
        i = joint.idx_q
        if hi[i] > lo[i] and not lo[i] <= q[i] <= hi[i]:
            q[i] = (
                0.5 * (lo[i] + hi[i]) if np.isfinite(lo[i] + hi[i]) else np.clip(q[i], lo[i], hi[i])
            )
    return q


def _owned(x: np.ndarray) -> np.ndarray:
    """`x` if it owns its memory (Pinocchio 4 returns copies), else a copy (a view into `data`)."""
    return x if x.flags.owndata else x.copy()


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
    missing_meshes:
        The URDF's meshes that could not be found: the dynamics do not need them, drawing does
        (:meth:`check_meshes`).
    urdf:
        The URDF as read once (`read_urdf`); read from `urdf_path` on first use when not given.
    source:
        The argument that named the model's file: ``"urdf"`` (:meth:`from_urdf`) or ``"name"``
        (:meth:`from_example_robot_data`), for the layers above to say which setting it was.
    """

    def __init__(
        self,
        model: pin.Model,
        name: str = "",
        visual_model: pin.GeometryModel | None = None,
        collision_model: pin.GeometryModel | None = None,
        urdf_path: str | None = None,
        package_dirs: Sequence[str] | str | None = None,
        reference_pose: np.ndarray | None = None,
        locked_joints: Sequence[str] = (),
        geometry_loader=None,
        locked_configuration: dict[str, np.ndarray] | None = None,
        model_error: dict | None = None,
        missing_meshes: Sequence[str] = (),
        urdf: UrdfDocument | None = None,
        source: str = "urdf",
    ) -> None:
        self.model: pin.Model = model
        self.data: pin.Data = model.createData()
        self.name: str = name or model.name
        self._visual_model = visual_model
        self._collision_model = collision_model
        self._geometry_loader = geometry_loader if visual_model is None else None
        self.urdf_path = urdf_path
        self.package_dirs = package_dirs
        self.locked_joints = list(locked_joints)
        # joint name -> its configuration (nq values) where it is locked: what a second simulator
        # built from the same URDF needs to lock it the same way
        self.locked_configuration = dict(locked_configuration or {})
        # the plant.* model error of `with_model_error` (payload_kg, payload_offset_m, mass_scale)
        self.model_error = dict(model_error or {})
        self.missing_meshes = list(missing_meshes)
        self._urdf = urdf
        self.source = source
        self._reference_pose = None if reference_pose is None else np.array(reference_pose, float)
        # Constant scratch for the hot path.
        nv = model.nv
        self._lower_mask = np.tril(np.ones((nv, nv), dtype=bool), -1)
        self._neutral = pin.neutral(model)
        self._euclidean = model.nq == model.nv and np.all(self._neutral == 0.0)

    @property
    def urdf(self) -> UrdfDocument | None:
        """The URDF the model came from, read and parsed once (None without `urdf_path`)."""
        if self._urdf is None and self.urdf_path:
            self._urdf = read_urdf(self.urdf_path)
        return self._urdf

    @property
    def visual_model(self) -> pin.GeometryModel | None:
        """The visual geometry, built on first use (meshes are slow to load and the dynamics do not
        need them); None when the meshes cannot be found (see :meth:`check_meshes`)."""
        self._load_geometry()
        return self._visual_model

    @property
    def collision_model(self) -> pin.GeometryModel | None:
        self._load_geometry()
        return self._collision_model

    def _load_geometry(self) -> None:
        if self._geometry_loader is not None:
            loader, self._geometry_loader = self._geometry_loader, None
            self._visual_model, self._collision_model = loader()

    def check_meshes(self) -> None:
        """Raise BadArgument (one line, on ``package_dirs``) if some of the URDF's meshes cannot
        be found: what drawing the arm (meshcat, HTML) needs and the dynamics do not."""
        if self.missing_meshes:
            first, more = self.missing_meshes[0], len(self.missing_meshes) - 1
            dirs = self.package_dirs if self.package_dirs is not None else []
            raise BadArgument(
                "package_dirs",
                f"mesh not found: {first!r}"
                + (f" (and {more} more)" if more else "")
                + f" (looked beside the URDF and in {list(dirs)})",
            )

    # ------------------------------------------------------------------ loading

    @classmethod
    def from_urdf(
        cls,
        path: str | os.PathLike[str],
        package_dirs: Sequence[str] | str | None = None,
        name: str | None = None,
        locked_joints: Sequence[str] | None = None,
        reference_pose: np.ndarray | None = None,
        check_inertia: str = "error",
    ) -> Robot:
        """Load a fixed-base arm from a URDF file, locking `locked_joints` at `reference_pose`
        (default: the neutral configuration, moved into the joint limits).

        ``locked_joints=None`` locks the gripper and mimic joints that `default_locked_joints`
        finds, and says which on one line (`npgmv_robotics.errors.notify`); a list (even empty)
        locks exactly those joints.

        The visual and collision geometry are built on first use (``visual_model``); meshes that
        cannot be found are recorded in ``missing_meshes`` and the dynamics are still available
        (drawing raises, see :meth:`check_meshes`). ``package_dirs`` defaults to the URDF's folder
        and its parent (for ``package://`` meshes).

        What the controller cannot control is refused at load (see `_assemble`): a joint of more
        than one degree of freedom, a branched tree, lower > upper, inertias that are not physical
        (only warned about with ``check_inertia="warn"``).

        The file is read and parsed once (`read_urdf`): Pinocchio builds the model and the
        geometry from that text, and the document is kept (``urdf``) for the MuJoCo plant.

        Raises
        ------
        BadArgument
            ``"urdf"``: the file does not exist, is not a URDF that Pinocchio can parse, has no
            joint to control or a branched tree; ``"joint 'name'"`` or ``"link 'name'"``: that
            element describes what the controller cannot control; ``"locked_joints"``: a joint to
            lock is not in the model; ``"check_inertia"``: neither "error" nor "warn".
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise BadArgument("urdf", f"URDF file not found: {path!r}")
        urdf = read_urdf(path, "urdf")

        if package_dirs is None:
            here = os.path.dirname(os.path.abspath(path))
            package_dirs = [here, os.path.dirname(here)]
        elif isinstance(package_dirs, (str, os.PathLike)):
            package_dirs = [os.fspath(package_dirs)]
        else:
            package_dirs = [os.fspath(p) for p in package_dirs]

        try:
            with folded_c_output("Pinocchio's URDF parser"):
                model = pin.buildModelFromXML(urdf.text)
        except Exception as exc:  # Pinocchio raises ValueError/RuntimeError with multi-line text
            raise BadArgument("urdf", f"cannot parse {path!r}: {one_line(exc)}") from None
        return cls._assemble(
            model,
            urdf,
            package_dirs,
            name or model.name,
            locked_joints,
            reference_pose,
            source="urdf",
            check_inertia=check_inertia,
            announce_defaults=True,
        )

    @classmethod
    def _assemble(
        cls,
        model: pin.Model,
        urdf: UrdfDocument,
        package_dirs: list[str],
        name: str,
        locked_joints: Sequence[str] | None,
        reference_pose: np.ndarray | None,
        *,
        source: str = "urdf",
        check_inertia: str = "error",
        announce_defaults: bool = False,
    ) -> Robot:
        """Lock joints (pinocchio.buildReducedModel), check that the result is what the
        controller can control, and attach lazily built geometry.

        In order: the joints to lock (`default_locked_joints` when `locked_joints` is None), the
        position limits of the joints left (lower > upper refused), the structure after locking
        (a fixed-base serial chain of 1-DOF joints), the URDF's inertias per link (refused, or
        notified with `check_inertia` "warn") and the bodies each joint moves (mass > 0 and a
        positive-definite rotational inertia, always: else H(q) is singular). `source` names the
        argument that named the file, for the refusals about the file as a whole."""
        if check_inertia not in _CHECK_INERTIA:
            raise BadArgument(
                "check_inertia",
                f"must be one of {list(_CHECK_INERTIA)}, got {check_inertia!r}",
            )
        mimic = {n: leader for n, leader in mimics(urdf).items() if model.existJointName(n)}
        notices = []  # issued once every check has passed: a refusal stays one line
        if locked_joints is None:
            locked_joints = default_locked_joints(model, urdf)
            if locked_joints and announce_defaults:
                kinds = (
                    "gripper and mimic joints"
                    if set(mimic) & set(locked_joints)
                    else "gripper joints"
                )
                notices.append(
                    f"{name}: {kinds} locked by default at the reference pose (set "
                    f"robot.locked_joints to choose): {', '.join(locked_joints)}"
                )
        locked_joints = list(locked_joints)
        for joint in locked_joints:
            if joint == model.names[0]:
                raise BadArgument(
                    "locked_joints",
                    f"{joint!r} is Pinocchio's root (the "
                    f"fixed world), not a joint of {name}: remove it",
                )
            if not model.existJointName(joint):
                joints = ", ".join(list(model.names)[1:])
                if len(joints) > 300:
                    joints = joints[:290] + "..."
                raise BadArgument(
                    "locked_joints",
                    f"no joint named {joint!r} in {name}; its joints: {joints}",
                )
        if len(set(locked_joints)) != len(locked_joints):
            raise BadArgument("locked_joints", "names a joint twice")
        for follower, leader in mimic.items():
            if follower not in locked_joints:
                notices.append(
                    f"{name}: mimic joint {follower!r} (it follows {leader!r}) is "
                    "driven as an independent joint: robot.locked_joints leaves it "
                    "free"
                )
        check_limits(model, skip=locked_joints)

        def geometry():
            try:
                with folded_c_output("Pinocchio's URDF parser"):
                    return tuple(
                        pin.buildGeomFromUrdfString(
                            model, urdf.text, kind, package_dirs=package_dirs
                        )
                        for kind in (pin.GeometryType.VISUAL, pin.GeometryType.COLLISION)
                    )
            except Exception:  # missing meshes or no collision support: dynamics only
                return None, None

        missing = _missing_meshes(urdf, package_dirs)
        q_full = inside_limits(
            model,
            pin.neutral(model) if reference_pose is None else np.asarray(reference_pose, float),
        )
        ids = [model.getJointId(joint) for joint in locked_joints]
        common: dict[str, Any] = dict(
            name=name,
            urdf_path=os.path.abspath(urdf.path),
            package_dirs=package_dirs,
            missing_meshes=missing,
            urdf=urdf,
            source=source,
        )
        if ids:
            # buildReducedModel looks frames up by the joint's name and refuses a link of the
            # same name (so100's "gripper"): rename such body frames, in a copy (the geometry is
            # built on the original, whose link names the URDF uses)
            renamed = pin.Model(model)
            for i, frame in enumerate(renamed.frames):
                if frame.name in locked_joints and frame.type != pin.FrameType.JOINT:
                    frame.name = f"{frame.name}_body"
                    renamed.frames[i] = frame
            try:
                reduced = pin.buildReducedModel(renamed, ids, q_full)
            except Exception as exc:
                raise BadArgument(
                    "locked_joints", f"cannot lock {list(locked_joints)}: {one_line(exc)}"
                ) from None
        else:
            reduced = model
        check_structure(reduced, source, locked_joints, name)
        notices += check_inertias(urdf, locked_joints, check_inertia, name)
        check_bodies(reduced, urdf)
        for notice in notices:
            notify(notice)
        if not ids:
            return cls(model, reference_pose=q_full, geometry_loader=geometry, **common)

        def reduced_geometry():
            visual, collision = geometry()
            if visual is None:
                return None, None
            _, geoms = pin.buildReducedModel(renamed, [visual, collision], ids, q_full)
            return geoms[0], geoms[1]

        q_reduced = (
            np.concatenate(
                [
                    q_full[model.joints[model.getJointId(n)].idx_q :][: reduced.joints[j].nq]
                    for j, n in enumerate(reduced.names)
                    if j > 0
                ]
            )
            if reduced.nq
            else np.zeros(0)
        )
        locked_configuration = {
            model.names[j]: q_full[
                model.joints[j].idx_q : model.joints[j].idx_q + model.joints[j].nq
            ].copy()
            for j in ids
        }
        return cls(
            reduced,
            reference_pose=q_reduced,
            locked_joints=locked_joints,
            geometry_loader=reduced_geometry,
            locked_configuration=locked_configuration,
            **common,
        )

    @classmethod
    def from_example_robot_data(
        cls, name: str, locked_joints: Sequence[str] | None = None, check_inertia: str = "error"
    ) -> Robot:
        """Load a model shipped by example-robot-data, by its name (e.g. ``"ur5"``, ``"panda"``),
        always fixed-base (the loader's free flyer, for so100/so101, is not added).

        ``locked_joints=None`` locks what `default_locked_joints` finds (Panda's fingers, the
        grippers of z1, talos_arm, so100, so101: `DEFAULT_LOCKED_JOINTS`); ``"ur3"`` loads the
        UR3 model ``ur3_limited`` (example-robot-data's ``ur3`` is the UR5 file). The reference
        pose is the SRDF's posture where the model has one. The same checks as :meth:`from_urdf`
        apply, reported on ``robot.model``.

        Raises
        ------
        BadArgument
            ``"name"``: the name is unknown, or its files cannot be found; the others as
            :meth:`from_urdf` raises them.
        """
        import example_robot_data
        from example_robot_data.utils import getModelPath, readParamsFromSrdf

        known = example_robot_data.ROBOTS
        if name not in known:
            raise BadArgument(
                "name",
                f"unknown example-robot-data model {name!r}; the arms it knows: "
                f"{', '.join(KNOWN_MODELS)} (npgmv-robotics robots lists them)",
            )
        loader = known[MODEL_ALIASES.get(name, name)]
        if not loader.urdf_filename:
            raise BadArgument("name", f"{name!r} has no URDF (an SDF model): unsupported")
        sub = os.path.join(loader.path, loader.urdf_subpath, loader.urdf_filename)
        try:
            root = loader.model_path or getModelPath(sub)
        except OSError as exc:
            raise BadArgument(
                "name", f"example-robot-data files for {name!r} not found: {one_line(exc)}"
            ) from None
        urdf = read_urdf(os.path.normpath(os.path.join(root, sub)), "name")
        try:
            with folded_c_output("Pinocchio's URDF parser"):
                model = pin.buildModelFromXML(urdf.text)
        except Exception as exc:  # as from_urdf: Pinocchio's multi-line ValueError/RuntimeError
            raise BadArgument("name", f"cannot parse {urdf.path!r}: {one_line(exc)}") from None
        pose = None
        if loader.srdf_filename:
            srdf = os.path.join(root, loader.path, loader.srdf_subpath, loader.srdf_filename)
            try:
                with _quiet():
                    pose = readParamsFromSrdf(
                        model, srdf, False, loader.has_rotor_parameters, loader.ref_posture
                    )
            except Exception:  # a posture naming joints this model lacks: use neutral
                pose = None
        return cls._assemble(
            model,
            urdf,
            [os.path.normpath(os.path.join(root, "../..")), root],
            name,
            locked_joints,
            pose,
            source="name",
            check_inertia=check_inertia,
        )

    @classmethod
    def load(
        cls,
        spec: str | os.PathLike[str],
        package_dirs: Sequence[str] | str | None = None,
        locked_joints: Sequence[str] | None = None,
        check_inertia: str = "error",
    ) -> Robot:
        """A path ending in ``.urdf`` → :meth:`from_urdf`; anything else → an example-robot-data name."""
        text = os.fspath(spec)
        if text.lower().endswith(".urdf"):
            return cls.from_urdf(
                text,
                package_dirs=package_dirs,
                locked_joints=locked_joints,
                check_inertia=check_inertia,
            )
        return cls.from_example_robot_data(text, locked_joints, check_inertia=check_inertia)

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
    def damping(self) -> np.ndarray:
        """Viscous joint friction B_v (N·m·s/rad or N·s/m), shape (nv,), from the URDF
        ``<dynamics damping>``. Pinocchio's algorithms ignore it; the plants and the controller's
        W_1k apply it."""
        return np.array(self.model.damping, dtype=float)

    @property
    def coulomb_friction(self) -> np.ndarray:
        """Coulomb joint friction (N·m or N), shape (nv,), from the URDF ``<dynamics friction>``;
        applied by the plants only."""
        return np.array(self.model.friction, dtype=float)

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

    # ------------------------------------------------- joint coordinates (tangent space)

    @property
    def is_euclidean(self) -> bool:
        """nq == nv: every joint is revolute or prismatic, and q is its own coordinate."""
        return bool(self._euclidean)

    def reference_pose(self) -> np.ndarray:
        """The model's reference configuration (the SRDF posture, else neutral), inside the
        joint limits, shape (nq,)."""
        if self._reference_pose is None:
            self._reference_pose = inside_limits(self.model, self._neutral)
        return self._reference_pose.copy()

    def coordinates(self, q: np.ndarray) -> np.ndarray:
        """Joint coordinates theta = q ⊖ neutral, shape (nv,): the joint angles (rad) or
        displacements (m), a continuous joint's angle in (-pi, pi]. The controllers, references
        and measurements all live in these coordinates."""
        if self._euclidean:
            return np.array(q, dtype=float)
        return pin.difference(self.model, self._neutral, q)

    def configuration(self, theta: np.ndarray) -> np.ndarray:
        """The configuration q = neutral ⊕ theta, shape (nq,) (inverse of `coordinates`; any
        multiple of 2 pi in a continuous joint's angle maps to the same q)."""
        if self._euclidean:
            return theta
        return pin.integrate(self.model, self._neutral, theta)

    def coordinate_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) limits of the joint coordinates, shape (nv,) each: the URDF's position
        limits for revolute and prismatic joints; -inf/inf for continuous joints and for joints
        whose declared limits are empty (lower >= upper, as double_pendulum's zeros)."""
        lo, hi = np.full(self.nv, -np.inf), np.full(self.nv, np.inf)
        for joint in self.model.joints[1:]:
            if joint.nq == 1 and joint.nv == 1:
                a = self.model.lowerPositionLimit[joint.idx_q]
                b = self.model.upperPositionLimit[joint.idx_q]
                if b > a:
                    lo[joint.idx_v], hi[joint.idx_v] = a, b
        return lo, hi

    @property
    def joint_names_v(self) -> list[str]:
        """The joint name of each velocity coordinate (nv,)."""
        names = []
        for j, joint in enumerate(self.model.joints[1:], start=1):
            names.extend([self.model.names[j]] * joint.nv)
        return names

    def with_model_error(
        self,
        payload_kg: float = 0.0,
        payload_offset: np.ndarray | None = None,
        mass_scale: float = 1.0,
    ) -> Robot:
        """A copy whose dynamics differ: every link's mass and inertia scaled by `mass_scale`,
        and a point mass `payload_kg` at `payload_offset` (m) in the frame of the last joint."""
        model = pin.Model(self.model)
        for j in range(1, model.njoints):
            inertia = model.inertias[j]
            model.inertias[j] = pin.Inertia(
                mass_scale * inertia.mass, inertia.lever, mass_scale * inertia.inertia
            )
        if payload_kg:
            offset = np.zeros(3) if payload_offset is None else np.asarray(payload_offset, float)
            last = model.njoints - 1
            model.inertias[last] = model.inertias[last] + pin.Inertia(
                payload_kg, offset, 1e-6 * payload_kg * np.eye(3)
            )
        error = {
            "payload_kg": float(payload_kg),
            "mass_scale": float(mass_scale),
            "payload_offset_m": [0.0, 0.0, 0.0]
            if payload_offset is None
            else [float(x) for x in payload_offset],
        }
        return Robot(
            model,
            name=f"{self.name} (model error)",
            urdf_path=self.urdf_path,
            package_dirs=self.package_dirs,
            reference_pose=self._reference_pose,
            locked_joints=self.locked_joints,
            geometry_loader=self._load_geometry_pair,
            locked_configuration=self.locked_configuration,
            model_error=error,
            missing_meshes=self.missing_meshes,
            urdf=self._urdf,
            source=self.source,
        )

    def _load_geometry_pair(self):
        return self.visual_model, self.collision_model

    def set_gravity(self, gravity: np.ndarray) -> None:
        """Set the gravity vector (m/s^2, world frame) used by every dynamics call."""
        self.model.gravity = pin.Motion(np.asarray(gravity, float), np.zeros(3))

    def gravity_overload(self, q: np.ndarray | None = None) -> list[str]:
        """Joints whose gravity torque at q (default: the reference pose) exceeds their finite
        effort limit: the arm cannot hold that pose, whatever the controller."""
        g = np.abs(self.gravity(self.reference_pose() if q is None else q))
        limit = self.effort_limit
        over = usable_limit(limit) & (g > limit)
        return [
            f"{self.joint_names_v[i]} needs {g[i]:.2f} N·m > {limit[i]:g}"
            for i in np.flatnonzero(over)
        ]

    def describe(self) -> dict:
        """A summary for `npgmv-robotics robots`: sizes, locked joints, missing limits."""
        eff, vel = self.effort_limit, self.velocity_limit
        lo, hi = self.coordinate_limits()
        missing = [
            n
            for n, e, v in zip(self.joint_names_v, usable_limit(eff), usable_limit(vel))
            if not (e and v)
        ]
        return {
            "name": self.name,
            "nq": self.nq,
            "nv": self.nv,
            "joints": self.model.njoints - 1,
            "locked": list(self.locked_joints),
            "continuous": sum(k == "continuous" for k in self.joint_kinds()),
            "limits_complete": not missing,
            "missing_limits": missing,
            "unbounded_positions": int(np.sum(~np.isfinite(lo) | ~np.isfinite(hi))),
            "gravity_overload": self.gravity_overload(),
        }

    def joint_kinds(self) -> list[str]:
        """Per velocity coordinate: 'revolute', 'prismatic' or 'continuous' (or the joint's kind
        as `urdf_checks.joint_kind` names it), from Pinocchio's joint models."""
        kinds = []
        for joint in self.model.joints[1:]:
            kinds.extend([joint_kind(joint)] * joint.nv)
        return kinds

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

    def gravity_jacobian(self, q: np.ndarray) -> np.ndarray:
        """dg/dq at q, shape (nv, nv) (in joint coordinates, the tangent space): the gravity
        stiffness of the linearised arm."""
        return np.array(pin.computeGeneralizedGravityDerivatives(self.model, self.data, q))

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
