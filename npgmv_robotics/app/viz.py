"""Watching a closed-loop run in meshcat: a live viewer, and a self-contained HTML animation.

Both draw the same scene through Pinocchio's ``MeshcatVisualizer``:

- the arm, moving as the simulated plant moved (``result.q``), in its meshes' own materials (steel
  grey, ``FALLBACK_RGBA``, when drawn from collision meshes, which carry none);
- the reference ``result.q_ref`` as a ghost arm in one colour of its own, ``GHOST_RGBA``
  (translucent green, like the reference path), on every part whatever the meshes' materials; it
  is pushed back in depth, so that where the arm follows the reference exactly the arm is drawn
  (no z-fighting speckles) and the green shows wherever the reference leads or leaves the arm;
- the end-effector paths as lines: the one flown (``PATH_COLOUR``) and the reference's
  (``REF_PATH_COLOUR``), for the frame :func:`end_effector_frame` picks;
- a camera that frames the whole run from above and in front (:func:`camera_placement`: the
  bounding box of every mesh and joint of arm and ghost over the run gives the target and the
  distance).

Scene paths: ``/meshcat/robot`` (arm), ``/meshcat/reference`` (ghost) and
``/meshcat/paths/{actual,reference}``.

:func:`play_meshcat` streams the motion to a live viewer from a background thread and returns the
URL at once; :func:`write_html` writes a page that needs no server and no network (meshcat's
``static_html()`` with an ``Animation``, played once in the page and scrubbable from its
"Animations" panel); :func:`pose_html` writes a still of one sample. In a page each mesh is
inlined once: the ghost's meshes are sent as empty placeholders and take the arm's three.js
geometry in the page (the live viewer gets both copies).

meshcat 0.3.2 specifics handled here (see DESIGN.md); pyproject.toml pins ``meshcat==0.3.2``
because these workarounds (the regular expression over its page script above all) assume that
version's page and viewer:

- there is no ``set_cam_pos`` and no camera target: the camera node's ``position`` property is set
  (``/Cameras/default/rotated/<object>``, y-up coordinates), and because the camera always looks
  at the world origin, the scene (``/meshcat``, ``/Grid``, ``/Axes``) is translated so that the
  target sits at the origin;
- the static page replays its drawing commands through independent ``fetch()`` promises, and its
  scene tree is walked root first, so the animation (stored at the root) can be applied before the
  meshes it animates exist: :func:`write_html` rewrites the page so that the commands run in
  order, the animation last;
- ``static_html()`` serialises every ``set_object`` on its own, each parsed by its own three.js
  ObjectLoader (a geometry UUID shared between two commands is not deduplicated): the page's
  runner gives each ghost mesh the arm mesh's geometry object once the commands have run;
- ``Visualizer.close()`` fails (``ViewerWindow`` has no ``close``): the server subprocess is
  killed here instead;
- some Collada (.dae) visual meshes draw only in part (the UR5 shoulder, upper arm and wrists):
  the collision meshes are drawn instead for the arms marked in ``COLLISION_FALLBACK`` and, for
  arms not listed there, wherever :func:`dae_draws_in_part` finds such a mesh (``use_collision``
  overrides both);
- binary STL files whose facet normals are zero (the UR collision meshes) are lit black by
  three.js: their normals are recomputed before they are sent.
"""

from __future__ import annotations

import atexit
import base64
import contextlib
import functools
import io
import math
import re
import threading
import time
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from npgmv_robotics.errors import BadArgument, ConfigError
from npgmv_robotics.loop.simulate import SimulationResult

__all__ = [
    "COLLISION_FALLBACK",
    "GHOST_RGBA",
    "camera_placement",
    "close_meshcat",
    "dae_draws_in_part",
    "end_effector_frame",
    "play_meshcat",
    "pose_html",
    "require_meshes",
    "uses_collision_meshes",
    "wait_meshcat",
    "write_html",
]

#: Colour (RGBA) of the reference ghost arm: translucent green, on every part.
GHOST_RGBA = (0.10, 0.80, 0.25, 0.45)
#: Colour of the arm when it is drawn from its collision meshes (they carry no material).
FALLBACK_RGBA = (0.50, 0.53, 0.58, 1.0)
#: End-effector path actually flown, and the reference's.
PATH_COLOUR = 0xD62728
REF_PATH_COLOUR = 0x2CA02C
#: Background gradient (RGB, 0-1), lighter than meshcat's blue one so dark meshes stand out.
BACKGROUND_TOP = (0.96, 0.96, 0.97)
BACKGROUND_BOTTOM = (0.66, 0.69, 0.74)

