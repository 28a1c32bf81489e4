"""Web replay of a gtsjax log with viser, and a self-contained HTML export.

Live (`gtsjax replay FILE.mcap`): the track surface, both boundaries, the racing line and the start
line; cars as boxes (the ego red, opponents blue, a label above each); speed-coloured trails of
the last TRAIL_S seconds; the ego's lidar rays (toggle). GUI: play / pause, a time slider,
playback speed, episode and car selectors, a camera that follows the chosen car, and a panel with
speed, lap, lap times, gap to the ego and contacts. GUI state is shared by every connected browser.

Export (`--export FILE.html`): the same scene recorded with viser's scene serializer (every
`stride`-th step, real-time pacing) into one HTML file that plays without a server; each car's
whole speed-coloured trajectory is drawn for the episode, the GUI panel is not part of it.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from gtsjax import atomic
from gtsjax.logging.mcap_io import CAR_HEIGHT, RecordedLog

TRAIL_S = 15.0
EGO_RGB = (230, 30, 30)
OPP_RGB = (40, 90, 230)
SURFACE_RGB = (92, 92, 100)
SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x", "8x")
V_COLOUR_MAX = 80.0  # m/s at the red end of the trail colours


def _speed_rgb(v) -> np.ndarray:
    """(...,) m/s -> (..., 3) uint8: blue (slow) -> green -> yellow -> red (fast)."""
    u = np.clip(np.asarray(v, np.float64) / V_COLOUR_MAX, 0.0, 1.0)
    stops = np.array([[40, 60, 230], [40, 200, 90], [250, 220, 40], [230, 30, 30]], np.float64)
    x = u * (len(stops) - 1)
    i = np.minimum(x.astype(int), len(stops) - 2)
    f = (x - i)[..., None]
    return (stops[i] * (1 - f) + stops[i + 1] * f).astype(np.uint8)


def _wxyz(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))


LINE_TOL = 0.02  # m: how far a drawn track line may stray from its samples (the lines are 0.3-0.5 m wide)


def _douglas_peucker(pts: np.ndarray, tol: float) -> np.ndarray:
    """Sorted indices of the vertices of the open polyline pts (N, 2) that Douglas-Peucker keeps:
    every dropped vertex lies within `tol` of the segment between its kept neighbours."""
    keep = np.zeros(len(pts), bool)
    keep[[0, -1]] = True
    stack = [(0, len(pts) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        ab, rel = pts[j] - pts[i], pts[i + 1:j] - pts[i]
        # distance to the chord as a segment (a point that doubles back beyond its end is far from
        # it, however near its line); a chord of no length is its end point
        t = np.clip(rel @ ab / max(float(ab @ ab), 1e-300), 0.0, 1.0)
        d = np.hypot(*(rel - t[:, None] * ab).T)
        k = int(np.argmax(d))
        if d[k] > tol:
            m = i + 1 + k
            keep[m] = True
            stack += [(i, m), (m, j)]
    return np.flatnonzero(keep)


def _simplify_closed(poly: np.ndarray, tol: float = LINE_TOL) -> np.ndarray:
    """(M, 2) vertices of the closed polyline poly (N, 2) with those Douglas-Peucker can drop
    within `tol` left out. Fewer segments for the browser to draw: world-unit lines cost it per
    segment, and the ~6,600 of a 4.4 km track's three lines held software WebGL at ~1 frame/s."""
    poly = np.asarray(poly, np.float64)
    if len(poly) < 4:
        return poly
    far = int(np.argmax(np.hypot(*(poly - poly[0]).T)))  # split the loop where it is widest
    loop = np.r_[poly, poly[:1]]
    a = _douglas_peucker(loop[:far + 1], tol)
    b = far + _douglas_peucker(loop[far:], tol)
    return loop[np.r_[a, b[1:-1]]]


def _closed_segments(poly: np.ndarray, z: float) -> np.ndarray:
    """(M, 2, 3) float32 segments of the closed polyline poly (N, 2), simplified, at height z."""
    poly = _simplify_closed(poly)
    a = np.c_[poly, np.full(len(poly), z)]
    return np.stack([a, np.roll(a, -1, axis=0)], axis=1).astype(np.float32)


