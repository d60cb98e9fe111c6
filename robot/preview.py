"""The meshcat preview: robot, workpiece, demos, learned path, planned motion, live setpoints.

The web server runs as a subprocess (:mod:`skillcell.robot.meshcat_server`) bound to 127.0.0.1
unless told otherwise, and is killed by PID on :meth:`Preview.close`. :meth:`Preview.follow` never
blocks the caller: it drops the configuration into a latest-value slot that a background thread
draws at most ``follow_rate_hz`` times a second (intermediate values are dropped); a redraw that
fails is counted in ``follow_errors`` and handed to ``on_error`` (default: the log), and the thread
goes on.

The server keeps the scene (objects, transforms, properties, animations) and sends it whole to
every browser that connects, so a page opened late shows what was drawn before. The live robot
is the ``robot`` node that :meth:`Preview.follow` moves; the planned motion of an execution is
drawn beside it as the TCP path of the planned joints (:meth:`Preview.show_planned_motion`),
not as an animation of the robot's own nodes, which would fight the live setpoints.
"""

from __future__ import annotations

import contextlib
import functools
import io
import logging
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from xml.etree import ElementTree

import meshcat
import meshcat.geometry as g
import meshcat.transformations as tf
import numpy as np
import pinocchio as pin
from meshcat.animation import Animation
from pinocchio.visualize import MeshcatVisualizer

from skillcell.learning.demonstration import Demonstration
from skillcell.learning.skill import GeneralizedTrajectory
from skillcell.robot.calibration import CellCalibration
from skillcell.robot.model import RobotModel

TRAJECTORY_RED = 0xE0201B
DEMO_BLUE = 0x4A78B5
KEYPOINT_YELLOW = 0xF2B705
WORKPIECE_GREY = 0xB8B8B8
PLAN_GREEN = 0x2E9E44
PROCESS_MAGENTA = 0xC21FC2
# The planned robot beside the measured one (translucent), and when it is drawn: joints apart
# by more than this (rad; 10 mrad is about 1 cm at the UR5's reach: the two are read at
# different instants, so a robot that keeps up still differs by its motion in between).
PLANNED_GHOST = 0x2E9E44
PLANNED_APART_RAD = 0.01
LINK_GREY = np.array([0.45, 0.47, 0.5, 1.0])  # a link whose mesh names no colour
# The process-on sleeve is this much thicker than the path it wraps, so the red path shows
# where the process is off and the sleeve where it is on.
PROCESS_SLEEVE = 1.8

log = logging.getLogger("skillcell")


class PreviewError(RuntimeError):
    """The meshcat server did not start."""


@dataclass(frozen=True)
class Workpiece:
    """A workpiece of the synthetic tasks, in the tracker frame (see learning/synthetic.py).

    ``kind`` is ``"panel"`` (a flat ``size[0] × size[1]`` plate in the plane z = 0, centred on
    the origin) or ``"cylinder"`` (a section of a cylinder of ``radius`` about the y axis, apex at
    z = radius, ``size[0]`` rad wide, ``size[1]`` m long).
    """

    kind: str
    size: tuple[float, float]
    radius: float = 0.0

    @classmethod
    def for_task(cls, task: str) -> Workpiece:
        if task == "painting":
            return cls("panel", (0.6, 0.4))
        if task == "peening":
            return cls("cylinder", (np.deg2rad(60.0), 0.6), radius=0.5)
        raise ValueError(f"unknown task {task!r}; known: painting, peening")


