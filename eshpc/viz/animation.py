"""meshcat animations of a flight, saved as one self-contained offline HTML page.

The scene: the quadrotor (body, arms, rotors) with its downward camera's viewing
frustum, the cable (green taut, orange slack), the payload, and optionally the
reference path and the payload's flown path. One ``set_animation`` per scene;
the page plays with no server. Next to each page, ``animate_record`` writes a still
frame of the same scene as a PNG (matplotlib): the PDF of the book shows it in place
of the animation.

No network listener is opened, not even for the length of a call: instead of
``meshcat.Visualizer()`` (which starts meshcat's web and ZMQ server as a separate
process, listening on every interface), the scene is drawn through a
``meshcat.Visualizer`` whose window is an in-process :class:`_SceneRecorder`. It
keeps each command in a tree keyed by path exactly as meshcat's server does
(``meshcat.servers.zmqserver``'s ``SceneTree``) and assembles the very page that
``Visualizer.static_html()`` would have returned: meshcat's viewer
(``viewer/dist/main.min.js``) inlined, followed by every recorded command, packed
with umsgpack and embedded base64-encoded.

Slack cables are drawn straight between the two attachment points: a massless
cable's shape when slack is not part of the model.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from eshpc.atomic import atomic_files, write_bytes
from eshpc.model.camera import CameraIntrinsics
from eshpc.model.so3 import quat_to_rot_np
from eshpc.params import SystemParams
from eshpc.sim.record import Record
from eshpc.state import X

__all__ = ["animate_record", "still_frame"]

_TAUT, _SLACK = 0x2ca02c, 0xff7f0e

# meshcat 0.3.2's page, as its server's ``get_scene`` assembles it (servers/zmqserver.py), verbatim
_PAGE = """
                <!DOCTYPE html>
                <html>
                    <head> <meta charset=utf-8> <title>MeshCat</title> </head>
                    <body>
                        <div id="meshcat-pane">
                        </div>
                        <script>
                            {mainminjs}
                        </script>
                        <script>
                            var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
                            {commands}
                        </script>
                         <style>
                            body {{margin: 0; }}
                            #meshcat-pane {{
                                width: 100vw;
                                height: 100vh;
                                overflow: hidden;
                            }}
                        </style>
                        <script id="embedded-json"></script>
                    </body>
                </html>
            """


class _SceneRecorder:
    """An in-process stand-in for meshcat's viewer window and server, with no socket.

    ``meshcat.Visualizer(window=_SceneRecorder())`` (and every ``vis[path]`` view of it)
    hands each command to :meth:`send`, as it would to a ``ViewerWindow``; the recorder
    lowers and packs it as ``ViewerWindow.send`` does and files it in a ``SceneTree`` as
    the server's ``handle_zmq`` does (an object replaces the node's object and clears its
    properties, a transform replaces the transform, properties accumulate, a delete
    removes the subtree). :meth:`get_scene` (what ``Visualizer.static_html()`` calls)
    walks the tree as the server does and returns the same standalone page.

    One ``set_animation`` per scene: a second one raises. There is no viewer, so
    ``get_image`` raises (the still frames are drawn with matplotlib)."""

    _COMMANDS = ("set_transform", "set_object", "delete", "set_property", "set_animation")

    def __init__(self):
        from meshcat.servers.tree import SceneTree

        self.tree = SceneTree()
        self.has_animation = False
        self.server_proc = None  # no server (what ViewerWindow calls its server process)
        self.web_url = None

    def send(self, command) -> None:
        import umsgpack
        from meshcat.servers.tree import SceneTree, find_node

        data = command.lower()
        cmd = data["type"]
        if cmd not in self._COMMANDS:
            raise ValueError(f"meshcat command {cmd!r} cannot be recorded into a static page")
        if cmd == "set_animation" and self.has_animation:
            raise RuntimeError("one set_animation per scene: this scene already has its animation")
        packed = umsgpack.packb(data)
        path = [p for p in data["path"].split("/") if p]
        if cmd == "delete":
            if path:
                parent = find_node(self.tree, path[:-1])
                parent.pop(path[-1], None)
            else:
                self.tree = SceneTree()
                self.has_animation = False
            return
        node = find_node(self.tree, path)
        if cmd == "set_transform":
            node.transform = packed
        elif cmd == "set_object":
            node.object = packed
            node.properties = []
        elif cmd == "set_property":
            node.properties.append(packed)
        else:
            node.animation = packed
            self.has_animation = True

    def commands(self) -> list[bytes]:
        """The scene's packed commands in the order the page replays them (the server's
        ``walk`` of the tree: per node its object, properties, transform, animation)."""
        from meshcat.servers.tree import walk

        out = []
        for node in walk(self.tree):
            if node.object is not None:
                out.append(node.object)
            out.extend(node.properties)
            if node.transform is not None:
                out.append(node.transform)
            if node.animation is not None:
                out.append(node.animation)
        return out

    def get_scene(self) -> str:
        """The standalone page: meshcat's viewer script inlined, then every command."""
        from meshcat.servers.zmqserver import VIEWER_ROOT, create_command

        with open(os.path.join(VIEWER_ROOT, "main.min.js"), encoding="utf-8") as fh:
            mainminjs = fh.read()
        commands = "".join(create_command(c) for c in self.commands())
        return _PAGE.format(mainminjs=mainminjs, commands=commands)

    def get_image(self):
        raise RuntimeError("no meshcat viewer is running: still frames are drawn with matplotlib (still_frame)")

    def wait(self):
        raise RuntimeError("no meshcat viewer is running: the scene is only written as a static page")

    def open(self):
        return self.wait()