def _track_arrays(log: RecordedLog) -> dict:
    """left/right/xy/racing polylines from the log's metadata (exact) or its /track scene."""
    from gtsjax.logging.mcap_io import decode_array

    meta = log.metadata.get("gtsjax.track")
    if meta:
        xy = decode_array(meta["xy_array"]).astype(np.float64)
        nrm = decode_array(meta["normal_array"]).astype(np.float64)
        off = np.zeros(len(xy))
        p = log.metadata.get("gtsjax.params", {})
        if ".driver.line_offset" in p:
            off = decode_array(p[".driver.line_offset"]).astype(np.float64)
        return {"xy": xy, "left": decode_array(meta["left_array"]).astype(np.float64),
                "right": decode_array(meta["right_array"]).astype(np.float64),
                "racing": xy + nrm * off[:, None]}
    if log.track_scene is not None:  # a log without metadata: fall back on the Foxglove scene
        ent = log.track_scene.entities[0]
        lines = [np.array([[q.x, q.y] for q in ln.points]) for ln in ent.lines]
        return {"xy": 0.5 * (lines[0] + lines[1]), "left": lines[0], "right": lines[1],
                "racing": lines[2]}
    raise ValueError(f"{log.path}: the log holds no track geometry")


def _car_dims(log: RecordedLog) -> tuple[float, float]:
    v = log.metadata.get("gtsjax.vehicle", {})
    return float(v.get("length", 4.2)), float(v.get("width", 1.8))


def _lidar_angles(log: RecordedLog, n: int) -> np.ndarray:
    a0, a1 = log.lidar_angles or (-math.radians(108), math.radians(108))
    return np.linspace(a0, a1, n)


class _Scene:
    """The 3D content shared by the live page and the export."""

    def __init__(self, server, log: RecordedLog):
        self.server, self.log = server, log
        sc = server.scene
        sc.set_up_direction("+z")
        g = _track_arrays(log)
        self.geom = g
        left, right = g["left"], g["right"]
        n = len(left)
        verts = np.zeros((2 * n, 3), np.float32)
        verts[0::2, :2], verts[1::2, :2] = left, right
        i = np.arange(n)
        j = (i + 1) % n
        faces = np.concatenate([np.stack([2 * i, 2 * i + 1, 2 * j], -1),
                                np.stack([2 * j, 2 * i + 1, 2 * j + 1], -1)]).astype(np.uint32)
        self.surface = sc.add_mesh_simple("/track/surface", verts, faces, color=SURFACE_RGB,
                                          side="double", flat_shading=True, cast_shadow=False)
        self.bounds = [sc.add_line_segments(f"/track/{name}", _closed_segments(g[name], 0.05),
                                            (245, 245, 245), thickness=0.5)
                       for name in ("left", "right")]
        self.racing = sc.add_line_segments("/track/racing_line", _closed_segments(g["racing"], 0.06),
                                           (25, 25, 25), thickness=0.3)  # dark: trails use the colours
        start = np.array([[[*left[0], 0.08], [*right[0], 0.08]]], np.float32)
        sc.add_line_segments("/track/start", start, (20, 220, 80), thickness=1.0)
        lo, hi = np.min(np.r_[left, right], 0), np.max(np.r_[left, right], 0)
        self.centre = 0.5 * (lo + hi)
        self.extent = float(np.max(hi - lo))
        server.initial_camera.position = (self.centre[0], self.centre[1] - 0.35 * self.extent,
                                          0.9 * self.extent)
        server.initial_camera.look_at = (self.centre[0], self.centre[1], 0.0)
        server.initial_camera.far = 20.0 * self.extent
        self.dims = _car_dims(log)
        self.cars: list = []
        self.labels: list = []
        self.trails: list = []
        self.lidar = None
        self._n_cars = 0

    def ensure_cars(self, n_cars: int):
        sc = self.server.scene
        L, W = self.dims
        while self._n_cars < n_cars:
            i = self._n_cars
            rgb = EGO_RGB if i == 0 else OPP_RGB
            self.cars.append(sc.add_box(f"/cars/car{i}", color=rgb, dimensions=(L, W, CAR_HEIGHT),
                                        position=(0.0, 0.0, -100.0)))
            self.labels.append(sc.add_label(f"/cars/car{i}/label", "ego" if i == 0 else f"car {i}",
                                            position=(0.0, 0.0, CAR_HEIGHT)))
            self.trails.append(None)
            self._n_cars += 1
        for i in range(n_cars, self._n_cars):
            self.cars[i].visible = False

    def place_cars(self, ep, k: int):
        c = ep.cars
        for i in range(ep.n_cars):
            box = self.cars[i]
            on = bool(c["active"][k, i])
            box.visible = on
            if on:
                box.position = (float(c["x"][k, i]), float(c["y"][k, i]), 0.5 * CAR_HEIGHT)
                box.wxyz = _wxyz(float(c["yaw"][k, i]))

    def trail(self, ep, i: int, k0: int, k1: int, visible: bool = True):
        """Speed-coloured trail of car i over steps k0..k1 (replaces the previous one)."""
        c = ep.cars
        k0 = max(0, k0)
        name = f"/trails/car{i}"
        if k1 - k0 < 1 or not bool(c["active"][k1, i]) or not visible:
            if self.trails[i] is not None:
                self.trails[i].visible = False
            return
        p = np.stack([c["x"][k0:k1 + 1, i], c["y"][k0:k1 + 1, i],
                      np.full(k1 - k0 + 1, 0.15, np.float32)], -1)
        seg = np.stack([p[:-1], p[1:]], 1).astype(np.float32)
        col = _speed_rgb(c["speed"][k0 + 1:k1 + 1, i])
        self.trails[i] = self.server.scene.add_line_segments(
            name, seg, np.repeat(col[:, None], 2, 1), thickness=0.6)

    def rays(self, ep, k: int, visible: bool):
        sc = self.server.scene
        if not visible:
            if self.lidar is not None:
                self.lidar.visible = False
            return
        r = ep.lidar[k].astype(np.float64)
        ang = _lidar_angles(self.log, len(r)) + float(ep.cars["yaw"][k, 0])
        o = np.array([float(ep.cars["x"][k, 0]), float(ep.cars["y"][k, 0]), 0.6])
        end = np.c_[o[0] + r * np.cos(ang), o[1] + r * np.sin(ang), np.full(len(r), 0.6)]
        seg = np.stack([np.broadcast_to(o, end.shape), end], 1).astype(np.float32)
        hit = r < 19.99
        col = np.where(hit[:, None], np.array([255, 60, 200]), np.array([120, 220, 255])).astype(np.uint8)
        self.lidar = sc.add_line_segments("/lidar/ego", seg, np.repeat(col[:, None], 2, 1),
                                          thickness=0.08)