#: What meshcat 0.3.2 draws for each arm checked here (each rendered with both geometries in
#: headless Chromium): True where the visual meshes draw only in part, so that the collision
#: meshes are drawn instead. Keyed by ``Robot.name`` (the example-robot-data name, or the URDF's
#: robot name); arms not listed follow :func:`dae_draws_in_part` on their visual meshes.
COLLISION_FALLBACK: dict[str, bool] = {
    "two_link_planar": False,  # urdf/two_link_planar.urdf: primitives
    "ur5": True,  # shoulder, upper arm and wrists: .dae meshes with a two-material part
    "ur5_limited": True,
    "ur5_gripper": True,
    "ur3": False,  # Robot loads ur3_limited for "ur3": the UR3 meshes
    "ur3_limited": False,
    "ur10": False,
    "ur10_limited": False,
    "panda": False,
    "kinova": False,
    "z1": False,
    "xarm7": False,
    "so100": False,
    "so101": False,
    "talos_arm": False,
    "bravo7_no_ee": False,
    "double_pendulum": False,
}

# Names that mark an arm's end-effector frame, by preference (exact names, then substrings).
_EE_EXACT = ("tip", "tcp", "tool0", "ee_link", "end_effector")
_EE_SUBSTRINGS = ("tcp", "end_effector", "eef", "gripper_frame", "ee_link", "tool", "tip")

_DEFAULT_FOV_DEG = 75.0  # meshcat's default PerspectiveCamera (vertical field of view)
_ASPECT = 4 / 3  # width / height assumed when framing the camera
#: The camera (see :func:`camera_placement`): degrees above the horizontal it looks down from
#: (for a flat motion, and otherwise), and degrees it is turned clockwise (seen from above) from
#: the arm's front, for a three-quarter view.
CAMERA_FLAT_ELEVATION_DEG = 55.0
CAMERA_ELEVATION_DEG = 30.0
CAMERA_SIDE_DEG = 60.0


# ---------------------------------------------------------------------------------- choices


def end_effector_frame(model: pin.Model) -> int:
    """The id of the frame whose path is drawn: a frame named like an end effector ("tip", "tcp",
    "tool0", "ee_link", "end_effector", then names containing "tcp", "end_effector", "eef",
    "gripper_frame", "ee_link", "tool" or "tip"), else the last body frame of the model."""
    names = [f.name.lower() for f in model.frames]
    for exact in _EE_EXACT:
        if exact in names:
            return names.index(exact)
    for part in _EE_SUBSTRINGS:
        hits = [i for i, n in enumerate(names) if part in n]
        if hits:
            return hits[-1]
    bodies = [i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY]
    return bodies[-1] if bodies else len(model.frames) - 1


def camera_placement(
    points, pad: float = 0.02, aspect: float = _ASPECT, fov_deg: float = _DEFAULT_FOV_DEG
) -> tuple[np.ndarray, np.ndarray]:
    """Where the camera looks from, to see every one of `points` (world frame, the arm's base at
    the origin; each grown by `pad` metres): returns (target, position), both in the world frame.

    - The target is the centre of the points' bounding box.
    - The camera looks from the front, the side the motion lies on as seen from the base (the
      base's +x when the motion is centred over the base), turned ``CAMERA_SIDE_DEG`` clockwise
      (seen from above) for a three-quarter view.
    - It looks down from ``CAMERA_ELEVATION_DEG`` above the horizontal
      (``CAMERA_FLAT_ELEVATION_DEG`` when the motion is flat: its height under 0.3 of its width),
      raised by 5-degree steps until the camera is above the box's top (up to 85 degrees).
    - Its distance is the least at which every point fits the vertical field of view `fov_deg`
      (meshcat's default camera) and the horizontal one of a window of `aspect` (width / height),
      with 15 % to spare.
    """
    points = np.asarray(points, float).reshape(-1, 3)
    lo, hi = points.min(axis=0), points.max(axis=0)
    target = 0.5 * (lo + hi)
    extent = hi - lo
    width = max(float(extent[0]), float(extent[1]))
    reach = target[:2]
    heading = math.atan2(reach[1], reach[0]) if math.hypot(*reach) > 0.1 * width else 0.0
    azimuth = heading - math.radians(CAMERA_SIDE_DEG)
    flat = extent[2] < 0.3 * width
    tan_v = math.tan(math.radians(fov_deg / 2)) * 0.85
    tan_h = tan_v * aspect
    rel = points - target
    start = CAMERA_FLAT_ELEVATION_DEG if flat else CAMERA_ELEVATION_DEG
    for elevation_deg in np.arange(start, 85.0 + 1e-9, 5.0):
        elevation = math.radians(elevation_deg)
        back = np.array(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
            ]
        )
        right = np.cross([0.0, 0.0, 1.0], back)
        right /= np.linalg.norm(right)
        up = np.cross(back, right)
        # A point at depth (d - rel.back) is in view when its lateral offsets fit the half-angles.
        need = np.concatenate(
            [
                rel @ back + (np.abs(rel @ right) + pad) / tan_h,
                rel @ back + (np.abs(rel @ up) + pad) / tan_v,
            ]
        )
        distance = max(float(need.max()), 0.3)
        position = target + distance * back
        if position[2] >= hi[2] + pad:
            break
    return target, position