def _recording_visualizer():
    """A ``meshcat.Visualizer`` at meshcat's default root (``/meshcat``) drawing into a fresh
    :class:`_SceneRecorder`; given a window, meshcat starts no server."""
    from meshcat import Visualizer

    return Visualizer(window=_SceneRecorder())


def _transform(R=np.eye(3), p=np.zeros(3)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _align_y(d: np.ndarray) -> np.ndarray:
    """Rotation taking the y axis (meshcat's cylinder axis) onto direction d."""
    y = np.array([0.0, 1.0, 0.0])
    n = d / np.linalg.norm(d)
    v = np.cross(y, n)
    c = float(y @ n)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


def _frustum_corners(intrinsics: CameraIntrinsics, depth: float) -> np.ndarray:
    """The image corners (0,0), (w,0), (w,h), (0,h) back-projected to ``depth`` in the camera frame (4, 3)."""
    w, h = intrinsics.width, intrinsics.height
    return np.array([[depth * (u - intrinsics.cx) / intrinsics.fx, depth * (v - intrinsics.cy) / intrinsics.fy, depth]
                     for u, v in ((0, 0), (w, 0), (w, h), (0, h))])


def _params_of(record: Record, params: SystemParams | None) -> SystemParams:
    """``params``, else the plant parameters the record was flown with, else the defaults."""
    if not isinstance(record, Record):
        raise ValueError(f"record must be an eshpc Record, got {type(record).__name__}")
    if params is not None:
        return params
    return SystemParams.from_dict(record.metadata["plant_params"]) if "plant_params" in record.metadata \
        else SystemParams()


def _build_scene(vis, params: SystemParams, intrinsics: CameraIntrinsics, frustum_depth: float):
    import meshcat.geometry as g

    dark = g.MeshLambertMaterial(color=0x303040)
    quad = vis["quad"]
    quad["body"].set_object(g.Box([0.10, 0.10, 0.03]), dark)
    arm = 0.12
    for i, ang in enumerate(np.deg2rad([45, 135, 225, 315])):
        c, s = np.cos(ang), np.sin(ang)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        quad[f"arm{i}"].set_object(g.Box([2 * arm, 0.012, 0.008]), dark)
        quad[f"arm{i}"].set_transform(_transform(Rz))
        Rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])  # cylinder axis y -> z
        quad[f"rotor{i}"].set_object(
            g.Cylinder(0.004, 0.06), g.MeshLambertMaterial(color=0x4a90d9, opacity=0.6, transparent=True))
        quad[f"rotor{i}"].set_transform(_transform(Rx, [arm * c, arm * s, 0.02]))
    # camera frustum in the camera frame: apex at the optical centre, base at frustum_depth
    corners = _frustum_corners(intrinsics, frustum_depth)
    verts = np.vstack([np.zeros(3), corners])
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    R_QC = quat_to_rot_np(params.camera_quaternion)
    cam = quad["camera"]
    cam.set_transform(_transform(R_QC, params.camera_position))
    cam["frustum"].set_object(g.TriangularMeshGeometry(verts, faces),
                              g.MeshBasicMaterial(color=0x9467bd, opacity=0.18, transparent=True))
    # the image's long (x) axis, so a reader sees which way the camera is widest
    cam["long_axis"].set_object(g.Box([2 * abs(corners[0][0]), 0.004, 0.004]),
                                g.MeshBasicMaterial(color=0x9467bd))
    cam["long_axis"].set_transform(_transform(p=[0, 0, frustum_depth]))
    vis["payload"].set_object(g.Sphere(0.03), g.MeshLambertMaterial(color=0xd62728))
    for name, color in (("cable_taut", _TAUT), ("cable_slack", _SLACK)):
        vis[name].set_object(g.Cylinder(1.0, 0.004), g.MeshBasicMaterial(color=color))


