"""Watching a closed-loop run in meshcat: a live viewer, and a self-contained HTML animation.

Both draw the same scene through Pinocchio's ``MeshcatVisualizer``:

- the arm, moving as the simulated plant moved (``result.q``);
- the reference ``result.q_ref`` as a translucent ghost arm (a second visualizer on a copy of the
  same geometry, under another meshcat path, in one colour of opacity ``GHOST_RGBA[3]``);
- the end-effector paths as lines: the one flown (``PATH_COLOUR``) and the reference's
  (``REF_PATH_COLOUR``), for the frame :func:`end_effector_frame` picks.

Scene paths: ``/meshcat/robot`` (arm), ``/meshcat/reference`` (ghost) and
``/meshcat/paths/{actual,reference}``.

:func:`play_meshcat` streams the motion to a live viewer from a background thread and returns the
URL at once; :func:`write_html` writes a page that needs no server and no network (meshcat's
``static_html()`` with an ``Animation``, played once in the page and scrubbable from its
"Animations" panel); :func:`pose_html` writes a still of one sample.

meshcat 0.3.2 specifics handled here (see DESIGN.md):

- there is no ``set_cam_pos`` and no camera target: the camera node's ``position`` property is set
  (``/Cameras/default/rotated/<object>``, y-up coordinates), and because the camera always looks
  at the world origin, the scene (``/meshcat``, ``/Grid``, ``/Axes``) is translated so that the
  motion's centre sits at the origin;
- the static page replays its drawing commands through independent ``fetch()`` promises, and its
  scene tree is walked root first, so the animation (stored at the root) can be applied before the
  meshes it animates exist: :func:`write_html` rewrites the page so that the commands run in
  order, the animation last;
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
from pathlib import Path

import numpy as np
import pinocchio as pin

from npgmv_robotics.loop.simulate import SimulationResult

__all__ = [
    "COLLISION_FALLBACK",
    "GHOST_RGBA",
    "close_meshcat",
    "dae_draws_in_part",
    "end_effector_frame",
    "play_meshcat",
    "pose_html",
    "uses_collision_meshes",
    "wait_meshcat",
    "write_html",
]

#: Colour (RGBA) of the reference ghost arm.
GHOST_RGBA = (0.30, 0.65, 1.0, 0.3)
#: Colour of the arm when it is drawn from its collision meshes (they carry no material).
FALLBACK_RGBA = (0.72, 0.74, 0.78, 1.0)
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
            count = sum(1 for m in el if local(m.tag) == "mesh"
                        for p in m if local(p.tag) in _PRIMITIVES)
            primitives[el.get("id")] = count
    instances = [el.get("url", "").lstrip("#") for el in root.iter()
                 if local(el.tag) == "instance_geometry"]
    return len(instances) > 1 and any(primitives.get(i, 0) > 1 for i in instances)


def _require_meshes(robot) -> None:
    """Drawing needs the meshes the dynamics did without: ``robot.check_meshes()`` raises
    ConfigError (``robot.urdf: mesh not found: ...; set robot.package_dirs``) when the URDF's
    meshes cannot be found. Robots without that method are drawn as they are."""
    check = getattr(robot, "check_meshes", None)
    if check is not None:
        check()


def uses_collision_meshes(robot, use_collision: bool | None = None) -> bool:
    """Whether the arm is drawn from its collision meshes: `use_collision` when given, else the
    robot's entry in ``COLLISION_FALLBACK``, else whether any of its visual .dae meshes
    :func:`dae_draws_in_part`. Always when it has no visual geometry, never when it has no collision
    geometry. Raises ConfigError when the URDF's meshes cannot be found."""
    _require_meshes(robot)
    visual, collision = robot.visual_model, robot.collision_model
    if visual is None or len(visual.geometryObjects) == 0:
        return True
    if collision is None or len(collision.geometryObjects) == 0:
        return False
    if use_collision is not None:
        return bool(use_collision)
    if robot.name in COLLISION_FALLBACK:
        return COLLISION_FALLBACK[robot.name]
    return any(g.meshPath.lower().endswith(".dae") and dae_draws_in_part(g.meshPath)
               for g in visual.geometryObjects)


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