class Preview:
    """A meshcat scene of the cell.

    Parameters
    ----------
    robot : RobotModel
        Needs its visual meshes (``robot.visual_model``).
    calibration : CellCalibration, optional
        Places tracker-frame content (workpiece, demonstrations, learned path) in the base frame.
    host : str
        Address the web server binds to; loopback by default.
    port : int, optional
        Web port (default: 7000 or the next free one).
    follow_rate_hz : float
        Most redraws per second of :meth:`follow`.
    on_error : callable, optional
        Called from the follow thread with the exception of a redraw that failed (default:
        logged with its traceback); the thread goes on with the next value.
    """

    def __init__(
        self,
        robot: RobotModel,
        calibration: CellCalibration | None = None,
        host: str = "127.0.0.1",
        port: int | None = None,
        follow_rate_hz: float = 30.0,
        on_error: Callable[[BaseException], None] | None = None,
    ) -> None:
        if robot.visual_model is None:
            raise PreviewError(f"robot {robot.name!r} has no visual meshes to show")
        self.robot = robot
        self.calibration = calibration or CellCalibration.default(robot.name)
        self._process, zmq_url, self.url = _start_server(host, port)
        self._lock = threading.Lock()  # meshcat's socket and the visualizer's data: one user
        self._closed = threading.Event()
        self._wake = threading.Event()
        self._slot: np.ndarray | None = None
        self._measured_slot: np.ndarray | None = None
        self._measured: np.ndarray | None = None  # the last measured q drawn (None: none yet)
        self._planned_shown = False
        self._period = 1.0 / follow_rate_hz
        self.follow_drawn = 0  # redraws made by follow (for tests and diagnostics)
        self.follow_errors = 0  # redraws that failed (each handed to on_error)
        self._on_error = on_error or _log_follow_error
        self._thread: threading.Thread | None = None
        try:  # from here on, any failure must not leave the server process behind
            with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL itself
                self.viewer = meshcat.Visualizer(zmq_url=zmq_url)
            self._visual = _renderable_meshes(robot.visual_model)
            self._viz = MeshcatVisualizer(robot.model, None, self._visual)
            self._viz.initViewer(viewer=self.viewer)
            self._viz.loadViewerModel(rootNodeName="robot")
            self._shade(self._viz)
            # The planned robot, drawn beside the measured one where they differ (follow).
            self._viz_planned = MeshcatVisualizer(robot.model, None, self._visual)
            self._viz_planned.initViewer(viewer=self.viewer)
            self._viz_planned.loadViewerModel(rootNodeName="planned")
            self._shade(self._viz_planned, PLANNED_GHOST)
            self.viewer["planned"].set_property("visible", False)
            self._q = np.array(robot.home)
            self._viz.display(self._q)
            self._frame_camera()
        except BaseException:  # cleanup, then re-raised
            self.close()
            raise
        self._thread = threading.Thread(
            target=self._follow_loop, name="preview-follow", daemon=True
        )
        self._thread.start()

    # --- scene content --------------------------------------------------------------------

    def show_workpiece(self, workpiece: Workpiece | str) -> None:
        """Draw the workpiece (``"painting"`` / ``"peening"`` or a :class:`Workpiece`)."""
        piece = Workpiece.for_task(workpiece) if isinstance(workpiece, str) else workpiece
        placement = self._tracker_to_base()
        material = g.MeshLambertMaterial(color=WORKPIECE_GREY, opacity=0.9)
        with self._lock:
            node = self.viewer["workpiece"]
            if piece.kind == "panel":
                node.set_object(g.Box([piece.size[0], piece.size[1], 0.01]), material)
                node.set_transform(placement @ tf.translation_matrix([0.0, 0.0, -0.005]))
            else:
                vertices, faces = _cylinder_patch(piece.radius, piece.size[0], piece.size[1])
                node.set_object(g.TriangularMeshGeometry(vertices, faces), material)
                node.set_transform(placement)

    def show_demonstrations(self, demos: Sequence[Demonstration]) -> None:
        """Thin lines, one per demonstration."""
        with self._lock:
            self.viewer["demonstrations"].delete()
            for i, demo in enumerate(demos):
                points = self.calibration.tracker_to_base(demo.positions)
                self.viewer["demonstrations"][f"demo_{i}"].set_object(
                    g.Line(
                        g.PointsGeometry(points.T.astype(np.float32)),
                        g.LineBasicMaterial(color=DEMO_BLUE, linewidth=1),
                    )
                )

    def show_trajectory(self, trajectory: GeneralizedTrajectory, radius: float = 0.004) -> None:
        """The learned trajectory as a thick red tube, its key points as spheres, and where
        its process signal is on (spraying, peening) a magenta sleeve around the tube."""
        points = self.calibration.tracker_to_base(trajectory.positions)
        vertices, faces = _tube(points, radius)
        sleeves = []
        if trajectory.process is not None:
            on = trajectory.process.on_at(trajectory.times)
            for start, stop in _runs(on):
                if stop - start >= 2:
                    sleeves.append(_tube(points[start:stop], radius * PROCESS_SLEEVE))
        with self._lock:
            self.viewer["trajectory"].delete()
            self.viewer["trajectory"]["path"].set_object(
                g.TriangularMeshGeometry(vertices, faces),
                g.MeshLambertMaterial(color=TRAJECTORY_RED),
            )
            sleeve = g.MeshLambertMaterial(color=PROCESS_MAGENTA)
            for i, (sleeve_vertices, sleeve_faces) in enumerate(sleeves):
                self.viewer["trajectory"]["process_on"][f"s{i}"].set_object(
                    g.TriangularMeshGeometry(sleeve_vertices, sleeve_faces), sleeve
                )
            keypoints = self.calibration.tracker_to_base(trajectory.keypoint_positions)
            sphere = g.Sphere(radius * 2.5)
            material = g.MeshLambertMaterial(color=KEYPOINT_YELLOW)
            for i, point in enumerate(keypoints):
                node = self.viewer["trajectory"]["keypoints"][f"k{i}"]
                node.set_object(sphere, material)
                node.set_transform(tf.translation_matrix(point))

    def show_plan(
        self, q: np.ndarray, rate_hz: float, fps: float = 30.0, play: bool = True
    ) -> None:
        """Animate a joint motion (e.g. ``plan.reference.q`` at ``plan.rate_hz``) in the page."""
        q = np.asarray(q, dtype=float)
        step = max(1, round(rate_hz / fps))
        frames = q[::step]
        model, visual = self.robot.model, self._visual
        data, geom_data = model.createData(), pin.GeometryData(visual)
        names = [
            self._viz.getViewerNodeName(obj, pin.GeometryType.VISUAL)
            for obj in visual.geometryObjects
        ]
        animation = Animation(default_framerate=fps)
        for index, config in enumerate(frames):
            pin.forwardKinematics(model, data, config)
            pin.updateGeometryPlacements(model, data, visual, geom_data)
            with animation.at_frame(self.viewer, index) as frame:
                for gid, name in enumerate(names):
                    scale = visual.geometryObjects[gid].meshScale
                    transform = geom_data.oMg[gid].homogeneous @ np.diag([*scale, 1.0])
                    frame[name].set_transform(transform)
        with self._lock:
            self.viewer.set_animation(animation, play=play, repetitions=1)

    def show_planned_motion(self, q: np.ndarray, radius: float = 0.0015, every: int = 5) -> None:
        """The TCP path of a planned joint motion (approach and skill) as a thin green tube.

        Parameters
        ----------
        q : array, shape (n_samples, n_joints)
            The planned configurations in time order (e.g. at the control rate).
        radius : float
            Tube radius in metres (thinner than the learned path's, which it follows).
        every : int
            Draw every ``every``-th configuration (and the last one).
        """
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.robot.n_joints or len(q) < 2:
            raise ValueError(f"q must have shape (n >= 2, {self.robot.n_joints}), got {q.shape}")
        index = np.unique(np.append(np.arange(0, len(q), max(1, int(every))), len(q) - 1))
        arm = self.robot.with_tcp(self.calibration.flange_T_tcp.to_se3())
        points = arm.tcp_positions(q[index])
        vertices, faces = _tube(points, radius)
        with self._lock:
            self.viewer["plan"].delete()
            self.viewer["plan"]["tcp_path"].set_object(
                g.TriangularMeshGeometry(vertices, faces),
                g.MeshLambertMaterial(color=PLAN_GREEN),
            )

    def display(self, q: np.ndarray) -> None:
        """Draw the robot at ``q`` now (blocking, for static scenes)."""
        with self._lock:
            self._q = np.asarray(q, dtype=float)
            self._viz.display(self._q)

    def follow(self, q: np.ndarray) -> None:
        """Show a live setpoint (the planned robot); returns at once, redraws at most
        ``follow_rate_hz``. Until a measured state arrives (:meth:`follow_measured`) the robot
        is drawn at the setpoint; after, the measured robot is drawn and the planned one
        beside it, translucent, where the two differ by more than ``PLANNED_APART_RAD``."""
        self._slot = np.array(q, dtype=float)
        self._wake.set()

    def follow_measured(self, q: np.ndarray) -> None:
        """Show the robot's measured joints (a JointState); returns at once."""
        self._measured_slot = np.array(q, dtype=float)
        self._wake.set()

    def static_html(self) -> str:
        """A self-contained HTML page of the current scene (for files and screenshots)."""
        with self._lock:
            return self.viewer.static_html()

    def close(self) -> None:
        """Stop the follow thread and the server process."""
        self._closed.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        process = getattr(self, "_process", None)
        if process is not None and process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=3.0)

    def __enter__(self) -> Preview:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def server_pid(self) -> int:
        return self._process.pid

    # --- internals ------------------------------------------------------------------------

    def _follow_loop(self) -> None:
        next_draw = 0.0
        while not self._closed.is_set():
            self._wake.wait()
            self._wake.clear()
            if self._closed.is_set():
                return
            delay = next_draw - time.monotonic()
            if delay > 0 and self._closed.wait(delay):
                return
            q, self._slot = self._slot, None  # the latest value; older ones are dropped
            measured, self._measured_slot = self._measured_slot, None
            if q is None and measured is None:
                continue
            try:
                self._draw_live(q, measured)
            except Exception as error:  # a lost viewer must not end the thread: reported
                self.follow_errors += 1
                self._on_error(error)
            else:
                self.follow_drawn += 1
            next_draw = time.monotonic() + self._period

    def _draw_live(self, planned: np.ndarray | None, measured: np.ndarray | None) -> None:
        """The measured robot (the setpoint while none was measured) and the planned ghost."""
        if measured is not None:
            self._measured = measured
        if self._measured is None:
            if planned is not None:
                self.display(planned)
            return
        self.display(self._measured)
        if planned is None:
            return
        apart = bool(np.max(np.abs(planned - self._measured)) > PLANNED_APART_RAD)
        with self._lock:
            if apart:
                self._viz_planned.display(planned)
            if apart != self._planned_shown:
                self.viewer["planned"].set_property("visible", apart)
                self._planned_shown = apart

    def _shade(self, viz: MeshcatVisualizer, ghost: int | None = None) -> None:
        """Every STL link of ``viz`` drawn again with facet normals and the model's colour.

        The STL twins of example-robot-data's UR meshes carry all-zero facet normals (read
        from the files): three.js then lights nothing and the robot was a black silhouette.
        Each link's colour is its Collada mesh's own (:func:`_link_colour`), Phong-shaded;
        ``ghost``: one translucent colour instead (the planned robot).
        """
        for obj in self._visual.geometryObjects:
            if not obj.meshPath.lower().endswith(".stl"):
                continue
            colour = ghost if ghost is not None else _rgb_int(obj.meshColor)
            material = g.MeshPhongMaterial(color=colour, shininess=30.0)
            if ghost is not None:
                material.transparent, material.opacity = True, 0.35
            node = viz.getViewerNodeName(obj, pin.GeometryType.VISUAL)
            self.viewer[node].set_object(
                g.StlMeshGeometry.from_stream(io.BytesIO(_stl_with_normals(obj.meshPath))), material
            )

    def _tracker_to_base(self) -> np.ndarray:
        cal = self.calibration
        return (cal.base_T_tracker.to_se3() * cal.placement.to_se3()).homogeneous

    def _frame_camera(self) -> None:
        """Look at the robot and the work area from the front-right, on a plain background."""
        with self._lock:
            self.viewer["/Background"].set_property("top_color", [1.0, 1.0, 1.0])
            self.viewer["/Background"].set_property("bottom_color", [1.0, 1.0, 1.0])
            self.viewer["/Grid"].set_property("visible", False)
            self.viewer["/Axes"].set_property("visible", False)
            centre = self._tracker_to_base()[:3, 3] * 0.5
            self.viewer["/Cameras/default"].set_transform(tf.translation_matrix(centre))
            # The camera node sits in meshcat's y-up "rotated" frame: (x, z, -y) of the world.
            x, y, z = 0.9, -0.8, 0.55
            self.viewer["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])


def _start_server(host: str, port: int | None) -> tuple[subprocess.Popen, str, str]:
    args = [sys.executable, "-u", "-m", "skillcell.robot.meshcat_server", "--host", host]
    args += ["--parent-pid", str(os.getpid())]  # it ends with us, even after a SIGKILL
    if port is not None:
        args += ["--port", str(port)]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ)
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    errors = tempfile.TemporaryFile()  # noqa: SIM115 - lives as long as the server
    process = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=errors, env=env, start_new_session=True
    )
    lines: queue.Queue[str] = queue.Queue()
    # A reader thread: the wait for the address must time out even if the server hangs; it
    # then keeps draining the output so the server never blocks on a full pipe.
    threading.Thread(target=_read_lines, args=(process.stdout, lines), daemon=True).start()
    zmq_url = web_url = ""
    deadline = time.monotonic() + 30.0
    while not (zmq_url and web_url):
        try:
            line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            process.kill()
            process.wait(timeout=5.0)
            raise PreviewError("meshcat server did not report its address within 30 s") from None
        if line.startswith("zmq_url="):
            zmq_url = line.strip().split("=", 1)[1]
        elif line.startswith("web_url="):
            web_url = line.strip().split("=", 1)[1]
        elif not line:  # end of output: the server exited
            process.wait(timeout=5.0)
            errors.seek(0)
            error = errors.read().decode(errors="replace")
            raise PreviewError(f"meshcat server exited ({process.returncode}): {error.strip()}")
    return process, zmq_url, web_url


