"""Track geometry, the built-in expressway, procedural tracks and the CSV loader."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gtsjax.track import (
    TRACK_NAMES,
    Track,
    TrackError,
    corner_table,
    count_corners,
    expressway,
    get_track,
    load_csv,
    make_track,
    polyline_self_intersects,
    procedural,
    project,
    project_global,
    save_csv,
    wrap_progress,
)
from gtsjax.track.io import segment_crossings
from conftest import figure_eight_xy  # noqa: E402  (tests/ is on sys.path under pytest)


def _shared_tracks() -> Path | None:
    env = os.environ.get("GTSJAX_SHARED_TRACKS")
    for cand in ([Path(env)] if env else []) + [Path(__file__).parents[2] / "shared" / "tracks"]:
        if cand.is_dir():
            return cand
    return None


SHARED = _shared_tracks()
REAL_LENGTHS_KM = {"Spa": 7.0, "Monza": 5.8, "Suzuka": 5.8, "BrandsHatch": 3.9, "Norisring": 2.3}


def _circle(radius=100.0, n=400, width=6.0, spacing=2.0) -> Track:
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    xy = radius * np.stack([np.cos(a), np.sin(a)], axis=1)  # counter-clockwise, starts at angle 0
    w = np.full(n, width)
    return make_track(xy, w, w, spacing=spacing, name="circle")


_figure_eight = figure_eight_xy


def _write_csv(path: Path, xy, w_right, w_left, header="# x_m,y_m,w_tr_right_m,w_tr_left_m"):
    rows = [header] + [f"{x:.6f},{y:.6f},{wr:.4f},{wl:.4f}" for (x, y), wr, wl in
                       zip(np.asarray(xy), np.broadcast_to(w_right, len(xy)),
                           np.broadcast_to(w_left, len(xy)))]
    path.write_text("\n".join(rows) + "\n")
    return path


# --- geometry: projection, progress --------------------------------------------------------------

def test_projection_on_circle_matches_analytic_s_and_d():
    R, spacing = 100.0, 2.0
    track = _circle(R, spacing=spacing)
    L = float(track.length)
    assert L == pytest.approx(2 * np.pi * R, rel=1e-5)
    rng = np.random.default_rng(0)
    phi = rng.uniform(0.0, 2.0 * np.pi, 200)
    d_true = rng.uniform(-5.0, 5.0, 200)
    # Driving counter-clockwise, the left normal points at the centre: d > 0 means r < R.
    r = R - d_true
    world = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
    pos = jnp.asarray(world - np.asarray(track.origin), dtype=jnp.float32)
    s, d, idx = project_global(track, pos)
    s_true = phi / (2.0 * np.pi) * L
    tol = spacing**2 / R  # chord vs arc error is O(ds^2 / R)
    err_s = np.abs(np.asarray(wrap_progress(np.asarray(s) - s_true, L)))
    # Off the centre line the foot point is found on the chord, not along the radius, which adds
    # up to |d| * (ds / 2R) to s (first order in the offset, still small).
    assert np.all(err_s < tol + np.abs(d_true) * spacing / (2.0 * R))
    assert np.max(err_s[np.abs(d_true) < 0.5]) < tol / 4.0
    assert np.max(np.abs(np.asarray(d) - d_true)) < tol
    # The windowed search started from the global answer agrees with it.
    s2, d2, _ = project(track, pos, idx)
    np.testing.assert_allclose(np.asarray(s2), np.asarray(s), atol=1e-3)
    np.testing.assert_allclose(np.asarray(d2), np.asarray(d), atol=1e-3)


def test_projection_near_idx_equals_the_windowed_search_within_half_a_spacing():
    """`project_frame_near` (no search) gives the windowed search's bits for a car within half a
    spacing of its last nearest point, and returns its foot's nearer segment end."""
    from gtsjax.track.geometry import project_frame, project_frame_near

    track = get_track("expressway")
    n, ds = track.xy.shape[0], float(track.ds)
    rng = np.random.default_rng(3)
    idx = jnp.asarray(rng.integers(0, n, 4000), jnp.int32)
    along = rng.uniform(-0.45, 0.45, 4000) * ds
    lateral = rng.uniform(-8.0, 8.0, 4000)
    pos = (track.xy[idx] + jnp.asarray(along, jnp.float32)[:, None] * track.tangent[idx]
           + jnp.asarray(lateral, jnp.float32)[:, None] * track.normal[idx])
    ref = jax.jit(lambda p, i: project_frame(track, p, i, window=2))(pos, idx)
    got = jax.jit(lambda p, i: project_frame_near(track, p, i))(pos, idx)
    for name, a, b in zip(["s", "d", "normal", "w_left", "w_right"], ref[:2] + ref[3:], got[:2] + got[3:]):
        np.testing.assert_array_equal(np.asarray(b), np.asarray(a), err_msg=name)
    # The returned index is the foot's nearer end: within half a spacing of s (mod L).
    gap = np.asarray(wrap_progress(np.asarray(track.s)[np.asarray(got[2])] - np.asarray(got[0]), track.length))
    assert np.all(np.abs(gap) <= 0.5 * ds + 1e-3)
    # Past the middle of the segment ahead (behind) the index moves on to its far end, also
    # across the start/finish point (indices 0 and n - 1 explicitly).
    idx = jnp.concatenate([idx, jnp.array([0, 0, n - 1, n - 1], jnp.int32)])
    frac = jnp.asarray(np.concatenate([rng.uniform(0.55, 0.95, 4000), [0.7, -0.7, 0.7, -0.7]]), jnp.float32)
    frac = frac * jnp.asarray(np.concatenate([np.where(rng.random(4000) < 0.5, 1.0, -1.0), np.ones(4)]),
                              jnp.float32)
    moved = track.xy[idx] + (frac * ds)[:, None] * track.tangent[idx]
    _, _, idx_moved, *_ = project_frame_near(track, moved, idx)
    np.testing.assert_array_equal(np.asarray(idx_moved), (np.asarray(idx) + np.sign(np.asarray(frac)).astype(int)) % n)
    # Beyond idx +- 1 the foot is clamped to the end point (here 1.6 spacings ahead: s is short).
    far = track.xy[idx[:50]] + 1.6 * ds * track.tangent[idx[:50]]
    s_far, *_ = project_frame_near(track, far, idx[:50])
    short = np.asarray(wrap_progress(np.asarray(track.s)[(np.asarray(idx[:50]) + 1) % n] - np.asarray(s_far), track.length))
    np.testing.assert_allclose(short, 0.0, atol=1e-3)


