"""The replay page's track lines (gtsjax.logging.replay): simplified for the browser, within LINE_TOL."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gtsjax.logging.replay import LINE_TOL, _closed_segments, _simplify_closed


def _distance_to_closed(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(N,) distance of each point to the closed polyline poly (M, 2)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.einsum("nmk,mk->nm", points[:, None] - a[None], ab) / np.maximum((ab * ab).sum(-1), 1e-300)
    q = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.sqrt(((points[:, None] - q) ** 2).sum(-1)).min(1)


def _check(poly, tol):
    q = _simplify_closed(poly, tol)
    # a subset of the vertices, in the loop's order, starting at the same one
    idx = [int(np.flatnonzero((poly == v).all(1))[0]) for v in q]
    assert idx[0] == 0 and idx == sorted(idx) and len(set(idx)) == len(idx)
    assert _distance_to_closed(poly, q).max() <= tol + 1e-9
    return q


@settings(max_examples=60, deadline=None)
@given(n=st.integers(4, 400), radius=st.floats(5.0, 2000.0), noise=st.floats(0.0, 0.5),
       tol=st.sampled_from([0.005, 0.02, 0.1]), seed=st.integers(0, 2**31 - 1))
def test_simplified_loop_keeps_every_sample_within_the_tolerance(n, radius, noise, tol, seed):
    rng = np.random.default_rng(seed)
    th = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = radius + noise * rng.standard_normal(n)
    _check(np.c_[r * np.cos(th), r * np.sin(th)], tol)


def test_expressway_lines_lose_most_segments_and_stay_within_2_cm():
    from gtsjax.track import get_track

    t = get_track("expressway")
    for poly in (np.asarray(t.left, np.float64), np.asarray(t.right, np.float64), np.asarray(t.xy, np.float64)):
        q = _check(poly, LINE_TOL)
        assert len(q) < 600  # of 2,203 samples (463-478 kept)
    seg = _closed_segments(np.asarray(t.left), 0.05)
    assert seg.dtype == np.float32 and seg.shape[1:] == (2, 3) and np.all(seg[:, :, 2] == np.float32(0.05))
    np.testing.assert_array_equal(seg[1:, 0], seg[:-1, 1])  # consecutive segments join
    np.testing.assert_array_equal(seg[0, 0], seg[-1, 1])  # and close the loop


def test_a_point_that_doubles_back_along_the_chord_is_kept():
    # (-10, 0) lies on the line of the chord from (100, 0) back to (0, 0), 10 m beyond its end
    loop = np.array([[0.0, 0.0], [50.0, 0.0], [100.0, 0.0], [-10.0, 0.0]])
    q = _simplify_closed(loop, 0.02)
    assert q.tolist() == [[0.0, 0.0], [100.0, 0.0], [-10.0, 0.0]]
    assert _distance_to_closed(loop, q).max() <= 0.02


def test_degenerate_loops_repeated_points_and_few_points():
    for few in (np.zeros((1, 2)), np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])):
        np.testing.assert_array_equal(_simplify_closed(few), few)  # nothing to drop
    same = np.ones((6, 2))
    q = _simplify_closed(same)
    assert len(q) >= 1 and np.all(q == 1.0)
    # every corner of a square sampled with repeats survives; the repeats and edge midpoints go
    sq = np.array([[0, 0], [0, 0], [1, 0], [2, 0], [2, 0], [2, 1], [2, 2], [1, 2], [0, 2], [0, 1]], float)
    q = _simplify_closed(sq, 0.01)
    assert {tuple(v) for v in q.tolist()} == {(0, 0), (2, 0), (2, 2), (0, 2)}
    assert _distance_to_closed(sq, q).max() <= 0.01