def _pin_meshcat():
    """Two MeshcatVisualizer subclasses: `Arm` (Pinocchio's loaders, STL normals repaired) and
    `OneColour` (for the ghost)."""
    from pinocchio.visualize import MeshcatVisualizer

    class Arm(MeshcatVisualizer):
        def loadMeshFromFile(self, geometry_object):
            if Path(geometry_object.meshPath).suffix.lower() == ".stl":
                return _stl_geometry(geometry_object.meshPath)
            return super().loadMeshFromFile(geometry_object)

    class OneColour(Arm):
        """Loads mesh files as bare geometry, so that the colour (and opacity) given to
        ``loadViewerModel`` applies to every mesh; Pinocchio's own Collada loader keeps the file's
        materials and ignores it."""

        def loadMeshFromFile(self, geometry_object):
            import meshcat.geometry as mg

            path = geometry_object.meshPath
            suffix = Path(path).suffix.lower()
            if suffix == ".dae":
                return mg.DaeMeshGeometry.from_file(path)
            if suffix == ".obj":
                return mg.ObjMeshGeometry.from_file(path)
            return super().loadMeshFromFile(geometry_object)

    return Arm, OneColour


def _configurations(robot, rows, name: str) -> np.ndarray:
    """Pinocchio configurations (T, nq) from a result's rows: joint coordinates (T, nv), mapped
    through ``robot.configuration`` (neutral ⊕ θ) when the arm has continuous joints, or
    configurations already."""
    model = robot.model
    rows = np.asarray(rows, float)
    if rows.ndim != 2 or rows.shape[1] not in (model.nq, model.nv):
        raise ValueError(f"{name} has shape {rows.shape}; expected (T, nv = {model.nv}) joint "
                         f"coordinates or (T, nq = {model.nq}) configurations")
    if rows.shape[1] == model.nq:
        return rows
    to_q = getattr(robot, "configuration", None)
    if to_q is None:
        neutral = pin.neutral(model)

        def to_q(theta):
            return pin.integrate(model, neutral, theta)

    return np.array([to_q(theta) for theta in rows])