def test_the_substeps_search_only_where_a_car_can_outrun_one_point_spacing():
    from gtsjax.env import Env
    from gtsjax.env.world import wall_window_for

    import dataclasses

    ten = Env.for_track(get_track("expressway"), substeps=10)
    assert ten.wall_search == 0  # 2 m spacing: 1.2 m per substep at v_max
    assert [wall_window_for(ds, sub) for ds, sub in ((2.0, 10), (2.0, 5), (1.0, 10), (0.5, 10))] == [0, 3, 3, 4]
    assert Env.for_track(get_track("expressway"), substeps=5).wall_search == 3
    assert (Env(substeps=10).wall_search, Env(substeps=5).wall_search) == (0, 3)  # no track: 2 m
    # derived again when a copy changes the substeps (a stale 0 would let 20 ms substeps outrun it)
    assert dataclasses.replace(ten, substeps=5).wall_search == 3
    assert dataclasses.replace(ten, wall_window=2, substeps=5).wall_search == 2  # set: kept
    # a 1 m track keeps a search even at 10 substeps
    assert dataclasses.replace(ten, point_spacing=1.0).wall_search == 3


def test_wall_contact_rollout_is_bitwise_the_same_with_the_windowed_search():
    """Random driving (a fifth of the ego steps in wall contact), 10 substeps: the substeps'
    search-free projection (`Env.wall_search` 0) changes no bit of a 150-step rollout of 64
    groups against the windowed search (`wall_window` 3, the path finer tracks or fewer
    substeps, e.g. the default 5, take)."""
    import dataclasses

    from gtsjax.env import Env
    from gtsjax.opponents import scripted_driver

    track = get_track("expressway")

    def rollout(env):
        params = env.default_params(track, scenario="stage2")

        def body(st, key):
            k_a, k_s = jax.random.split(key)
            act = jax.random.uniform(k_a, (64, 2), minval=-1.0, maxval=1.0) * jnp.array([0.5, 1.0])
            st, obs, rew, *_, info = env.step(k_s, st, act, params)
            return st, (obs, rew, info["rho_w"])

        st, _ = env.reset(jax.random.key(0), params)
        return jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.key(1), 150)))(st)

    env = Env.for_track(track, n_sims=1, n_egos=64, n_opponents=1, driver=scripted_driver, substeps=10)
    assert env.wall_search == 0
    near = rollout(env)
    search = rollout(dataclasses.replace(env, wall_window=3))
    assert float(jnp.mean(near[1][2])) > 0.2  # the rollout does test wall contact (22 % of steps)
    for a, b in zip(jax.tree.leaves(near), jax.tree.leaves(search)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _check_crossover_branches(track: Track):
    xy = np.asarray(track.xy)
    crossings = segment_crossings(xy)
    assert len(crossings) == 1
    i, j, p = crossings[0]
    n_i = np.asarray(track.normal[i])
    for base, offset in ((i, 0.0), (j, 0.0), (i, 3.0), (j, -2.0)):
        n_b = np.asarray(track.normal[base])
        q = jnp.asarray(p + offset * n_b, dtype=jnp.float32)
        s, d, idx = project(track, q, jnp.int32(base))
        # The windowed search stays on the branch it came from, even though the other branch
        # passes through the same point.
        gap = float(wrap_progress(s - track.s[base], track.length))
        assert abs(gap) < 3.0 * float(track.ds), (base, gap)
        assert float(d) == pytest.approx(offset, abs=0.1)
        assert abs(int(idx) - base) <= 2
        if offset != 0.0:
            # Here the other branch is nearer (|n_i . n_j| < 1), so a global search jumps to it.
            other = j if base == i else i
            s_g, _, _ = project_global(track, q)
            assert abs(float(wrap_progress(s_g - track.s[other], track.length))) < 10.0
    # The two branches really are different parts of the lap.
    assert abs(float(wrap_progress(track.s[i] - track.s[j], track.length))) > 100.0
    assert abs(np.dot(n_i, np.asarray(track.normal[j]))) < 0.99


def test_project_keeps_branch_at_synthetic_figure_eight_crossover(figure_eight):
    _check_crossover_branches(figure_eight)


@pytest.mark.skipif(SHARED is None, reason="shared/tracks not available")
def test_project_keeps_branch_at_suzuka_crossover():
    _check_crossover_branches(load_csv(SHARED / "Suzuka.csv"))


def test_wrap_progress_across_start_finish_adds_one_lap_never_jumps_back():
    track = _circle(100.0)
    L = float(track.length)
    assert float(wrap_progress(jnp.float32(0.5 - (L - 0.5)), L)) == pytest.approx(1.0, abs=1e-3)
    assert float(wrap_progress(jnp.float32((L - 0.5) - 0.5), L)) == pytest.approx(-1.0, abs=1e-3)
    # Drive 1.25 laps in 1 m steps along the centre line, 1 m left of it, tracking the index.
    steps = np.arange(0.0, 1.25 * L, 1.0) + 3.0
    phi = steps / L * 2.0 * np.pi
    world = (100.0 - 1.0) * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    pos = jnp.asarray(world - np.asarray(track.origin), dtype=jnp.float32)
    s0, _, idx0 = project_global(track, pos[0])

    def step(carry, p):  # the way an env would: windowed projection from the last index
        s_prev, idx = carry
        s, _, idx = project(track, p, idx)
        return (s, idx), wrap_progress(s - s_prev, track.length)

    _, deltas = jax.lax.scan(step, (s0, idx0), pos[1:])
    deltas = np.asarray(deltas, dtype=np.float64)
    total = deltas.sum()
    assert deltas.min() > 0.9 and deltas.max() < 1.1  # ~1 m per step, never backwards
    assert total == pytest.approx(steps[-1] - steps[0], abs=0.05)
    assert total > L  # the lap really was crossed


# --- expressway ----------------------------------------------------------------------------------

def test_expressway_length_corners_radius_width():
    t = expressway()
    assert float(t.length) == pytest.approx(4405.0, abs=30.0)
    table = corner_table()
    assert len(table) == 13
    assert sum(a for a, _ in table) == pytest.approx(360.0)
    assert min(r for _, r in table) >= 45.0
    assert count_corners(t) == 13  # the built curve, not just the table, has 13 corners
    r_min = 1.0 / float(jnp.max(jnp.abs(t.kappa)))
    assert r_min >= 45.0
    width = np.asarray(t.w_left + t.w_right)
    assert width.min() >= 10.0 - 1e-3 and width.max() <= 12.0 + 1e-3
    assert t.n_points == round(float(t.length) / 2.0)


def test_expressway_is_deterministic_and_closed():
    a = expressway.__wrapped__(2.0)  # bypass the cache: really build twice
    b = expressway.__wrapped__(2.0)
    for f in ("xy", "s", "kappa", "w_left", "w_right", "left", "right", "origin"):
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
    xy = np.asarray(a.xy)
    gap = np.linalg.norm(xy[0] - xy[-1])
    assert gap == pytest.approx(float(a.ds), rel=0.05)  # the loop closes with one ordinary step


def test_expressway_boundaries_do_not_self_intersect():
    t = expressway()
    assert not polyline_self_intersects(np.asarray(t.left))
    assert not polyline_self_intersects(np.asarray(t.right))
    assert not polyline_self_intersects(np.asarray(t.xy))
    # No local fold either: the inner wall stays on its side of every corner.
    k = np.asarray(t.kappa)
    assert np.all(1.0 - k * np.asarray(t.w_left) > 0.5)
    assert np.all(1.0 + k * np.asarray(t.w_right) > 0.5)


# --- procedural ----------------------------------------------------------------------------------

def test_procedural_same_seed_identical_different_seeds_differ():
    a, b, c = procedural(7), procedural(7), procedural(8)
    np.testing.assert_array_equal(np.asarray(a.xy), np.asarray(b.xy))
    np.testing.assert_array_equal(np.asarray(a.kappa), np.asarray(b.kappa))
    assert a.name == "procedural:7"
    assert a.n_points != c.n_points or not np.allclose(np.asarray(a.xy), np.asarray(c.xy))
    assert abs(float(a.length) - float(c.length)) > 1.0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_procedural_tracks_respect_min_radius_and_do_not_self_intersect(seed):
    t = procedural(seed, min_radius=50.0, width=12.0)
    assert 1.0 / float(jnp.max(jnp.abs(t.kappa))) >= 50.0
    assert not polyline_self_intersects(np.asarray(t.left))
    assert not polyline_self_intersects(np.asarray(t.right))
    np.testing.assert_allclose(np.asarray(t.w_left + t.w_right), 12.0, atol=1e-4)
    assert 0.6 * 2 * np.pi * 300 < float(t.length) < 1.4 * 2 * np.pi * 300


def test_procedural_rejects_too_tight_and_gives_up_with_trackerror():
    with pytest.raises(TrackError, match=r"procedural:3.*5 tries.*min_radius"):
        procedural(3, min_radius=5000.0, max_tries=5)
    # A track wider than twice its tightest radius would fold its inner wall: rejected too.
    with pytest.raises(TrackError, match=r"5 x radius below max\(min_radius, width/2\)"):
        procedural(3, width=450.0, min_radius=1.0, max_tries=5)


# --- CSV loading ---------------------------------------------------------------------------------

@pytest.mark.skipif(SHARED is None, reason="shared/tracks not available")
@pytest.mark.parametrize("name", sorted(REAL_LENGTHS_KM))
def test_real_tracks_load_with_expected_length(name):
    t = load_csv(SHARED / f"{name}.csv")
    assert t.name == name
    assert float(t.length) / 1000.0 == pytest.approx(REAL_LENGTHS_KM[name], rel=0.05)
    assert float(t.ds) == pytest.approx(2.0, rel=0.01)
    assert np.all(np.isfinite(np.asarray(t.xy)))


def test_figure_eight_csv_loads_but_double_crossing_is_rejected(tmp_path):
    xy = _figure_eight()
    t = load_csv(_write_csv(tmp_path / "eight.csv", xy, 4.0, 4.0))
    assert float(t.length) > 1000.0
    tt = np.linspace(0.0, 2.0 * np.pi, 600, endpoint=False) + 0.0123
    liss = np.stack([300.0 * np.sin(3 * tt), 300.0 * np.sin(2 * tt)], axis=1)  # crosses 7 times
    path = _write_csv(tmp_path / "knot.csv", liss, 4.0, 4.0)
    with pytest.raises(TrackError, match="crosses itself 7 times") as e:
        load_csv(path)
    assert str(path) in str(e.value)


def test_csv_header_variants_and_round_trip(tmp_path):
    track = _circle(80.0)
    path = tmp_path / "sub" / "circle.csv"
    save_csv(track, path)
    assert path.read_text().startswith("# x_m,y_m,w_tr_right_m,w_tr_left_m\n")
    back = load_csv(path)
    assert float(back.length) == pytest.approx(float(track.length), rel=1e-4)
    assert not list(path.parent.glob("*.tmp"))  # the temp file was renamed away
    lines = path.read_text().splitlines()
    # No '#', no header at all, and reordered columns with extras all read the same track.
    (tmp_path / "nohash.csv").write_text("\n".join([lines[0].lstrip("# ")] + lines[1:]))
    (tmp_path / "noheader.csv").write_text("\n".join(lines[1:]))
    rows = [ln.split(",") for ln in lines[1:]]
    (tmp_path / "reorder.csv").write_text("\n".join(
        ["w_tr_left_m,x_m,extra,y_m,w_tr_right_m"]
        + [f"{wl},{x},0,{y},{wr}" for x, y, wr, wl in rows]))
    for name in ("nohash.csv", "noheader.csv", "reorder.csv"):
        t = load_csv(tmp_path / name)
        assert float(t.length) == pytest.approx(float(back.length), rel=1e-6), name
        np.testing.assert_allclose(np.asarray(t.w_left), np.asarray(back.w_left), atol=1e-4)


def _good_rows(n=40):
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return [f"{100 * np.cos(x):.4f},{100 * np.sin(x):.4f},5.0,5.0" for x in a]


def _rounded_square(h=100.0, r=3.0, n=20):
    """A square loop with 3 m corner radii: at 10 m each side the inner walls cross."""
    pts = []
    centres = [(h - r, -(h - r)), (h - r, h - r), (-(h - r), h - r), (-(h - r), -(h - r))]
    for k, (cx, cy) in enumerate(centres):
        a0 = -np.pi / 2 + k * np.pi / 2
        arc = np.linspace(a0, a0 + np.pi / 2, n)
        pts += [(cx + r * np.cos(a), cy + r * np.sin(a)) for a in arc]
        nx, ny = centres[(k + 1) % 4]
        a1 = a0 + np.pi / 2
        p0 = np.array((cx + r * np.cos(a1), cy + r * np.sin(a1)))
        p1 = np.array((nx + r * np.cos(a1), ny + r * np.sin(a1)))
        pts += [tuple(p0 + f * (p1 - p0)) for f in np.linspace(0, 1, 20)[1:-1]]
    return np.array(pts)


HEADER = "# x_m,y_m,w_tr_right_m,w_tr_left_m"
BAD_FILES = {
    "missing_column": ("# x_m,y_m,w_tr_right_m\n" + "\n".join(r.rsplit(",", 1)[0]
                                                             for r in _good_rows()),
                       "missing column.*w_tr_left_m"),
    "non_numeric": (HEADER + "\n" + "\n".join(_good_rows()[:4] + ["1.0,abc,5,5"]
                                              + _good_rows()[5:]),
                    r"line 6, column y_m: value 'abc' is not a number"),
    "nan": (HEADER + "\n" + "\n".join(_good_rows()[:9] + ["1.0,2.0,nan,5"] + _good_rows()[10:]),
            r"line 11, column w_tr_right_m.*NaN/inf"),
    "inf": (HEADER + "\n" + "\n".join(_good_rows()[:2] + ["inf,2.0,5,5"] + _good_rows()[3:]),
            r"line 4, column x_m.*NaN/inf"),
    "too_few": (HEADER + "\n" + "\n".join(_good_rows()[:5]), r"too few points: 5"),
    "zero_width": (HEADER + "\n" + "\n".join(_good_rows()[:7] + ["100,0,5,0"] + _good_rows()[8:]),
                   r"line 9, column w_tr_left_m: width 0 m must be > 0"),
    "negative_width": (HEADER + "\n" + "\n".join(_good_rows()[:3] + ["0,100,-1,5"]
                                                 + _good_rows()[4:]),
                       r"line 5, column w_tr_right_m: width -1 m"),
    "short_row": (HEADER + "\n" + "\n".join(_good_rows()[:3] + ["1.0,2.0"] + _good_rows()[4:]),
                  r"line 5: 2 value"),
    "empty": ("", "file is empty"),
    "self_intersecting": (HEADER + "\n" + "\n".join(f"{x:.4f},{y:.4f},10,10"
                                                    for x, y in _rounded_square()),
                          "boundary intersects itself"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_malformed_csv_raises_one_trackerror_naming_the_file(tmp_path, case):
    text, pattern = BAD_FILES[case]
    path = tmp_path / f"bad_{case}.csv"
    path.write_text(text)
    with pytest.raises(TrackError, match=pattern) as e:
        load_csv(path)
    assert str(path) in str(e.value)


def test_missing_unreadable_or_binary_file_raises_trackerror(tmp_path):
    cases = {tmp_path / "nope.csv": "file not found", tmp_path: "is a directory"}
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\xff\xfe\x00\x81garbage")
    cases[binary] = "not a text file"
    for path, pattern in cases.items():
        with pytest.raises(TrackError, match=pattern) as e:
            load_csv(path)
        assert str(path) in str(e.value)


def test_valid_file_loads_and_names_track_after_file(tmp_path):
    path = tmp_path / "ring.csv"
    path.write_text(HEADER + "\n" + "\n".join(_good_rows()) + "\n")
    t = load_csv(path)
    assert t.name == "ring"
    assert float(t.length) == pytest.approx(2 * np.pi * 100, rel=1e-3)
    assert load_csv(path, name="other", spacing=5.0).name == "other"


# --- get_track -----------------------------------------------------------------------------------

def test_get_track_resolves_names_seeds_and_paths(tmp_path):
    assert TRACK_NAMES == ("expressway", "procedural")
    assert get_track("expressway").name == "expressway"
    t = get_track("procedural:5")
    np.testing.assert_array_equal(np.asarray(t.xy), np.asarray(procedural(5).xy))
    path = tmp_path / "ring.csv"
    path.write_text(HEADER + "\n" + "\n".join(_good_rows()) + "\n")
    assert get_track(str(path), spacing=4.0).name == "ring"
    with pytest.raises(TrackError, match="unknown track"):
        get_track("nurburgring")
    with pytest.raises(TrackError, match="integer"):
        get_track("procedural:x")
    with pytest.raises(TrackError, match="file not found"):
        get_track(str(tmp_path / "missing.csv"))