_PRIMITIVES = ("triangles", "polylist", "polygons", "tristrips", "trifans")


@functools.lru_cache(maxsize=256)
def dae_draws_in_part(path: str) -> bool:
    """Whether meshcat 0.3.2 draws this Collada file only in part.

    Its viewer merges the meshes of a file into one geometry with one material per mesh; a mesh
    that itself has several materials (several ``<triangles>``/``<polylist>`` in one ``<mesh>``)
    then gets an array where one material belongs, and is not drawn. A file with a single mesh is
    drawn whole.
    """
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return False

    def local(tag: str) -> str:
        return tag.rsplit("}", 1)[-1]

    primitives = {}
    for el in root.iter():
        if local(el.tag) == "geometry":
            count = sum(
                1 for m in el if local(m.tag) == "mesh" for p in m if local(p.tag) in _PRIMITIVES
            )
            primitives[el.get("id")] = count
    instances = [
        el.get("url", "").lstrip("#") for el in root.iter() if local(el.tag) == "instance_geometry"
    ]
    return len(instances) > 1 and any(primitives.get(i, 0) > 1 for i in instances)


# the config key of the argument that named a Robot's file (`Robot.source`)
_SOURCE_KEYS = {"urdf": "robot.urdf", "name": "robot.model"}


def require_meshes(robot) -> None:
    """Drawing needs the meshes the dynamics did without: one ConfigError (``robot.urdf: mesh
    not found: ...; set robot.package_dirs``) when ``robot.check_meshes()`` finds the URDF's
    meshes missing. Robots without that method are drawn as they are."""
    check = getattr(robot, "check_meshes", None)
    if check is None:
        return
    try:
        check()
    except BadArgument as exc:
        key = _SOURCE_KEYS.get(getattr(robot, "source", "urdf"), "robot.urdf")
        raise ConfigError(key, f"{exc.message}; set robot.package_dirs") from None


def uses_collision_meshes(robot, use_collision: bool | None = None) -> bool:
    """Whether the arm is drawn from its collision meshes: `use_collision` when given, else the
    robot's entry in ``COLLISION_FALLBACK``, else whether any of its visual .dae meshes
    :func:`dae_draws_in_part`. Always when it has no visual geometry, never when it has no collision
    geometry. Raises ConfigError when the URDF's meshes cannot be found."""
    require_meshes(robot)
    visual, collision = robot.visual_model, robot.collision_model
    if visual is None or len(visual.geometryObjects) == 0:
        return True
    if collision is None or len(collision.geometryObjects) == 0:
        return False
    if use_collision is not None:
        return bool(use_collision)
    if robot.name in COLLISION_FALLBACK:
        return COLLISION_FALLBACK[robot.name]
    return any(
        g.meshPath.lower().endswith(".dae") and dae_draws_in_part(g.meshPath)
        for g in visual.geometryObjects
    )


# ---------------------------------------------------------------------------------- the scene


_STL_RECORD = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])


def _stl_geometry(path: str):
    """A binary STL file as a meshcat mesh geometry, its facet normals recomputed when the file's
    are zero (the UR collision meshes: three.js would light them black). Other files go as they
    are."""
    import meshcat.geometry as mg

    data = Path(path).read_bytes()
    if len(data) >= 84:
        n = int(np.frombuffer(data, "<u4", 1, 80)[0])
        if len(data) == 84 + 50 * n and n > 0:
            rec = np.frombuffer(data, _STL_RECORD, n, 84)
            lengths = np.linalg.norm(rec["normal"], axis=1)
            if np.any(lengths < 1e-6):
                rec = rec.copy()
                v = rec["vertices"].astype(float)
                normal = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
                norm = np.linalg.norm(normal, axis=1, keepdims=True)
                rec["normal"] = np.divide(normal, norm, out=np.zeros_like(normal), where=norm > 0)
                data = data[:84] + rec.tobytes()
    return mg.StlMeshGeometry.from_stream(io.BytesIO(data))