class _Scene:
    """The arm, its ghost, the end-effector paths and the camera, loaded into one meshcat viewer."""

    def __init__(self, viewer, robot, result: SimulationResult, use_collision: bool | None,
                 ee_frame: int | str | None = None) -> None:
        import meshcat.geometry as mg

        Arm, OneColour = _pin_meshcat()
        model = robot.model
        q = _configurations(robot, result.q, "result.q")
        q_ref = _configurations(robot, result.q_ref, "result.q_ref")
        if len(q_ref) != len(q) or len(result.t) != len(q):
            raise ValueError(f"result.t, q and q_ref have {len(result.t)}, {len(q)} and "
                             f"{len(q_ref)} rows")
        self.collision = uses_collision_meshes(robot, use_collision)
        geometry = robot.collision_model if self.collision else robot.visual_model
        if geometry is None:
            raise ValueError(f"{robot.name}: no visual or collision geometry to draw")
        self.viewer = viewer
        self.t = np.asarray(result.t, float)
        self.q, self.q_ref = q, q_ref

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # unsupported geometry: skipped with a warning each
            self.arm = Arm(model, None, geometry.copy())
            self.arm.initViewer(viewer=viewer)
            self.arm.loadViewerModel(
                rootNodeName="robot", visual_color=list(FALLBACK_RGBA) if self.collision else None)
            self.ghost = OneColour(model, None, geometry.copy())
            self.ghost.initViewer(viewer=viewer)
            self.ghost.loadViewerModel(rootNodeName="reference", visual_color=list(GHOST_RGBA))

        if isinstance(ee_frame, str):
            if not model.existFrame(ee_frame):
                raise ValueError(f"{robot.name} has no frame named {ee_frame!r}")
            ee_frame = model.getFrameId(ee_frame)
        self.ee_frame = end_effector_frame(model) if ee_frame is None else int(ee_frame)
        ee = self._frame_path(q)
        ee_ref = self._frame_path(q_ref)
        for name, pts, colour in (("actual", ee, PATH_COLOUR),
                                  ("reference", ee_ref, REF_PATH_COLOUR)):
            viewer["paths"][name].set_object(mg.Line(
                mg.PointsGeometry(pts.T.astype(np.float32)),
                mg.LineBasicMaterial(color=colour, linewidth=2)))

        self._frame_camera(np.vstack([ee, ee_ref, self._geometry_points(q),
                                      self._geometry_points(q_ref)]))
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
                    corners = np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)]
                                        for k in range(8)])
            boxes.append(corners)
        pts = []
        for qi in qs[np.linspace(0, len(qs) - 1, min(samples, len(qs))).astype(int)]:
            pin.forwardKinematics(vis.model, vis.data, qi)
            pin.updateGeometryPlacements(vis.model, vis.data, vis.visual_model, vis.visual_data)
            for corners, M in zip(boxes, vis.visual_data.oMg):
                pts.append(corners @ M.rotation.T + M.translation)
            pts.append(np.array([M.translation for M in vis.data.oMi]))
        return np.vstack(pts)

    def _frame_camera(self, points: np.ndarray, pad: float = 0.02) -> None:
        """Centre the motion at the origin (meshcat's camera looks there) and back the camera off
        just far enough to see all of `points` (each grown by `pad`), looking from the front right
        and above (from higher up for a flat motion); and set a light background."""
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre = 0.5 * (lo + hi)
        extent = hi - lo
        self.offset = -centre
        shift = np.eye(4)
        shift[:3, 3] = self.offset
        self.viewer.set_transform(shift)  # /meshcat: arm, ghost, paths
        self.viewer["/Axes"].set_transform(shift)  # (their objects sit at "<object>" below)
        self.viewer["/Grid"].set_transform(shift)

        flat = extent[2] < 0.3 * max(extent[0], extent[1])
        elevation = math.radians(55.0 if flat else 20.0)
        azimuth = math.radians(-60.0)
        back = np.array([math.cos(elevation) * math.cos(azimuth),
                         math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])
        right = np.cross([0.0, 0.0, 1.0], back)
        right /= np.linalg.norm(right)
        up = np.cross(back, right)
        rel = points - centre
        tan_v = math.tan(math.radians(_DEFAULT_FOV_DEG / 2)) * 0.85
        tan_h = tan_v * _ASPECT
        # A point at depth (d - rel.back) is in view when its lateral offsets fit the half-angles.
        need = np.concatenate([
            rel @ back + (np.abs(rel @ right) + pad) / tan_h,
            rel @ back + (np.abs(rel @ up) + pad) / tan_v,
        ])
        distance = max(float(need.max()), 0.3)
        x, y, z = distance * back
        # The camera node is y-up: world (x, y, z) is (x, z, -y) there.
        self.viewer["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])
        self.viewer["/Background"].set_property("top_color", list(BACKGROUND_TOP))
        self.viewer["/Background"].set_property("bottom_color", list(BACKGROUND_BOTTOM))

    # -- poses
    def display(self, i: int) -> None:
        self.arm.display(self.q[i])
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
                pin.forwardKinematics(vis.model, vis.data, qi)
                pin.updateGeometryPlacements(vis.model, vis.data, vis.visual_model, vis.visual_data)
                for g, M in zip(vis.visual_model.geometryObjects, vis.visual_data.oMg):
                    # Position and rotation only: the mesh scale stays from display()'s transform
                    # (a scaled matrix would give a wrong quaternion).
                    frame[vis.getViewerNodeName(g, pin.GeometryType.VISUAL)].set_transform(
                        M.homogeneous)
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

    socket = zmq.Context.instance().socket(zmq.REQ)
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.RCVTIMEO, int(timeout_s * 1000))
    socket.setsockopt(zmq.SNDTIMEO, int(timeout_s * 1000))
    try:
        socket.connect(zmq_url)
        socket.send(b"url")
        socket.recv()
    except zmq.ZMQError as exc:
        raise RuntimeError(f"no meshcat-server answers at {zmq_url} ({exc}); start one with "
                           "`meshcat-server` or leave zmq_url out") from None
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