def _panel(ep, k: int, episode: int, n_eps: int) -> str:
    c = ep.cars
    t = float(ep.t[k])
    along = c["s"][0] + c["progress"]  # (T, C) distance along the track since the start line
    rows = ["| car | km/h | lap | lap clock | last lap | gap to ego | contact |",
            "|---|---|---|---|---|---|---|"]
    v_ego = max(float(c["speed"][k, 0]), 1.0)
    for i in range(ep.n_cars):
        if not bool(c["active"][k, i]):
            continue
        gap = float(along[k, i] - along[k, 0])
        gap_txt = "-" if i == 0 else f"{gap:+.1f} m ({gap / v_ego:+.1f} s)"
        last = float(c["last_lap"][k, i])
        contact = ("wall " if c["wall_contact"][k, i] > 0 else "") + \
                  ("car" if c["car_contact"][k, i] > 0 else "")
        rows.append(f"| {'ego' if i == 0 else i} | {3.6 * float(c['speed'][k, i]):.0f} | "
                    f"{int(c['laps'][k, i])} | {float(c['lap_clock'][k, i]):.1f} s | "
                    f"{'-' if not math.isfinite(last) else f'{last:.2f} s'} | {gap_txt} | "
                    f"{contact or '-'} |")
    head = (f"**t = {t:.1f} s** &nbsp; step {int(ep.step[k])} / {int(ep.step[-1])} &nbsp; "
            f"episode {episode + 1} of {n_eps}")
    return head + "\n\n" + "\n".join(rows)


