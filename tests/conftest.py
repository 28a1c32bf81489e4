import os

import numpy as np
import pytest

# Persistent XLA cache: subprocess tests (resume in a new process) and repeated runs reuse
# compiled programs instead of compiling again.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "gtsjax", "jax-tests"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")


@pytest.fixture(scope="session")
def stadium():
    """A 2-straight stadium track: straights of 600 m along x, semicircles of radius 100 m,
    10 m wide (5 m each side). The middle of the bottom straight (x = 0, y = -100) is exactly
    straight, which lidar and wall tests use."""
    from gtsjax.track import make_track

    pts = []
    for x in np.arange(-300.0, 300.0, 4.0):
        pts.append((x, -100.0))
    for a in np.arange(-np.pi / 2, np.pi / 2, 4.0 / 100.0):
        pts.append((300.0 + 100 * np.cos(a), 100 * np.sin(a)))
    for x in np.arange(300.0, -300.0, -4.0):
        pts.append((x, 100.0))
    for a in np.arange(np.pi / 2, 3 * np.pi / 2, 4.0 / 100.0):
        pts.append((-300.0 + 100 * np.cos(a), 100 * np.sin(a)))
    pts = np.array(pts)
    n = len(pts)
    return make_track(pts, np.full(n, 5.0), np.full(n, 5.0), name="stadium")


@pytest.fixture(scope="session")
def expressway():
    from gtsjax.track import get_track

    return get_track("expressway")


def figure_eight_xy(n=600) -> np.ndarray:
    """(n, 2) a lemniscate of Gerono, 600 m wide: one clean crossover at the origin. The phase
    offset keeps the crossing off the sample points (a crossing exactly at a vertex is not a
    proper one)."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False) + 0.0123
    return np.stack([300.0 * np.sin(t), 150.0 * np.sin(2.0 * t)], axis=1)


@pytest.fixture(scope="session")
def figure_eight():
    """The figure-eight as a track, 8 m wide (4 m each side), 2 m spacing."""
    from gtsjax.track import make_track

    xy = figure_eight_xy()
    w = np.full(len(xy), 4.0)
    return make_track(xy, w, w, spacing=2.0, name="eight", allow_crossing=True)
