"""The meshcat animation pages: written with no network listener, embedding the whole scene
with one animation, identical to what meshcat's own server would have assembled, and written
atomically (a failure leaves no partial file)."""

import base64
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import eshpc
from eshpc.viz import animation
from eshpc.viz.animation import animate_record, still_frame

_BLOB = re.compile(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)')


@pytest.fixture(scope="module")
def record(params):
    """A short real flight (0.3 s, 10 animation frames at 30 fps)."""
    return eshpc.simulate(eshpc.QuadrotorSE3Controller(params), eshpc.swing_state(params), 0.3)


def _embedded_commands(html: str) -> list[dict]:
    import umsgpack

    return [umsgpack.unpackb(base64.b64decode(b)) for b in _BLOB.findall(html)]


# --- (1) no network listener ---------------------------------------------------------------

def test_writing_opens_no_socket_and_starts_no_process(record, params, tmp_path, monkeypatch):
    """Every way the old code reached the network is intercepted, recorded and refused (so a
    regression fails here without ever exposing a port): Python sockets (tornado's web server
    binds through socket.socket), ZMQ sockets (created in C, so socket.socket would not see
    them) and child processes (meshcat's server runs as one, binding in the child where no
    in-process patch reaches)."""
    import zmq

    calls = []

    def refuse(what):
        def wrapper(*args, **kwargs):
            calls.append(what)
            raise OSError(f"test: {what} refused while writing an animation")
        return wrapper

    for name in ("bind", "listen", "connect", "connect_ex"):
        monkeypatch.setattr(socket.socket, name, refuse(f"socket.{name}"))
    monkeypatch.setattr(zmq.Context, "socket", refuse("zmq.Context.socket"))
    monkeypatch.setattr(subprocess.Popen, "__init__", refuse("subprocess.Popen"))
    for name in ("fork", "forkpty", "posix_spawn", "posix_spawnp", "system", "execv", "execve"):
        if hasattr(os, name):
            monkeypatch.setattr(os, name, refuse(f"os.{name}"))

    out = animate_record(record, tmp_path / "a.html", params)
    assert calls == []
    assert out.stat().st_size > 100_000 and out.with_suffix(".png").exists()


def _descendants_and_listeners():
    """(pids of this process's descendants, local addresses of TCP sockets in LISTEN state owned
    by this process or a descendant), read from /proc: a descendant's sockets are found through
    its fd links (socket:[inode]) and matched against /proc/net/tcp{,6} (state 0A = LISTEN)."""
    me = os.getpid()
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue  # exited meanwhile
        children.setdefault(ppid, []).append(int(d))
    family, todo = [], [me]
    while todo:
        pid = todo.pop()
        family.append(pid)
        todo.extend(children.get(pid, []))
    inodes = set()
    for pid in family:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    listening = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table) as fh:
                rows = fh.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            if len(f) > 9 and f[3] == "0A" and f[9] in inodes:
                listening.add(f[1])
    return set(family) - {me}, listening


@pytest.mark.skipif(not os.path.exists("/proc/net/tcp"), reason="needs Linux /proc")
def test_no_listening_socket_appears_in_proc_while_writing(record, params, tmp_path):
    """The kernel's view, independent of how a listener would be opened: while the page is
    written, a thread polls /proc every few milliseconds for listening TCP sockets (IPv4 and
    IPv6) of this process and of any descendant, and for descendants at all. Only this
    process's own sockets are inspected, so other users' servers on the shared machine
    (port 7000 included) cannot disturb the test. The probe is first shown to see a listener
    held by a child process (the way meshcat's server held its ports)."""
    holder = ("import socket, time; s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen(); "
              "print('up', flush=True); time.sleep(60)")
    child = subprocess.Popen([sys.executable, "-S", "-c", holder], stdout=subprocess.PIPE)
    try:
        assert child.stdout.readline().strip() == b"up"
        kids, listening = _descendants_and_listeners()
        assert child.pid in kids and listening, "the /proc probe does not see a child's listener"
    finally:
        child.kill()
        child.wait()
        child.stdout.close()
    base_kids, base_listening = _descendants_and_listeners()

    seen_kids, seen_listening, stop = set(), set(), threading.Event()

    def poll():
        while not stop.is_set():
            kids, listening = _descendants_and_listeners()
            seen_kids.update(kids - base_kids)
            seen_listening.update(listening - base_listening)
            time.sleep(0.005)

    watcher = threading.Thread(target=poll, daemon=True)
    watcher.start()
    try:
        animate_record(record, tmp_path / "a.html", params)
    finally:
        stop.set()
        watcher.join()
    assert seen_listening == set(), f"listening sockets opened while writing: {seen_listening}"
    assert seen_kids == set(), f"child processes started while writing: {seen_kids}"