def _shared_geometry():
    """Placeholder for a ghost mesh whose geometry is the arm's (see :func:`_ordered_html`): an
    empty three.js BufferGeometry, a few bytes in the page instead of a second copy of the mesh."""
    import meshcat.geometry as mg

    class SharedGeometry(mg.Geometry):
        def lower(self, object_data):
            return {"uuid": self.uuid, "type": "BufferGeometry", "data": {"attributes": {}}}

    return SharedGeometry()


def _ghost_material():
    """The ghost's material: ``GHOST_RGBA`` (translucent green), whatever the meshes' own
    materials, pushed back in depth (polygon offset) so that where the ghost and the arm coincide
    the arm is drawn, without z-fighting speckles; the ghost shows where the reference leaves the
    arm."""
    import meshcat.geometry as mg

    r, g, b, a = GHOST_RGBA
    return mg.MeshPhongMaterial(
        color=int(r * 255) * 65536 + int(g * 255) * 256 + int(b * 255),
        opacity=float(a),
        transparent=True,
        polygonOffset=True,
        polygonOffsetFactor=1.0,
        polygonOffsetUnits=4.0,
    )


def _pin_meshcat():
    """Two MeshcatVisualizer subclasses: `Arm` (Pinocchio's loaders, STL normals repaired) and
    `Ghost` (one material for every part)."""
    from pinocchio.visualize import MeshcatVisualizer

    class Arm(MeshcatVisualizer):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            #: Names of the geometry objects whose mesh file was loaded (the ghost shares them).
            self.loaded_meshes: set[str] = set()

        def loadMeshFromFile(self, geometry_object):
            if Path(geometry_object.meshPath).suffix.lower() == ".stl":
                obj = _stl_geometry(geometry_object.meshPath)
            else:
                obj = super().loadMeshFromFile(geometry_object)
            if obj is not None:
                self.loaded_meshes.add(geometry_object.name)
            return obj

    class Ghost(Arm):
        """Every part drawn with :func:`_ghost_material`: mesh files load as bare geometry
        (Pinocchio's own Collada loader keeps the file's materials) and every geometry is sent as
        a mesh of that material. With `share` (a set of geometry names), those meshes are sent as
        :func:`_shared_geometry` placeholders, to take the arm's geometry in the page."""

        def __init__(self, *args, share=frozenset(), **kwargs):
            super().__init__(*args, **kwargs)
            self.share = set(share)
            self.material = _ghost_material()

        def _dressed(self, geometry):
            import meshcat.geometry as mg

            return None if geometry is None else mg.Mesh(geometry, self.material)

        def loadPrimitive(self, geometry_object):
            return self._dressed(super().loadPrimitive(geometry_object))

        def loadMeshFromFile(self, geometry_object):
            import meshcat.geometry as mg

            if geometry_object.name in self.share:
                return self._dressed(_shared_geometry())
            path = geometry_object.meshPath
            suffix = Path(path).suffix.lower()
            if suffix == ".dae":
                obj = mg.DaeMeshGeometry.from_file(path)
            elif suffix == ".obj":
                obj = mg.ObjMeshGeometry.from_file(path)
            else:
                obj = super().loadMeshFromFile(geometry_object)
            return self._dressed(obj)

    return Arm, Ghost


def _configurations(robot, rows, name: str) -> np.ndarray:
    """Pinocchio configurations (T, nq) from a result's rows: joint coordinates (T, nv), mapped
    through ``robot.configuration`` (neutral ⊕ θ) when the arm has continuous joints, or
    configurations already."""
    model = robot.model
    rows = np.asarray(rows, float)
    if rows.ndim != 2 or rows.shape[1] not in (model.nq, model.nv):
        raise ValueError(
            f"{name} has shape {rows.shape}; expected (T, nv = {model.nv}) joint "
            f"coordinates or (T, nq = {model.nq}) configurations"
        )
    if rows.shape[1] == model.nq:
        return rows
    to_q = getattr(robot, "configuration", None)
    if to_q is None:
        neutral = pin.neutral(model)

        def to_q(theta):
            return pin.integrate(model, neutral, theta)

    return np.array([to_q(theta) for theta in rows])