def play_meshcat(robot, result: SimulationResult, zmq_url: str | None = None,
                 open_browser: bool = False, realtime: bool = True, *,
                 use_collision: bool | None = None, fps: float = 30.0,
                 ee_frame: int | str | None = None) -> str:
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
    _require_meshes(robot)  # before a meshcat-server is started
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
    for (var i = 0; i < npgmv_commands.length; i++) {
        viewer.handle_command_bytearray(bytes(npgmv_commands[i]));
    }
})();
"""


def _ordered_html(html: str) -> str:
    """meshcat's static page with its drawing commands replayed synchronously, in order, and the
    animation commands last (meshcat's own page starts one fetch() per command and lets them
    finish in any order, after the tree walk put the animation first)."""
    import umsgpack

    blobs = _FETCH.findall(html)
    if not blobs:
        return html

    def is_animation(b64: str) -> bool:
        try:
            return umsgpack.unpackb(base64.b64decode(b64)).get("type") == "set_animation"
        except Exception:
            return False

    ordered = [b for b in blobs if not is_animation(b)] + [b for b in blobs if is_animation(b)]
    listing = "var npgmv_commands = [\n" + ",\n".join(f'"{b}"' for b in ordered) + "\n];\n"
    first = _FETCH.search(html)
    rest = _FETCH.sub("", html[first.end():])
    return html[:first.start()] + listing + _ORDERED_RUNNER + rest


def _static_page(robot, result: SimulationResult, fps: float, use_collision: bool | None,
                 ee_frame, animate: bool, pose_index: int | None = None) -> str:
    _require_meshes(robot)  # before a meshcat-server is started
    viewer = _new_visualizer()
    try:
        scene = _Scene(viewer, robot, result, use_collision, ee_frame)
        if animate:
            _set_animation_last(viewer, scene.animation(fps), play=True)
        elif pose_index is not None:
            scene.display(pose_index)
        html = viewer.static_html()
    finally:
        _shutdown(viewer)
    return _ordered_html(html)


def write_html(robot, result: SimulationResult, path, fps: float = 30, *,
               use_collision: bool | None = None, ee_frame: int | str | None = None) -> Path:
    """Write a self-contained HTML animation of the run to `path` and return it as a Path.

    The page (meshcat's ``static_html()``; the meshes are inlined, twice, so 1 MB for the paper's
    arm and 3-60 MB for example-robot-data arms) needs no server and no network. It shows the arm,
    the translucent reference arm and both end-effector paths; the motion, downsampled to `fps`
    frames per second of ``result.t``, plays once when the page opens and can be replayed or
    scrubbed from the viewer's "Animations" panel. Raises ConfigError (one line, ``robot.urdf:
    mesh not found: ...; set robot.package_dirs``) when the URDF's meshes cannot be found.
    """
    html = _static_page(robot, result, fps, use_collision, ee_frame, animate=True)
    out = Path(path)
    out.write_text(html, encoding="utf-8")
    return out


def pose_html(robot, result: SimulationResult, path, index: int = -1, *,
              use_collision: bool | None = None, ee_frame: int | str | None = None) -> Path:
    """Write a static HTML snapshot (no animation) of the scene with the arm and ghost at sample
    `index` of the run."""
    n = len(result.t)
    index = index % n
    html = _static_page(robot, result, 30, use_collision, ee_frame, animate=False, pose_index=index)
    out = Path(path)
    out.write_text(html, encoding="utf-8")
    return out
