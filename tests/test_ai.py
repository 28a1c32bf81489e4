"""The built-in AI: racing line, the car's limits, the QSS speed profile and the driver itself."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from gtsjax.opponents import (ai_driver_params, check_profile, drive_laps, qss_profile,
                              racing_line, speed_profile, vehicle_limits)
from gtsjax.opponents.raceline import discrete_curvature
from gtsjax.track import get_track, make_track
from gtsjax.vehicle import audi_tt_cup


@pytest.fixture(scope="module")
def small_track():
    return get_track("procedural:3")


@pytest.fixture(scope="module")
def limits():
    return vehicle_limits()


def _circle(radius=120.0, width=6.0, n=500):
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    xy = radius * np.stack([np.cos(a), np.sin(a)], axis=1)
    return make_track(xy, np.full(n, width), np.full(n, width), name="circle")


def test_racing_line_stays_inside_the_track(small_track):
    width, margin = 1.8, 1.0
    line = racing_line(small_track, car_width=width, margin=margin, use_cache=False)
    b = 0.5 * width + margin
    wl = np.asarray(small_track.w_left, np.float64)
    wr = np.asarray(small_track.w_right, np.float64)
    assert np.all(line.offset <= wl - b + 1e-6)
    assert np.all(line.offset >= -(wr - b) - 1e-6)
    # The points themselves are inside the walls by at least b (distance along the normal).
    d = np.sum((line.xy - np.asarray(small_track.xy)) * np.asarray(small_track.normal), axis=1)
    assert np.all(wl - d >= b - 1e-4) and np.all(wr + d >= b - 1e-4)
    # It really is a lower-curvature line than the centre line, and deterministic.
    ksq_line = np.sum(discrete_curvature(line.xy) ** 2)
    ksq_centre = np.sum(discrete_curvature(np.asarray(small_track.xy, np.float64)) ** 2)
    assert ksq_line < 0.9 * ksq_centre
    again = racing_line(small_track, car_width=width, margin=margin, use_cache=False)
    np.testing.assert_array_equal(line.offset, again.offset)


def test_racing_line_cache_round_trip(small_track, tmp_path, monkeypatch):
    import gtsjax.opponents.raceline as rl

    monkeypatch.setenv("GTSJAX_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(rl, "_MEMORY", {})
    first = racing_line(small_track)
    files = list(tmp_path.glob("raceline-*.npz"))
    assert len(files) == 1
    monkeypatch.setattr(rl, "_MEMORY", {})
    second = racing_line(small_track)  # from the .npz file
    np.testing.assert_array_equal(first.offset, second.offset)


def test_limits_come_from_the_model(limits):
    assert np.all(limits.a_lat > 0) and np.all(limits.a_brk > 0)
    assert 60.0 < limits.v_top < 80.0  # the model's top speed (~250 km/h), where a_fwd = 0
    # Downforce: more lateral grip at speed; less friction -> less grip (nothing typed in).
    assert limits.at("a_lat", 70.0) > limits.at("a_lat", 30.0)
    low_mu = vehicle_limits(audi_tt_cup().replace(mu=np.float32(1.2)))
    assert np.all(low_mu.a_lat[10:] < limits.a_lat[10:])
    assert low_mu.at("a_brk", 30.0) < limits.at("a_brk", 30.0)


def test_speed_profile_never_exceeds_its_limits(small_track, limits):
    line = racing_line(small_track, use_cache=False)
    prof = speed_profile(line.kappa, line.ds, limits)
    worst = check_profile(prof, limits)
    assert all(v <= 0.0 for v in worst.values()), worst
    # A rough curvature signal (noise on top of corners) as well.
    rng = np.random.default_rng(0)
    kappa = 0.01 * np.sin(np.linspace(0, 12 * np.pi, 1500)) + 0.002 * rng.standard_normal(1500)
    prof2 = speed_profile(kappa, np.full(1500, 2.0), limits)
    worst2 = check_profile(prof2, limits)
    assert all(v <= 0.0 for v in worst2.values()), worst2
    assert np.all(prof2.v <= prof2.v_lat + 1e-9)


def test_qss_lap_on_a_circle_is_the_analytic_value(limits):
    radius = 120.0
    n = 1000
    ds = 2 * math.pi * radius / n
    prof = speed_profile(np.full(n, 1.0 / radius), np.full(n, ds), limits)
    # Self-consistent cornering speed with downforce: v = sqrt(a_lat(v) R), by fixed point.
    v = 10.0
    for _ in range(200):
        v = math.sqrt(float(limits.at("a_lat", v)) * radius)
    assert prof.lap_time == pytest.approx(2 * math.pi * radius / v, rel=1e-6)
    # The whole pipeline on a circular track: the line hugs the outside wall (largest radius).
    track = _circle(radius)
    line, _, prof_t = qss_profile(track)
    r_line = float(np.mean(np.linalg.norm(line.xy, axis=1)))
    v = 10.0
    for _ in range(200):
        v = math.sqrt(float(limits.at("a_lat", v)) * r_line)
    assert prof_t.lap_time == pytest.approx(2 * math.pi * r_line / v, rel=2e-3)


def test_ai_laps_a_procedural_track_without_contact(small_track):
    dp = ai_driver_params(small_track)
    res = drive_laps(small_track, dp, laps=1)
    car = res["cars"][0]
    assert car["laps_completed"] == 1
    assert car["wall_contact_s"] == 0.0
    assert not car["spin"]
    _, _, prof = qss_profile(small_track)
    assert prof.lap_time < car["lap_times_s"][0] < 1.2 * prof.lap_time


def test_two_ai_cars_do_not_collide(small_track):
    dp = ai_driver_params(small_track)
    # Equal pace, 40 m apart: both lap, neither touches the other or a wall.
    res = drive_laps(small_track, dp, laps=1, n_cars=2, gap=40.0, max_time=60.0)
    for car in res["cars"]:
        assert car["car_contact_s"] == 0.0
        assert car["wall_contact_s"] == 0.0
        assert car["laps_completed"] == 1
    # A slower car ahead: the one behind brakes for it instead of running into its back.
    res = drive_laps(small_track, dp, laps=1, n_cars=2, gap=40.0, paces=[1.0, 0.8], max_time=60.0)
    assert all(car["car_contact_s"] == 0.0 for car in res["cars"])


def test_lap_command_rejects_a_bad_track_file(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("x_m,y_m\n1,2\n")
    proc = subprocess.run([sys.executable, "-m", "gtsjax.cli", "lap", "--track-file", str(bad),
                           "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0]


def test_lap_command_drives_the_substeps_asked_for(capsys):
    from gtsjax.cli import main

    assert main(["lap", "--track", "procedural:3", "--laps", "1", "--substeps", "10", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["substeps"] == 10 and out["laps_completed"] == 1 and out["wall_contact_s"] == 0.0
    assert main(["lap", "--track", "procedural:3", "--substeps", "0", "--json"]) == 2
    assert "--substeps" in capsys.readouterr().err


def test_reference_laps_drive_the_car_they_are_given(small_track):
    """gtsjax eval compares a policy with the AI and QSS laps of the car the policy drove: a car
    with half the power laps slower in both, and the cache keeps the two cars apart."""
    from gtsjax.opponents import reference_laps
    from gtsjax.opponents.reference import vehicle_hash

    audi = audi_tt_cup()
    weak = audi.replace(power=audi.power * 0.5)
    assert vehicle_hash(weak) != vehicle_hash(audi) and vehicle_hash(audi) == vehicle_hash(audi_tt_cup())
    base, slow = reference_laps(small_track), reference_laps(small_track, vehicle=weak)
    assert base == reference_laps(small_track, vehicle=audi_tt_cup())  # None is the Audi
    assert slow["qss_lap_time_s"] > base["qss_lap_time_s"] + 0.5
    assert slow["ai_lap_time_s"] > base["ai_lap_time_s"] + 0.5
    assert base["ai_wall_contact_s"] == 0.0 and slow["ai_wall_contact_s"] == 0.0