class _Scene:
    """The arm, its ghost, the end-effector paths and the camera, loaded into one meshcat viewer.

    `ghost` False leaves the ghost out (the arm alone). With `share_geometry` (the static page)
    the ghost's mesh files are sent as placeholders, and ``shared`` lists the (ghost node, arm
    node) paths whose geometry the page is to share."""

    def __init__(
        self,
        viewer,
        robot,
        result: SimulationResult,
        use_collision: bool | None,
        ee_frame: int | str | None = None,
        *,
        ghost: bool = True,
        share_geometry: bool = False,
    ) -> None:
        import meshcat.geometry as mg

        Arm, Ghost = _pin_meshcat()
        model = robot.model
        q = _configurations(robot, result.q, "result.q")
        q_ref = _configurations(robot, result.q_ref, "result.q_ref")
        if len(q_ref) != len(q) or len(result.t) != len(q):
            raise ValueError(
                f"result.t, q and q_ref have {len(result.t)}, {len(q)} and {len(q_ref)} rows"
            )
        self.collision = uses_collision_meshes(robot, use_collision)
        geometry = robot.collision_model if self.collision else robot.visual_model
        if geometry is None:
            raise ValueError(f"{robot.name}: no visual or collision geometry to draw")
        self.viewer = viewer
        self.t = np.asarray(result.t, float)
        self.q, self.q_ref = q, q_ref
        self.shared: list[tuple[str, str]] = []

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # unsupported geometry: skipped with a warning each
            self.arm = Arm(model, None, geometry.copy())
            self.arm.initViewer(viewer=viewer)
            self.arm.loadViewerModel(
                rootNodeName="robot", visual_color=list(FALLBACK_RGBA) if self.collision else None
            )
            self.ghost = None
            if ghost:
                share = self.arm.loaded_meshes if share_geometry else ()
                self.ghost = Ghost(model, None, geometry.copy(), share=share)
                self.ghost.initViewer(viewer=viewer)
                self.ghost.loadViewerModel(rootNodeName="reference", visual_color=list(GHOST_RGBA))
                visual = pin.GeometryType.VISUAL
                for g in geometry.geometryObjects:
                    if g.name in share:
                        self.shared.append(
                            (
                                viewer[self.ghost.getViewerNodeName(g, visual)].path.lower(),
                                viewer[self.arm.getViewerNodeName(g, visual)].path.lower(),
                            )
                        )

        if isinstance(ee_frame, str):
            if not model.existFrame(ee_frame):
                raise ValueError(f"{robot.name} has no frame named {ee_frame!r}")
            ee_frame = model.getFrameId(ee_frame)
        self.ee_frame = end_effector_frame(model) if ee_frame is None else int(ee_frame)
        ee = self._frame_path(q)
        ee_ref = self._frame_path(q_ref)
        for name, pts, colour in (
            ("actual", ee, PATH_COLOUR),
            ("reference", ee_ref, REF_PATH_COLOUR),
        ):
            viewer["paths"][name].set_object(
                mg.Line(
                    mg.PointsGeometry(pts.T.astype(np.float32)),
                    mg.LineBasicMaterial(color=colour, linewidth=2),
                )
            )

        self._frame_camera(
            np.vstack([ee, ee_ref, self._geometry_points(q), self._geometry_points(q_ref)])
        )
        self.display(0)

    # -- kinematics
    def _frame_path(self, qs: np.ndarray) -> np.ndarray:
        model, data = self.arm.model, self.arm.model.createData()
        out = np.empty((len(qs), 3))
        for i, qi in enumerate(qs):
            pin.framesForwardKinematics(model, data, qi)
            out[i] = data.oMf[self.ee_frame].translation
        return out

    def _geometry_points(self, qs: np.ndarray, samples: int = 40) -> np.ndarray:
        """Corners of every mesh's bounding box (its origin when the box is unknown), and the joint
        origins, at `samples` configurations spread over `qs`: what the camera must see."""
        vis = self.arm
        boxes = []
        for g in vis.visual_model.geometryObjects:
            corners = np.zeros((1, 3))
            with contextlib.suppress(Exception):
                g.geometry.computeLocalAABB()
                box = g.geometry.aabb_local
                lo, hi = np.asarray(box.min_), np.asarray(box.max_)
                if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo):
                    corners = np.array(
                        [[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)]
                    )
            boxes.append(corners)
        pts = []
        for qi in qs[np.linspace(0, len(qs) - 1, min(samples, len(qs))).astype(int)]:
            pin.forwardKinematics(vis.model, vis.data, qi)
            pin.updateGeometryPlacements(vis.model, vis.data, vis.visual_model, vis.visual_data)
            for corners, M in zip(boxes, vis.visual_data.oMg):
                pts.append(corners @ M.rotation.T + M.translation)
            pts.append(np.array([M.translation for M in vis.data.oMi]))
        return np.vstack(pts)

    def _frame_camera(self, points: np.ndarray) -> None:
        """Centre the motion at the origin (meshcat's camera looks there), place the camera as
        :func:`camera_placement` says for `points`, and set a light background."""
        target, position = camera_placement(points)
        self.target, self.camera = target, position
        self.offset = -target
        shift = np.eye(4)
        shift[:3, 3] = self.offset
        self.viewer.set_transform(shift)  # /meshcat: arm, ghost, paths
        self.viewer["/Axes"].set_transform(shift)  # (their objects sit at "<object>" below)
        self.viewer["/Grid"].set_transform(shift)
        x, y, z = position - target
        # The camera node is y-up: world (x, y, z) is (x, z, -y) there.
        self.viewer["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])
        self.viewer["/Background"].set_property("top_color", list(BACKGROUND_TOP))
        self.viewer["/Background"].set_property("bottom_color", list(BACKGROUND_BOTTOM))

    # -- poses
    def display(self, i: int) -> None:
        self.arm.display(self.q[i])
        if self.ghost is not None:
            self.ghost.display(self.q_ref[i])

    def frame_indices(self, fps: float) -> np.ndarray:
        """Sample indices at `fps` over result.t (the last sample at or before each frame time)."""
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        t0, t1 = self.t[0], self.t[-1]
        n = int(math.floor((t1 - t0) * fps + 1e-9)) + 1
        times = t0 + np.arange(n) / fps
        return np.clip(np.searchsorted(self.t, times + 1e-12, side="right") - 1, 0, len(self.t) - 1)

    def animation(self, fps: float):
        """A meshcat Animation of arm and ghost at `fps` frames per second."""
        import meshcat.animation as ma

        anim = ma.Animation(default_framerate=fps)
        for k, i in enumerate(self.frame_indices(fps)):
            frame = anim.at_frame(self.viewer, k)
            for vis, qi in ((self.arm, self.q[i]), (self.ghost, self.q_ref[i])):
                if vis is None:
                    continue
                pin.forwardKinematics(vis.model, vis.data, qi)
                pin.updateGeometryPlacements(vis.model, vis.data, vis.visual_model, vis.visual_data)
                for g, M in zip(vis.visual_model.geometryObjects, vis.visual_data.oMg):
                    # Position and rotation only: the mesh scale stays from display()'s transform
                    # (a scaled matrix would give a wrong quaternion).
                    frame[vis.getViewerNodeName(g, pin.GeometryType.VISUAL)].set_transform(
                        M.homogeneous
                    )
        return anim


def _set_animation_last(viewer, animation, play: bool) -> None:
    """``viewer.set_animation`` stored under a path of its own (``/animation``) instead of the scene
    root, so that a browser that connects later (and the static page) gets it after the meshes."""
    from meshcat.commands import SetAnimation

    class _Cmd(SetAnimation):
        def lower(self):
            data = super().lower()
            data["path"] = "/animation"
            return data

    viewer.window.send(_Cmd(animation, play=play, repetitions=1))


# ---------------------------------------------------------------------------------- servers


def _new_visualizer(zmq_url: str | None = None):
    """A meshcat.Visualizer, without its "You can open the visualizer..." lines on stdout (the CLI's
    stdout may be JSON)."""
    import meshcat

    if zmq_url is not None:
        _check_server(zmq_url)
    with contextlib.redirect_stdout(io.StringIO()):
        return meshcat.Visualizer(zmq_url=zmq_url)


def _check_server(zmq_url: str, timeout_s: float = 5.0) -> None:
    """Raise RuntimeError unless a meshcat-server answers at `zmq_url` (meshcat.Visualizer would
    wait for one forever)."""
    import zmq

    socket: zmq.Socket[bytes] = zmq.Context.instance().socket(zmq.REQ)
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.RCVTIMEO, int(timeout_s * 1000))
    socket.setsockopt(zmq.SNDTIMEO, int(timeout_s * 1000))
    try:
        socket.connect(zmq_url)
        socket.send(b"url")
        socket.recv()
    except zmq.ZMQError as exc:
        raise RuntimeError(
            f"no meshcat-server answers at {zmq_url} ({exc}); start one with "
            "`meshcat-server` or leave zmq_url out"
        ) from None
    finally:
        socket.close(linger=0)


