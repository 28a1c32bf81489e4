"""The viser replay in a real browser: Debian's chromium, headless, driven by playwright (PyPI).

Skipped when playwright or /usr/bin/chromium is missing (tests/run.sh installs both). The log is
synthetic (written by LogWriter from cars that follow the expressway's centre line), so this test
does not compile the simulator.
"""

from __future__ import annotations

import io
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = os.environ.get("GTSJAX_CHROMIUM", "/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--disable-gpu-sandbox"]
VIEW = {"width": 900, "height": 560}  # small: WebGL renders in software
SCENE_CLIP = {"x": 0, "y": 150, "width": 540, "height": 400}  # page coordinates, left of the GUI panel
# The page holds a zero-size canvas too; plain "canvas" waited on it when it came first (CI).
VISIBLE_CANVAS = "canvas:visible"

pytest.importorskip("playwright.sync_api", reason="playwright not installed (pip install -e '.[test]')")
if not Path(CHROMIUM).exists():
    pytest.skip(f"{CHROMIUM} missing (apt-get install -y chromium)", allow_module_level=True)


def _synthetic_log(path: Path, steps: int = 200):
    from gtsjax.logging import mcap_io
    from gtsjax.logging.mcap_io import CAR_FIELDS, LogWriter
    from gtsjax.logging.record import _track_meta
    from gtsjax.track import get_track

    track = get_track("expressway")
    xy, tan = np.asarray(track.xy, np.float64), np.asarray(track.tangent, np.float64)
    L, ds = float(track.length), float(track.ds)
    T, C = steps + 1, 2
    t = 0.1 * np.arange(T)
    s = np.stack([(30.0 * t) % L, (60.0 + 25.0 * t) % L], 1)
    idx = (s / ds).astype(int) % len(xy)
    cars = {f: np.zeros((T, C), np.float32) for f, dt in CAR_FIELDS.items() if dt is np.float32}
    cars["x"], cars["y"] = xy[idx, 0].astype(np.float32), xy[idx, 1].astype(np.float32)
    cars["yaw"] = np.arctan2(tan[idx, 1], tan[idx, 0]).astype(np.float32)
    cars["speed"] = cars["vx"] = np.array([[30.0, 25.0]] * T, np.float32)
    cars["s"], cars["progress"] = s.astype(np.float32), (s - s[0]).astype(np.float32)
    cars["lap_clock"] = np.repeat(t[:, None], C, 1).astype(np.float32)
    cars["last_lap"][:] = np.inf
    cars["best_lap"][:] = np.inf
    cars["laps"] = np.zeros((T, C), np.int32)
    cars["active"] = np.ones((T, C), bool)
    ego = {f: np.zeros(T, np.float32) for f in mcap_io.EGO_FIELDS}
    lidar = np.full((T, 72), 20.0, np.float32)
    lidar[:, :10] = 6.0
    meta = {"gtsjax.run": {"format": mcap_io.FORMAT, "n_cars": "2"}, "gtsjax.track": _track_meta(track),
            "gtsjax.vehicle": {"length": "4.2", "width": "1.8"}}
    with LogWriter(path, meta, C, (4.2, 1.8), np.linspace(-1.885, 1.885, 72), 20.0, 0.1) as w:
        w.write_episode_start(10**18, {"episode": 0, "steps": steps})
        w.write_frames(0, 0, 10**18, cars, ego, lidar)
    return mcap_io.read_log(path, strict=True)


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    return _synthetic_log(tmp_path_factory.mktemp("browser") / "synthetic.mcap")


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser):
    """A fresh page, closed after the test: a page left open keeps rendering in software and
    slowed the next test's page (CI)."""
    pg = browser.new_page(viewport=VIEW)
    try:
        yield pg
    finally:
        pg.close()


# The scene's pixels read from the 3D canvas itself (viser creates it with preserveDrawingBuffer),
# laid over white as the page shows it (DOM overlays such as labels' HTML are not in it). Not
# page.screenshot: that waits for the compositor's next frame, which in software WebGL took over
# 2 minutes in CI while an earlier test's page, left open, kept rendering.
_READ_CANVAS = """([x, y, w, h]) => {
  const cs = [...document.querySelectorAll("canvas")].filter(c => c.width > 0 && c.height > 0 && c.clientWidth > 0 && c.clientHeight > 0);
  if (!cs.length) return null;
  const c = cs.reduce((a, b) => (a.clientWidth * a.clientHeight >= b.clientWidth * b.clientHeight ? a : b));
  const r = c.getBoundingClientRect(), fx = c.width / r.width, fy = c.height / r.height;
  const o = document.createElement("canvas");
  o.width = w; o.height = h;
  const g = o.getContext("2d");
  g.fillStyle = "#ffffff"; g.fillRect(0, 0, w, h);
  g.drawImage(c, (x - r.left) * fx, (y - r.top) * fy, w * fx, h * fy, 0, 0, w, h);
  return o.toDataURL("image/png");
}"""