# --- (2) the page embeds the scene ---------------------------------------------------------

def test_page_embeds_the_scene_and_exactly_one_animation(record, params, tmp_path):
    from meshcat.servers.zmqserver import VIEWER_ROOT

    out = animate_record(record, tmp_path / "flight.html", params, fps=30)
    html = out.read_text(encoding="utf-8")
    # standalone: the viewer is inlined, nothing is loaded or connected to
    with open(os.path.join(VIEWER_ROOT, "main.min.js"), encoding="utf-8") as fh:
        assert fh.read() in html
    assert "<script src" not in html and "viewer.connect" not in html and "new MeshCat.Viewer" in html
    cmds = _embedded_commands(html)
    assert len(cmds) == len(_BLOB.findall(html)) > 10

    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    expected = {"/meshcat/quad/body", "/meshcat/quad/camera/frustum", "/meshcat/quad/camera/long_axis",
                "/meshcat/payload", "/meshcat/cable_taut", "/meshcat/cable_slack", "/meshcat/payload_trace"}
    expected |= {f"/meshcat/quad/{part}{i}" for part in ("arm", "rotor") for i in range(4)}
    assert objects == expected
    assert {c["path"] for c in cmds if c["type"] == "set_transform"} >= {"/Cameras/default", "/meshcat/quad/camera"}

    anims = [c for c in cmds if c["type"] == "set_animation"]
    assert len(anims) == 1
    anim = anims[0]
    assert anim["options"] == {"play": True, "repetitions": 1_000_000}
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    assert set(clips) == {"/meshcat/quad", "/meshcat/payload", "/meshcat/cable_taut", "/meshcat/cable_slack"}
    n_frames = len(np.arange(record.t[0], record.t[-1] + 1e-9, 1 / 30))
    assert n_frames == 10
    for clip in clips.values():
        assert clip["fps"] == 30 and clip["tracks"]
        for track in clip["tracks"]:
            assert [k["time"] for k in track["keys"]] == list(range(n_frames))
    # the quadrotor's keyed positions are the flown ones
    pos = next(t for t in clips["/meshcat/quad"]["tracks"] if t["name"] == ".position")
    np.testing.assert_allclose(pos["keys"][0]["value"], record.x[0, eshpc.X.xQ])
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- (3) equivalence with meshcat's own Visualizer and server ------------------------------

class _FakeZmq:
    def __init__(self):
        self.sent = []

    def send(self, data):
        self.sent.append(data)


def _offline_bridge():
    """meshcat's real server object (ZMQWebSocketBridge) built without its __init__, so it binds
    nothing: its handle_zmq files commands and assembles get_scene exactly as in the server."""
    from meshcat.servers.tree import SceneTree
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    bridge = object.__new__(ZMQWebSocketBridge)
    bridge.tree, bridge.websocket_pool, bridge.zmq_socket = SceneTree(), set(), _FakeZmq()
    return bridge