def _shutdown(viewer) -> None:
    """Close the viewer's socket and kill the meshcat-server subprocess it started, if any."""
    window = viewer.window
    with contextlib.suppress(Exception):
        window.zmq_socket.close(linger=0)
    proc = getattr(window, "server_proc", None)
    if proc is not None and proc.poll() is None:
        proc.kill()
        with contextlib.suppress(Exception):
            proc.wait(timeout=5)
    for stream in ("stdout", "stderr"):
        with contextlib.suppress(Exception):
            getattr(proc, stream).close()


class _Live:
    def __init__(self, viewer, thread: threading.Thread, stop: threading.Event) -> None:
        self.viewer, self.thread, self.stop = viewer, thread, stop


_LIVE: list[_Live] = []
_LIVE_LOCK = threading.Lock()
_atexit_registered = False


def play_meshcat(
    robot,
    result: SimulationResult,
    zmq_url: str | None = None,
    open_browser: bool = False,
    realtime: bool = True,
    *,
    use_collision: bool | None = None,
    fps: float = 30.0,
    ee_frame: int | str | None = None,
) -> str:
    """Play the run in a live meshcat viewer and return its URL at once.

    The scene (arm, ghost reference, end-effector paths, camera) is loaded before returning; the
    motion is then streamed from a daemon thread, `fps` poses per second, paced to ``result.t`` when
    `realtime` (as fast as possible otherwise). The run is also stored as a meshcat animation (not
    playing), so the viewer's "Animations" panel can replay it after the stream.

    With `zmq_url` None a meshcat-server subprocess is started; it lives until :func:`close_meshcat`
    or the end of the Python process, so a command-line caller that wants the user to watch should
    :func:`wait_meshcat` (and then keep the process alive as long as the viewer is wanted). With
    `zmq_url` (e.g. ``"tcp://127.0.0.1:6000"`` of a running ``meshcat-server``) that server is used
    and outlives the caller. `open_browser` opens the URL with :mod:`webbrowser`. Raises
    ConfigError (one line) when the URDF's meshes cannot be found, before any server starts.
    """
    global _atexit_registered
    require_meshes(robot)  # before a meshcat-server is started
    viewer = _new_visualizer(zmq_url)
    try:
        scene = _Scene(viewer, robot, result, use_collision, ee_frame)
        _set_animation_last(viewer, scene.animation(fps), play=False)
        frames = scene.frame_indices(fps)
    except BaseException:
        _shutdown(viewer)
        raise
    url = viewer.url()
    stop = threading.Event()

    def stream() -> None:
        start = time.perf_counter()
        try:
            for k, i in enumerate(frames):
                if stop.is_set():
                    return
                if realtime:
                    delay = (k / fps) - (time.perf_counter() - start)
                    if delay > 0 and stop.wait(delay):
                        return
                scene.display(i)
        except Exception:  # the server went away (process exit, close_meshcat): nothing to show
            return

    thread = threading.Thread(target=stream, name="npgmv-meshcat-playback", daemon=True)
    with _LIVE_LOCK:
        _LIVE.append(_Live(viewer, thread, stop))
        if not _atexit_registered:
            atexit.register(close_meshcat)
            _atexit_registered = True
    thread.start()
    if open_browser:
        import webbrowser

        webbrowser.open(url, new=2)
    return url