def _renderable_meshes(visual: pin.GeometryModel) -> pin.GeometryModel:
    """A copy of ``visual`` in which a Collada mesh with an STL twin in the robot's
    ``collision/`` folder is drawn from the STL.

    meshcat's Collada loading mis-places the parts of Z_UP ``.dae`` files (example-robot-data's
    UR5: links drawn rotated and scattered, the tool far off the path it follows; pinocchio
    issue #1475); the STL twins are the same geometry in the link frames and draw right (seen
    in a headless chromium: the flange 10 cm above the TCP on the path). Colour: the Collada
    mesh's own (:func:`_link_colour`), as STL carries none.
    """
    copy = visual.copy()
    for obj in copy.geometryObjects:
        path = obj.meshPath
        if path.lower().endswith(".dae") and f"{os.sep}visual{os.sep}" in path:
            twin = path[: -len(".dae")].replace(
                f"{os.sep}visual{os.sep}", f"{os.sep}collision{os.sep}"
            )
            if os.path.exists(twin + ".stl"):
                obj.meshColor = _link_colour(path)
                obj.meshPath = twin + ".stl"
                obj.overrideMaterial = True
    return copy


@functools.cache
def _link_colour(dae: str) -> np.ndarray:
    """The diffuse colour (RGBA) of the material that covers most of a Collada mesh's
    triangles: UR's blue on the arm links, grey on the base and the flange. Grey when the file
    names none."""
    ns = {"c": "http://www.collada.org/2005/11/COLLADASchema"}
    try:
        root = ElementTree.parse(dae).getroot()
    except (OSError, ElementTree.ParseError):
        return LINK_GREY.copy()
    effects = {}
    for effect in root.iterfind(".//c:library_effects/c:effect", ns):
        colour = effect.find(".//c:diffuse/c:color", ns)
        if colour is not None and colour.text:
            effects[effect.get("id")] = colour.text
    materials = {}
    for material in root.iterfind(".//c:library_materials/c:material", ns):
        instance = material.find("c:instance_effect", ns)
        if instance is not None and (instance.get("url") or "")[1:] in effects:
            materials[material.get("id")] = effects[instance.get("url")[1:]]
    bound = {
        bind.get("symbol"): (bind.get("target") or "")[1:]
        for bind in root.iterfind(".//c:instance_material", ns)
    }
    counts: dict[str, int] = {}
    for tag in ("triangles", "polylist", "polygons"):
        for part in root.iterfind(f".//c:mesh/c:{tag}", ns):
            symbol = part.get("material") or ""
            counts[symbol] = counts.get(symbol, 0) + int(part.get("count") or 0)
    for symbol in sorted(counts, key=counts.get, reverse=True):
        text = materials.get(bound.get(symbol, symbol))
        if text:
            rgba = np.array([float(v) for v in text.split()][:4] + [1.0] * 4)[:4]
            return np.clip(rgba, 0.0, 1.0)
    return LINK_GREY.copy()