def _pixels(page) -> np.ndarray | None:
    """(H, W, 3) int16 RGB of SCENE_CLIP (page coordinates) as the 3D canvas holds it; None while
    the page shows no canvas with pixels (e.g. re-mounted), so that polls retry."""
    import base64

    from PIL import Image

    url = page.evaluate(_READ_CANVAS, [SCENE_CLIP[k] for k in ("x", "y", "width", "height")])
    if not url:
        return None
    png = base64.b64decode(url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def _n_differing(a: np.ndarray | None, ref: np.ndarray) -> int:
    """Pixels of `a` whose RGB differs from `ref`'s by more than 60 in sum (0 when `a` is None)."""
    return 0 if a is None else int((np.abs(a - ref).sum(-1) > 60).sum())


def _poll(fn, timeout: float = 120.0, every: float = 0.25):
    """fn() -> truthy value, polled until it is truthy or the timeout passes."""
    end = time.monotonic() + timeout
    while True:
        v = fn()
        if v or time.monotonic() > end:
            return v
        time.sleep(every)


def _time_shown(page) -> float | None:
    txt = page.get_by_text("t = ", exact=False).first.inner_text()
    try:
        return float(txt.split("t = ")[1].split()[0])
    except (IndexError, ValueError):
        return None


def test_live_page_draws_plays_and_scrubs(log, page):
    from gtsjax.logging.replay import start_server

    server, rep = start_server(log, port=0, verbose=False)
    try:
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        page.wait_for_selector(VISIBLE_CANVAS, timeout=120_000)
        page.get_by_role("button", name="Play").wait_for(timeout=60_000)
        assert _poll(lambda: _time_shown(page) == 0.0)

        # The canvas draws the track: hiding it (the "Track" checkbox) changes many pixels. Each
        # side is a steady, non-blank frame: a canvas resized by viser's adaptive resolution reads
        # blank until its next frame, which would count as "changed" on its own.
        def settled():
            a = _pixels(page)
            time.sleep(0.5)
            b = _pixels(page)
            if a is None or b is None:
                return None
            return [a] if np.abs(a - b).sum(-1).max() < 30 and (a.std() > 1.0) else None

        steady = _poll(settled)
        assert steady, "the 3D canvas never drew a steady scene"
        with_track = steady[0]
        page.get_by_role("checkbox", name="Track", exact=True).uncheck()
        hidden = _poll(lambda: (f := settled()) and _n_differing(f[0], with_track) > 400 and f)
        assert hidden, "hiding the track did not change the canvas"
        page.get_by_role("checkbox", name="Track", exact=True).check()
        back = _poll(lambda: (f := settled()) and _n_differing(f[0], hidden[0]) > 400 and f)
        assert back, "showing the track again did not change the canvas back"

        # Play: the time shown advances; pause stops it.
        page.get_by_role("button", name="Play").click()
        assert _poll(lambda: (_time_shown(page) or 0.0) >= 0.5), "play did not advance the time"
        page.get_by_role("button", name="Pause").click()
        # The player stops, then the page shows the step it stopped at and stays there. Not "the
        # shown time held still for a second": on a loaded CI machine the page's updates stalled
        # for over a second and then showed the last steps played (3.4 s, then 3.5 s).
        assert _poll(lambda: not rep.playing, timeout=30.0), "pause did not stop the player"
        # stopped by the pause, not by reaching the last step (which stops it too)
        assert rep.k < rep.ep.n_steps - 1, "the replay reached its end before the pause"
        t_paused = float(f"{float(rep.ep.t[rep.k]):.1f}")  # as the panel writes it
        assert _poll(lambda: _time_shown(page) == t_paused, timeout=30.0), \
            f"the page did not show the paused time {t_paused} (shows {_time_shown(page)})"
        time.sleep(1.0)
        assert _time_shown(page) == t_paused, "the time moved after the pause"

        # The time slider: the End key moves it to the last step, the time follows.
        slider = page.get_by_role("slider").first
        slider.focus()
        slider.press("End")
        t_end = round(float(log.episodes[0].t[-1]), 1)
        assert _poll(lambda: _time_shown(page) == t_end), f"slider did not move the time to {t_end}"
        slider.press("Home")
        assert _poll(lambda: _time_shown(page) == 0.0)
        for _ in range(5):
            slider.press("ArrowRight")
        assert _poll(lambda: _time_shown(page) == 0.5)
    finally:
        rep.close()
        server.stop()


def test_exported_html_plays_without_a_server(log, page, tmp_path):
    from gtsjax.logging.replay import export_html

    out = tmp_path / "replay.html"
    size = export_html(log, out, stride=4)
    assert size > 100_000 and out.stat().st_size == size
    msgs = []
    page.on("console", lambda m: msgs.append(m.text))
    page.goto(out.as_uri())
    page.wait_for_selector(VISIBLE_CANVAS, timeout=120_000)
    assert _poll(lambda: any("Embedded data loaded" in m for m in msgs)), msgs
    blank = np.full((SCENE_CLIP["height"], SCENE_CLIP["width"], 3), 255, np.int16)
    assert _poll(lambda: _n_differing(_pixels(page), blank) > 400), "the exported page never drew the scene"
    # Its own player: the time box in the bottom bar advances.
    box = page.locator("input:visible").first

    def t_now():
        from playwright.sync_api import TimeoutError as PlaywrightTimeout

        try:  # the bar's input may be re-rendered (gone for a moment) while the page is busy
            return float(box.input_value(timeout=10_000))
        except (ValueError, PlaywrightTimeout):
            return math.nan

    t0 = _poll(lambda: math.isfinite(t := t_now()) and (t,))  # a tuple: 0.0 is a reading too
    assert t0, "the exported page shows no playback time"
    t0 = t0[0]
    # Changed, not only advanced: on a slow machine the player may have reached the end and looped.
    assert _poll(lambda: abs(t_now() - t0) >= 0.5), "the exported replay does not play"