def wait_meshcat(timeout: float | None = None) -> bool:
    """Wait for the motion streamed by :func:`play_meshcat` to finish; True when every playback has
    (False on `timeout`, in seconds). The viewers stay up."""
    deadline = None if timeout is None else time.monotonic() + timeout
    with _LIVE_LOCK:
        lives = list(_LIVE)
    for live in lives:
        left = None if deadline is None else max(0.0, deadline - time.monotonic())
        live.thread.join(left)
        if live.thread.is_alive():
            return False
    return True


def close_meshcat() -> None:
    """Stop the playbacks started by :func:`play_meshcat`; kill the meshcat servers it started."""
    with _LIVE_LOCK:
        lives = list(_LIVE)
        _LIVE.clear()
    for live in lives:
        live.stop.set()
        live.thread.join(2.0)
        _shutdown(live.viewer)


# ---------------------------------------------------------------------------------- static HTML

_FETCH = re.compile(
    r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)\s*'
    r"\.then\(res => res\.arrayBuffer\(\)\)\s*"
    r"\.then\(buffer => viewer\.handle_command_bytearray\(new Uint8Array\(buffer\)\)\);"
)

_ORDERED_RUNNER = """
(function () {
    function bytes(b64) {
        var s = atob(b64), out = new Uint8Array(s.length);
        for (var i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
        return out;
    }
    function lookup(path) {  // the scene node at `path`, or null (find() would create it)
        var node = viewer.scene_tree, parts = path.split("/");
        for (var k = 0; k < parts.length && node; k++) {
            if (parts[k].length > 0) node = node.children[parts[k]];
        }
        return node || null;
    }
    var i;
    for (i = 0; i < npgmv_commands.length; i++) {
        viewer.handle_command_bytearray(bytes(npgmv_commands[i]));
    }
    for (i = 0; i < npgmv_shared.length; i++) {  // [ghost node, arm node]: one geometry for both
        var ghost = lookup(npgmv_shared[i][0] + "/<object>");
        var arm = lookup(npgmv_shared[i][1] + "/<object>");
        if (ghost && arm && arm.object.geometry && ghost.object.isMesh) {
            ghost.object.geometry = arm.object.geometry;
        }
    }
    for (i = 0; i < npgmv_animations.length; i++) {
        viewer.handle_command_bytearray(bytes(npgmv_animations[i]));
    }
    viewer.set_dirty();
})();
"""