def _line(vis, name, points, color):
    import meshcat.geometry as g

    pts = np.asarray(points, dtype=np.float32).T
    vis[name].set_object(g.Line(g.PointsGeometry(pts), g.LineBasicMaterial(color=color, linewidth=2)))


def animate_record(record: Record, path: Path | str, params: SystemParams | None = None, *, fps: int = 30,
                   reference: np.ndarray | None = None, show_trace: bool = True,
                   intrinsics: CameraIntrinsics = CameraIntrinsics(), frustum_depth: float = 0.55,
                   speed: float = 1.0) -> Path:
    """Write the flight in ``record`` as a standalone meshcat HTML page at ``path``.

    reference : optional (K, 3) array of payload reference positions to draw.
    speed : playback speed (1 = real time).
    Returns the written path. No server is started and no socket opened: the scene
    is recorded in process and written with its still frame (``path`` with suffix
    ``.png``) all or none, atomically.
    """
    from meshcat.animation import Animation

    params = _params_of(record, params)
    if len(record) < 2:
        raise ValueError("record has fewer than two samples: nothing to animate")
    if not (isinstance(fps, int) and 1 <= fps <= 120):
        raise ValueError(f"fps must be a whole number in [1, 120], got {fps!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    vis = _recording_visualizer()
    _build_scene(vis, params, intrinsics, frustum_depth)
    if reference is not None:
        _line(vis, "reference", reference, 0x1f77b4)
    if show_trace:
        _line(vis, "payload_trace", record.x[:, X.xL], 0xaaaaaa)
    # orbit target: the middle of the flight; the offset is in meshcat's y-up camera frame
    camera_target = 0.5 * (record.x[:, X.xQ].min(axis=0) + record.x[:, X.xQ].max(axis=0)) - [0, 0, 0.25]
    vis["/Cameras/default"].set_transform(_transform(p=camera_target))
    extent = float(np.ptp(record.x[:, X.xQ], axis=0).max())
    zoom = max(1.0, extent / 1.6)  # back the camera off so long flights stay in view
    vis["/Cameras/default/rotated/<object>"].set_property("position", [1.3 * zoom, 0.9 * zoom, 1.3 * zoom])
    anim = Animation(default_framerate=fps)
    t_frames = np.arange(record.t[0], record.t[-1] + 1e-9, speed / fps)
    idx = np.clip(np.searchsorted(record.t, t_frames), 0, len(record) - 1)
    for frame, k in enumerate(idx):
        x = record.x[k]
        with anim.at_frame(vis, frame) as f:
            f["quad"].set_transform(_transform(quat_to_rot_np(x[X.q]), x[X.xQ]))
            f["payload"].set_transform(_transform(p=x[X.xL]))
            d = x[X.xL] - x[X.xQ]
            length = max(float(np.linalg.norm(d)), 1e-6)
            T = _transform(_align_y(d), 0.5 * (x[X.xL] + x[X.xQ]))
            taut = bool(record.s[k])
            for name, visible in (("cable_taut", taut), ("cable_slack", not taut)):
                f[name].set_transform(T)
                f[name].set_property("scale", "vector3", [1.0, length, 1.0])
                f[name].set_property("visible", "boolean", visible)
    vis.set_animation(anim, play=True, repetitions=1_000_000)  # loop (0 would play no repetition)
    html = vis.static_html()
    png = _still_frame_png(record, params, None, reference, intrinsics, 0.3)
    html_bytes = html.encode("utf-8")
    # both files are complete in memory before either is written; then all or none
    atomic_files({path: lambda fh: fh.write(html_bytes), path.with_suffix(".png"): lambda fh: fh.write(png)},
                 binary=True)
    return path


def still_frame(record: Record, path: Path | str, params: SystemParams | None = None, *,
                time: float | None = None, reference: np.ndarray | None = None,
                intrinsics: CameraIntrinsics = CameraIntrinsics(), frustum_depth: float = 0.3) -> Path:
    """Write one frame of the animation's scene as a PNG at ``path`` (default: the middle of
    the flight) and return the path: quadrotor arms, cable (green taut, orange slack), payload,
    the camera's viewing frustum, the reference (blue) and the flown payload path (grey).

    Drawn with matplotlib's object API, so it never touches the pyplot backend; the file is
    written atomically (a failure leaves no partial file)."""
    params = _params_of(record, params)
    path = Path(path)
    data = _still_frame_png(record, params, time, reference, intrinsics, frustum_depth,
                            fmt=path.suffix[1:].lower() or "png")
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_bytes(path, data)


def _still_frame_png(record: Record, params: SystemParams, time: float | None, reference: np.ndarray | None,
                     intrinsics: CameraIntrinsics, frustum_depth: float, fmt: str = "png") -> bytes:
    """The still frame drawn by :func:`still_frame`, as the bytes of an image file (``fmt``)."""
    from matplotlib.figure import Figure

    if len(record) < 1:
        raise ValueError("record is empty: nothing to draw")
    t0, t1 = float(record.t[0]), float(record.t[-1])
    time = 0.5 * (t0 + t1) if time is None else float(time)
    if not t0 <= time <= t1:
        raise ValueError(f"time must lie in the record's span [{t0:.3f}, {t1:.3f}] s, got {time}")
    k = int(np.clip(np.searchsorted(record.t, time), 0, len(record) - 1))
    x = record.x[k]
    R, xQ, xL = quat_to_rot_np(x[X.q]), x[X.xQ], x[X.xL]

    fig = Figure(figsize=(6.0, 4.5), dpi=120)
    ax = fig.add_subplot(projection="3d")
    if reference is not None:
        ref = np.asarray(reference, dtype=float)
        ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], color="#1f77b4", lw=1.0, label="payload reference")
    ax.plot(*record.x[:, X.xL].T, color="#aaaaaa", lw=1.0, label="payload path")
    arm = 0.12
    for ang in np.deg2rad([45, 225, 135, 315]).reshape(2, 2):
        ends = np.array([xQ + R @ (arm * np.array([np.cos(a), np.sin(a), 0.0])) for a in ang])
        ax.plot(*ends.T, color="#303040", lw=2.5)
    taut = bool(record.s[k])
    ax.plot(*np.array([xQ, xL]).T, color="#2ca02c" if taut else "#ff7f0e", lw=1.5,
            label="cable (taut)" if taut else "cable (slack)")
    ax.scatter(*xL, color="#d62728", s=30, label="payload")
    R_QC = quat_to_rot_np(params.camera_quaternion)
    apex = xQ + R @ np.asarray(params.camera_position, dtype=float)
    corners = apex + _frustum_corners(intrinsics, frustum_depth) @ (R @ R_QC).T
    for corner in corners:
        ax.plot(*np.array([apex, corner]).T, color="#9467bd", lw=0.6)
    ax.plot(*np.vstack([corners, corners[:1]]).T, color="#9467bd", lw=0.6, label="camera view")
    pts = np.vstack([record.x[:, X.xL], record.x[:, X.xQ], corners]
                    + ([np.asarray(reference)] if reference is not None else []))
    lo, hi = pts.min(axis=0) - 0.15, pts.max(axis=0) + 0.15
    # equal metres on every axis, but no axis thinner than 40 % of the longest (a long straight
    # flight would otherwise be drawn as a sliver): pad the short axes around their centre
    span = np.maximum(hi - lo, 0.4 * float(np.max(hi - lo)))
    lo, hi = 0.5 * (lo + hi) - span / 2, 0.5 * (lo + hi) + span / 2
    ax.set_xlim(lo[0], hi[0]); ax.set_ylim(lo[1], hi[1]); ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(span)
    ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]"); ax.set_zlabel("z [m]")
    ax.set_title(f"still frame at t = {record.t[k]:.2f} s (the animation is in the HTML book)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, metadata={"Software": None})
    return buf.getvalue()
