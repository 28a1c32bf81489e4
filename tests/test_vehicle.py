"""Physics properties of the car model (property-based where it matters)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gtsjax.env.world import DT as STEP_DT
from gtsjax.env.world import Env
from gtsjax.vehicle import CarState, audi_tt_cup, substep
from gtsjax.vehicle.figures import PUBLISHED, lateral_modes, published_figures

P = audi_tt_cup()
DT = STEP_DT / Env.substeps  # the env's physics substep


@jax.jit
def _drive(car, steer_seq, w_seq):
    def body(c, a):
        c = substep(c, a[0], a[1], P, DT)
        return c, (c.pos, c.yaw, c.vx)

    return jax.lax.scan(body, car, jnp.stack([steer_seq, w_seq], -1))


def _car(speed):
    return CarState.at_rest(jnp.zeros(2), jnp.zeros(()), speed=jnp.float32(speed))


finite_f = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=25, deadline=None)
@given(speed=st.floats(0.0, 90.0), steer=st.lists(st.floats(-0.6, 0.6), min_size=50, max_size=50),
       w=st.lists(st.floats(-1.0, 1.0), min_size=50, max_size=50))
def test_state_stays_finite_and_speed_never_negative(speed, steer, w):
    # Inputs in the env's sanitised range (the env clips/replaces anything else, tested in test_env).
    car, (pos, yaw, vx) = _drive(_car(speed), jnp.repeat(jnp.array(steer), 4), jnp.repeat(jnp.array(w), 4))
    for leaf in jax.tree_util.tree_leaves(car):
        assert np.all(np.isfinite(leaf))
    assert np.all(np.asarray(vx) >= 0.0)


@settings(max_examples=15, deadline=None)
@given(steer=st.floats(-0.5, 0.5), brake=st.floats(-1.0, 0.0))
def test_car_at_rest_with_no_throttle_stays_at_rest(steer, brake):
    car, (pos, yaw, vx) = _drive(_car(0.0), jnp.full(300, steer), jnp.full(300, brake))
    assert np.allclose(np.asarray(pos), 0.0, atol=1e-6)
    assert np.allclose(np.asarray(vx), 0.0)


def test_braking_stops_the_car_and_never_reverses():
    car, (pos, yaw, vx) = _drive(_car(30.0), jnp.zeros(600), jnp.full(600, -1.0))
    vx = np.asarray(vx)
    assert vx[-1] == 0.0 and np.all(vx >= 0)
    x = np.asarray(pos)[:, 0]
    assert np.all(np.diff(x) >= -1e-6)  # never moves backwards


@settings(max_examples=10, deadline=None)
@given(seq=st.lists(st.floats(-0.5, 0.5), min_size=20, max_size=20), speed=st.floats(5.0, 60.0))
def test_mirrored_steering_mirrors_the_path(seq, speed):
    steer = jnp.repeat(jnp.array(seq, jnp.float32), 10)
    w = jnp.full(steer.shape, 0.3)
    _, (p1, y1, _) = _drive(_car(speed), steer, w)
    _, (p2, y2, _) = _drive(_car(speed), -steer, w)
    np.testing.assert_allclose(np.asarray(p1[:, 0]), np.asarray(p2[:, 0]), atol=1e-3)
    np.testing.assert_allclose(np.asarray(p1[:, 1]), -np.asarray(p2[:, 1]), atol=1e-3)
    np.testing.assert_allclose(np.sin(np.asarray(y1)), -np.sin(np.asarray(y2)), atol=1e-4)


@settings(max_examples=10, deadline=None)
@given(speed=st.floats(5.0, 80.0))
def test_coasting_decelerates(speed):
    _, (_, _, vx) = _drive(_car(speed), jnp.zeros(200), jnp.zeros(200))
    vx = np.asarray(vx)
    assert np.all(np.diff(vx) <= 1e-5) and vx[-1] < speed


def test_explicit_substep_lateral_and_yaw_modes_decay_at_every_speed():
    rho = {r["v_mps"]: r["spectral_radius"] for r in lateral_modes(DT, P)}
    assert max(rho.values()) < 1.0, rho
    # at top speed the physical mode decays slowly, and the substep follows it: per 0.1 s step,
    # within 2 % of a 2.5 ms substep's decay (0.917^5 against 0.989^40 at 20 ms)
    fine = {r["v_mps"]: r["spectral_radius"] for r in lateral_modes(0.0025, P, speeds=(70.0,))}
    assert abs(rho[70.0] ** (0.1 / DT) - fine[70.0] ** 40) < 0.02 * fine[70.0] ** 40
    # the check can fail: with 3 substeps (33 ms) explicit Euler amplifies the modes at 3-4 m/s
    assert max(r["spectral_radius"] for r in lateral_modes(0.1 / 3, P, speeds=(3.0, 4.0))) > 1.0


def test_published_figures_converge_in_the_substep():
    """The env's 20 ms substep against 10 ms: the figure checks move by at most their rounding
    and the discretisation error (docs/model.md, "Substeps")."""
    a, b = published_figures(P, dt=0.01), published_figures(P, dt=0.02)
    assert abs(a["zero_to_100_kmh_s"] - b["zero_to_100_kmh_s"]) <= 0.03
    assert abs(a["zero_to_200_kmh_s"] - b["zero_to_200_kmh_s"]) <= 0.05
    assert abs(a["top_speed_kmh"] - b["top_speed_kmh"]) <= 0.5
    assert abs(a["braking_100_0_m"] - b["braking_100_0_m"]) <= 0.3
    assert abs(a["peak_lateral_g"] - b["peak_lateral_g"]) <= 0.01


def test_model_matches_published_figures():
    fig = published_figures(P)
    assert abs(fig["zero_to_100_kmh_s"] - PUBLISHED["zero_to_100_kmh_s"]) < 0.5
    assert abs(fig["top_speed_kmh"] - PUBLISHED["top_speed_kmh"]) < 15
    assert abs(fig["braking_100_0_m"] - PUBLISHED["braking_100_0_m"]) < 5
    assert 1.2 < fig["peak_lateral_g"] < 1.7


@settings(max_examples=60, deadline=None)
@given(fz=st.floats(100.0, 20000.0), dfz=st.floats(-1e5, 1e5), more=st.floats(0.0, 1e5))
def test_axle_grip_falls_with_load_transfer_and_never_exceeds_one_tyre_carrying_the_axle(fz, dfz, more):
    # Before the cap at half the axle load, the outer tyre's load grew past the axle's: grip rose
    # with the transfer (6976 N against 6192 N with none, at 4000 N and 3000 N transferred).
    from gtsjax.vehicle.dynamics import axle_grip

    fz, dfz = jnp.float32(fz), jnp.float32(dfz)
    grip = float(axle_grip(fz, dfz, P))
    even = float(axle_grip(fz, jnp.float32(0.0), P))
    fz0 = P.mass * 9.81 / 4.0
    one_tyre = P.mu * (1.0 + P.load_sens * (float(fz) - fz0) / fz0) * float(fz)  # inner tyre lifted
    assert grip <= even * (1 + 1e-5)
    assert grip >= min(one_tyre, even) * (1 - 1e-5) - 1e-3  # the cap's floor: one tyre takes the axle
    # more transfer (same sign) never adds grip
    further = float(axle_grip(fz, dfz + jnp.sign(dfz) * jnp.float32(more), P))
    assert further <= grip * (1 + 1e-5) + 1e-3


def test_a_spinning_car_keeps_its_tyre_forces():
    # v_x r drives the lateral transfer; in a spin it is far beyond any tyre force, and before the
    # cap both axles' grip fell to 1 N: the car lost every tyre force and could not stop spinning.
    from gtsjax.vehicle.dynamics import forces

    car = CarState(pos=jnp.zeros(2), yaw=jnp.float32(0.0), vx=jnp.float32(40.0), vy=jnp.float32(0.0),
                   r=jnp.float32(5.0), steer=jnp.float32(0.0), ax=jnp.float32(0.0))
    dvx, dvy, dr, _ = forces(car, jnp.float32(0.0), jnp.float32(0.0), jnp.float32(0.0), P)
    # Pure rotation: the axles slip in opposite directions (front -0.13 rad, rear +0.18 rad), so
    # their forces make a yaw moment against the spin: near the axles' peak forces times the arms.
    assert float(dr) < -5.0  # rad/s^2; -0.001 before the cap


@settings(max_examples=60, deadline=None)
@given(fz_f=st.floats(100.0, 12000.0), fz_r=st.floats(100.0, 12000.0), total=st.floats(-4e4, 4e4))
def test_the_roll_moment_is_reacted_by_both_axles_until_both_inner_tyres_lift(fz_f, fz_r, total):
    # A lifted axle takes no more transfer; the roll moment m a_y h still has to be reacted, so
    # the rest goes to the other axle (the rear lifting alone under trail braking once took it off
    # the car: the AI spun at Spa at its default pace).
    from gtsjax.vehicle.dynamics import lateral_transfer

    f, r = (float(x) for x in lateral_transfer(jnp.float32(fz_f), jnp.float32(fz_r), jnp.float32(total), P))
    assert abs(f) <= 0.5 * fz_f * (1 + 1e-6) and abs(r) <= 0.5 * fz_r * (1 + 1e-6)
    assert f * total >= 0 and r * total >= 0  # both towards the outside of the turn
    reacted = min(abs(total), 0.5 * (fz_f + fz_r))
    assert abs(f + r) == pytest.approx(reacted, rel=1e-5, abs=1e-2)
    if abs((1 - float(P.roll_front)) * total) <= 0.5 * fz_r and abs(float(P.roll_front) * total) <= 0.5 * fz_f:
        assert f == float(jnp.float32(P.roll_front) * jnp.float32(total))  # nothing capped: the split as given