def _ordered_html(html: str, shared: Sequence[tuple[str, str]] = ()) -> str:
    """meshcat's static page with its drawing commands replayed synchronously, in order, and the
    animation commands last (meshcat's own page starts one fetch() per command and lets them
    finish in any order, after the tree walk put the animation first). In between, each ghost
    mesh of `shared` (ghost node path, arm node path) takes the arm mesh's three.js geometry, so
    that a mesh is inlined once."""
    import json

    import umsgpack

    first = _FETCH.search(html)
    if first is None:  # not meshcat 0.3.2's page: left as it is
        return html
    blobs = _FETCH.findall(html)

    def is_animation(b64: str) -> bool:
        try:
            return umsgpack.unpackb(base64.b64decode(b64)).get("type") == "set_animation"
        except Exception:
            return False

    animation = [is_animation(b) for b in blobs]
    listing = "".join(
        f"var {name} = [\n"
        + ",\n".join(f'"{b}"' for b, a in zip(blobs, animation) if a == last)
        + "\n];\n"
        for name, last in (("npgmv_commands", False), ("npgmv_animations", True))
    )
    listing += f"var npgmv_shared = {json.dumps([list(pair) for pair in shared])};\n"
    rest = _FETCH.sub("", html[first.end() :])
    return html[: first.start()] + listing + _ORDERED_RUNNER + rest


def _static_page(
    robot,
    result: SimulationResult,
    fps: float,
    use_collision: bool | None,
    ee_frame,
    animate: bool,
    pose_index: int | None = None,
    ghost: bool = True,
) -> str:
    require_meshes(robot)  # before a meshcat-server is started
    viewer = _new_visualizer()
    try:
        scene = _Scene(
            viewer, robot, result, use_collision, ee_frame, ghost=ghost, share_geometry=True
        )
        if animate:
            _set_animation_last(viewer, scene.animation(fps), play=True)
        elif pose_index is not None:
            scene.display(pose_index)
        html = viewer.static_html()
    finally:
        _shutdown(viewer)
    return _ordered_html(html, scene.shared)


def write_html(
    robot,
    result: SimulationResult,
    path,
    fps: float = 30,
    *,
    use_collision: bool | None = None,
    ee_frame: int | str | None = None,
    ghost: bool = True,
) -> Path:
    """Write a self-contained HTML animation of the run to `path` and return it as a Path.

    The page (meshcat's ``static_html()``; each mesh inlined once, the ghost drawing the arm's
    geometry) needs no server and no network. It shows the arm, the translucent green reference arm (`ghost` False
    leaves it out) and both end-effector paths; the motion, downsampled to `fps` frames per second
    of ``result.t``, plays once when the page opens and can be replayed or scrubbed from the
    viewer's "Animations" panel. Raises ConfigError (one line, ``robot.urdf: mesh not found: ...;
    set robot.package_dirs``) when the URDF's meshes cannot be found.
    """
    html = _static_page(robot, result, fps, use_collision, ee_frame, animate=True, ghost=ghost)
    out = Path(path)
    out.write_text(html, encoding="utf-8")
    return out


def pose_html(
    robot,
    result: SimulationResult,
    path,
    index: int = -1,
    *,
    use_collision: bool | None = None,
    ee_frame: int | str | None = None,
    ghost: bool = True,
) -> Path:
    """Write a static HTML snapshot (no animation) of the scene with the arm and ghost (unless
    `ghost` is False) at sample `index` of the run."""
    n = len(result.t)
    index = index % n
    html = _static_page(
        robot, result, 30, use_collision, ee_frame, animate=False, pose_index=index, ghost=ghost
    )
    out = Path(path)
    out.write_text(html, encoding="utf-8")
    return out