class Replay:
    """The live page: scene + GUI + a playback thread. `close()` stops the thread."""

    def __init__(self, log: RecordedLog, server):
        self.log, self.server = log, server
        self.scene = _Scene(server, log)
        self.episode = 0
        self.k = 0
        self.playing = False
        self.speed = 1.0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        gui = server.gui
        with gui.add_folder("Playback"):
            self.play_btn = gui.add_button("Play", icon=None)
            self.pause_btn = gui.add_button("Pause")
            self.time = gui.add_slider("Time (s)", min=0.0, max=self._t_max(), step=0.1,
                                       initial_value=0.0)
            self.speed_dd = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
            self.ep_dd = gui.add_dropdown("Episode", [f"episode {e.index}" for e in log.episodes],
                                          initial_value=f"episode {log.episodes[0].index}")
        with gui.add_folder("View"):
            n_max = max(e.n_cars for e in log.episodes)
            self.follow = gui.add_dropdown("Follow car", ["none", "ego"] + [f"car {i}" for i in range(1, n_max)],
                                           initial_value="none")
            self.show_lidar = gui.add_checkbox("Lidar rays", True)
            self.show_trails = gui.add_checkbox("Trails", True)
            self.show_track = gui.add_checkbox("Track", True)
        with gui.add_folder("Cars"):
            self.panel = gui.add_markdown("")
        self.play_btn.on_click(lambda _: self.set_playing(True))
        self.pause_btn.on_click(lambda _: self.set_playing(False))
        self.time.on_update(lambda _: self._from_slider())
        self.speed_dd.on_update(lambda _: self._set_speed())
        self.ep_dd.on_update(lambda _: self.set_episode(self.ep_dd.value))
        self.follow.on_update(lambda _: self.render())
        self.show_lidar.on_update(lambda _: self.render())
        self.show_trails.on_update(lambda _: self.render())
        self.show_track.on_update(lambda _: self._track_visible())
        self.render()
        self._thread = threading.Thread(target=self._loop, name="gtsjax-replay", daemon=True)
        self._thread.start()

    # -- state
    @property
    def ep(self):
        return self.log.episodes[self.episode]

    def _t_max(self) -> float:
        return round(float(self.log.episodes[self.episode].t[-1]), 1)

    def set_playing(self, on: bool):
        with self._lock:
            if on and self.k >= self.ep.n_steps - 1:
                self.k = 0
            self.playing = on

    def _set_speed(self):
        self.speed = float(self.speed_dd.value.rstrip("x"))

    def set_episode(self, label: str):
        with self._lock:
            idx = [f"episode {e.index}" for e in self.log.episodes].index(label)
            self.episode, self.k = idx, 0
            self.time.max = self._t_max()
            self.render(update_slider=True)

    def _from_slider(self):
        with self._lock:
            k = int(round(float(self.time.value) / 0.1))
            k = int(np.clip(np.searchsorted(self.ep.step, k), 0, self.ep.n_steps - 1))
            if k != self.k:
                self.k = k
                self.render()

    def _track_visible(self):
        on = bool(self.show_track.value)
        self.scene.surface.visible = on
        for h in self.scene.bounds:
            h.visible = on
        self.scene.racing.visible = on

    # -- drawing
    def render(self, update_slider: bool = False):
        with self._lock:
            ep, k = self.ep, self.k
            sc = self.scene
            with self.server.atomic():
                sc.ensure_cars(ep.n_cars)
                sc.place_cars(ep, k)
                n_trail = int(TRAIL_S / 0.1)
                for i in range(ep.n_cars):
                    sc.trail(ep, i, k - n_trail, k, bool(self.show_trails.value))
                sc.rays(ep, k, bool(self.show_lidar.value))
                self.panel.content = _panel(ep, k, self.episode, len(self.log.episodes))
                if update_slider:
                    self.time.value = round(float(ep.t[k]), 1)
            self._camera(ep, k)

    def _camera(self, ep, k: int):
        f = self.follow.value
        if f == "none":
            return
        i = 0 if f == "ego" else int(f.split()[1])
        if i >= ep.n_cars:
            return
        x, y, yaw = (float(ep.cars[n][k, i]) for n in ("x", "y", "yaw"))
        pos = (x - 25.0 * math.cos(yaw), y - 25.0 * math.sin(yaw), 12.0)
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.position = pos
                client.camera.look_at = (x, y, 0.0)

    def _loop(self):
        last = time.perf_counter()
        acc = 0.0
        while not self._stop.wait(0.05):
            now = time.perf_counter()
            dt, last = now - last, now
            with self._lock:
                if not self.playing:
                    acc = 0.0
                    continue
                acc += dt * self.speed / 0.1
                adv = int(acc)
                if adv < 1:
                    continue
                acc -= adv
                self.k = min(self.k + adv, self.ep.n_steps - 1)
                if self.k >= self.ep.n_steps - 1:
                    self.playing = False
                self.render(update_slider=True)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)


def start_server(log: RecordedLog, host: str = "127.0.0.1", port: int = 8080, verbose: bool = True):
    """Start a viser server for `log` (port 0 = any free port). Returns (server, replay)."""
    import viser

    server = viser.ViserServer(host=host, port=port, label="gtsjax replay", verbose=verbose)
    return server, Replay(log, server)


def serve(log: RecordedLog, host: str = "127.0.0.1", port: int = 8080):
    server, rep = start_server(log, host, port)
    print(f"gtsjax replay: http://{host}:{server.get_port()}  (Ctrl-C to stop)", flush=True)
    try:
        server.sleep_forever()
    finally:
        rep.close()
        server.stop()


def export_html(log: RecordedLog, path, stride: int = 2) -> int:
    """Write one self-contained HTML file that plays the log without a server. Returns its size."""
    import viser

    stride = max(1, int(stride))
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        sc = _Scene(server, log)
        rec = server.get_scene_serializer()
        for ep in log.episodes:
            sc.ensure_cars(ep.n_cars)
            for i in range(ep.n_cars):
                sc.trail(ep, i, 0, ep.n_steps - 1)
            ks = list(range(0, ep.n_steps, stride))
            for n, k in enumerate(ks):
                sc.place_cars(ep, k)
                sc.rays(ep, k, True)
                if n + 1 < len(ks):
                    rec.insert_sleep(float(ep.t[ks[n + 1]] - ep.t[k]))
            rec.insert_sleep(0.5)
        html = rec.as_html()
    finally:
        server.stop()
    atomic.write_text(path, html)
    return len(html.encode("utf-8"))