def test_recorded_commands_equal_what_meshcat_would_have_sent():
    """A small scene (replaced object, reset properties, a delete, an animation) drawn through
    the recorder gives exactly the commands meshcat's command objects lower to, packed as
    ViewerWindow.send packs them, in the order the server replays them."""
    import meshcat.geometry as g
    import umsgpack
    from meshcat.animation import Animation
    from meshcat.commands import SetAnimation, SetObject, SetProperty, SetTransform
    from meshcat.path import Path as MPath

    box = g.Box([0.1, 0.2, 0.3])
    # a Mesh object (not geometry + material, which set_object wraps in a Mesh with a fresh uuid1)
    # so that the expected command below lowers to the very same uuids
    ball = g.Mesh(g.Sphere(0.05), g.MeshLambertMaterial(color=0x123456))
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    vis = animation._recording_visualizer()
    vis["a"].set_object(box, g.MeshLambertMaterial())
    vis["a"].set_property("visible", False)  # cleared by the next set_object on "a"
    vis["a"].set_object(ball)
    vis["a"].set_property("opacity", 0.5)
    vis["a"]["b"].set_transform(T)
    vis["d"].set_object(box)
    vis["d"].delete()
    vis["/Cameras/default"].set_transform(T)
    anim = Animation(default_framerate=12)
    for frame in range(3):
        with anim.at_frame(vis, frame) as f:
            f["a"].set_transform(T)
            f["a"].set_property("visible", "boolean", frame % 2 == 0)
    vis.set_animation(anim, play=True, repetitions=7)

    def p(*entries):
        return MPath(("meshcat", *entries))

    expected = [
        SetAnimation(anim, play=True, repetitions=7),  # the root node first
        SetObject(ball, path=p("a")),
        SetProperty("opacity", 0.5, p("a")),
        SetTransform(T, p("a", "b")),
        SetTransform(T, MPath(("Cameras", "default"))),
    ]
    recorded = vis.window.commands()
    assert [umsgpack.unpackb(c) for c in recorded] == [c.lower() for c in expected]
    assert recorded == [umsgpack.packb(c.lower()) for c in expected]

    with pytest.raises(RuntimeError, match="one set_animation"):
        vis.set_animation(anim)
    with pytest.raises(RuntimeError):
        vis.get_image()


def test_written_page_is_byte_identical_to_meshcats_static_html(record, params, tmp_path, monkeypatch):
    """Every command animate_record draws is also fed to meshcat's real server code (offline,
    see _offline_bridge) the way ViewerWindow.send frames it; the page written must be
    exactly the page the server's get_scene (what Visualizer.static_html() returned) gives."""
    import umsgpack

    bridge = _offline_bridge()

    class Tee(animation._SceneRecorder):
        def send(self, command):
            super().send(command)
            d = command.lower()
            bridge.handle_zmq([d["type"].encode(), d["path"].encode(), umsgpack.packb(d)])
            assert bridge.zmq_socket.sent[-1] == b"ok"

    monkeypatch.setattr(animation, "_SceneRecorder", Tee)
    out = animate_record(record, tmp_path / "a.html", params, reference=record.x[:, eshpc.X.xL] + 0.01)
    bridge.handle_zmq([b"get_scene"])
    assert out.read_bytes() == bridge.zmq_socket.sent[-1]


# --- (4) atomic writes ---------------------------------------------------------------------

def _boom(*args, **kwargs):
    raise OSError("disk full (test)")


def test_failed_write_leaves_no_partial_file(record, params, tmp_path, monkeypatch):
    page = tmp_path / "a.html"
    page.write_text("previous page")
    with monkeypatch.context() as m:
        m.setattr(os, "fsync", _boom)  # fails after the data went to the temporary file
        with pytest.raises(OSError, match="disk full"):
            animate_record(record, page, params)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.html"]  # no .tmp, no PNG
    assert page.read_text() == "previous page"

    # a failure while drawing the still frame: nothing written at all (both files are built first)
    from matplotlib.figure import Figure

    with monkeypatch.context() as m:
        m.setattr(Figure, "savefig", _boom)
        with pytest.raises(OSError, match="disk full"):
            animate_record(record, tmp_path / "b.html", params)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.html"]

    # still_frame on its own
    with monkeypatch.context() as m:
        m.setattr(os, "fsync", _boom)
        with pytest.raises(OSError, match="disk full"):
            still_frame(record, tmp_path / "s.png", params)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.html"]
    assert still_frame(record, tmp_path / "s.png", params) == tmp_path / "s.png"
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"


def test_output_is_written_where_asked(record, params, tmp_path):
    out = animate_record(record, str(tmp_path / "sub" / "x.html"), params)
    assert out == tmp_path / "sub" / "x.html" and isinstance(out, Path)
    assert sorted(p.name for p in out.parent.iterdir()) == ["x.html", "x.png"]