@functools.cache
def _stl_with_normals(path: str) -> bytes:
    """A binary STL file's bytes with each facet's normal computed from its vertices (right
    hand, as STL orders them). An ASCII STL is returned as it is."""
    with open(path, "rb") as file:
        data = file.read()
    count = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if count < 0 or len(data) != 84 + 50 * count:
        return data  # not binary STL: three.js reads its normals as they are
    facet = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    records = np.frombuffer(data, dtype=facet, count=count, offset=84).copy()
    v = records["v"].astype(float)
    normal = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    records["n"] = np.where(length > 0, normal / np.maximum(length, 1e-30), 0.0)
    return data[:84] + records.tobytes()


def _rgb_int(rgba: np.ndarray) -> int:
    r, g_, b = (round(255 * float(c)) for c in np.clip(rgba[:3], 0.0, 1.0))
    return (r << 16) | (g_ << 8) | b


def _log_follow_error(error: BaseException) -> None:
    log.error("preview: drawing a live setpoint failed", exc_info=error)


def _read_lines(stream, lines: queue.Queue[str]) -> None:  # type: ignore[no-untyped-def]
    try:
        for raw in iter(stream.readline, b""):
            lines.put(raw.decode(errors="replace"))
    except (OSError, ValueError) as error:  # the pipe closed under us (server killed)
        log.debug("meshcat server output ended: %s", error)
    lines.put("")  # end of output


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """The [start, stop) index ranges where ``flags`` (bool, shape (n,)) is True."""
    padded = np.concatenate([[False], np.asarray(flags, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _tube(
    points: np.ndarray, radius: float, sides: int = 8, max_points: int = 1500
) -> tuple[np.ndarray, np.ndarray]:
    """A tube mesh along a polyline (WebGL draws lines 1 px wide whatever the line width)."""
    points = np.asarray(points, dtype=float)
    if len(points) > max_points:
        points = points[np.linspace(0, len(points) - 1, max_points).round().astype(int)]
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9])
    points = points[keep]
    tangents = np.gradient(points, axis=0)
    tangents /= np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-12)
    helper = np.where(np.abs(tangents[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    normal = np.cross(tangents, helper)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangents, normal)
    angles = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    ring = (
        np.cos(angles)[None, :, None] * normal[:, None]
        + np.sin(angles)[None, :, None] * (binormal[:, None])
    )
    vertices = (points[:, None, :] + radius * ring).reshape(-1, 3)
    faces = []
    for i in range(len(points) - 1):
        for k in range(sides):
            a, b = i * sides + k, i * sides + (k + 1) % sides
            c, d = a + sides, b + sides
            faces += [(a, b, c), (b, d, c)]
    return vertices.astype(np.float32), np.array(faces, dtype=np.uint32)


def _cylinder_patch(
    radius: float, width: float, length: float, n_arc: int = 40, n_len: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder section about the y axis, apex at z = radius, both faces."""
    theta = np.linspace(-width / 2, width / 2, n_arc)
    y = np.linspace(-length / 2, length / 2, n_len)
    tt, yy = np.meshgrid(theta, y, indexing="ij")
    vertices = np.stack([radius * np.sin(tt), yy, radius * np.cos(tt)], axis=-1).reshape(-1, 3)
    faces = []
    for i in range(n_arc - 1):
        for j in range(n_len - 1):
            a, b = i * n_len + j, (i + 1) * n_len + j
            faces += [(a, b, a + 1), (b, b + 1, a + 1), (a, a + 1, b), (b, a + 1, b + 1)]
    return vertices.astype(np.float32), np.array(faces, dtype=np.uint32)
