"""Evaluation: time-trial laps (Table II) and overtaking runs (the paper's four metrics).

Time trial: the deterministic policy drives `n_cars` cars alone, each from its own start spread
over the lap, for `steps` steps with no reset; a flying lap is timed from one crossing of the
start/finish line to the next. Overtaking (settings A/B): five AI cars start ahead; the metrics are
total travel time and distance until all five are passed, car- and wall-contact time.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from gtsjax.env import Env
from gtsjax.track.geometry import wrap_progress


_RUNNERS: dict = {}


def _runner(env: Env, policy_apply, steps: int):
    """Jitted rollout of `policy_apply(pparams, obs) -> (G, 2)`, cached so repeated evaluations
    (new policy parameters, same shapes) never recompile."""
    ck = (env, policy_apply, steps)
    if ck not in _RUNNERS:
        def body(carry, k, pparams, params):
            st, obs = carry
            st, obs, rew, term, trunc, info = env.step(k, st, policy_apply(pparams, obs), params)
            return (st, obs), (info["lap_time"], info["rho_w"], info["rho_c"], info["speed"],
                               st.s, st.progress, info["lap_wall_time"])

        @jax.jit
        def run(key, pparams, params):
            k0, k1 = jax.random.split(key)
            st, obs = env.reset(k0, params)
            (st, _), tr = jax.lax.scan(lambda c, k: body(c, k, pparams, params), (st, obs),
                                       jax.random.split(k1, steps))
            return st, tr

        _RUNNERS[ck] = run
    return _RUNNERS[ck]


def time_trial_params(env: Env, track, steps: int, params=None, vehicle=None):
    """The time trial's EnvParams: cars start at rest on the centre line and no episode ends
    within `steps` steps. `vehicle`: the car's parameters when `params` is None (None: audi_tt_cup)."""
    if params is not None and vehicle is not None:
        raise ValueError("time_trial_params: give the car in `params` or as `vehicle`, not both")
    if params is None:
        params = env.default_params(track, vehicle=vehicle)
    return params.replace(max_steps=jnp.int32(steps + 10),
                          scenario=params.scenario.replace(ego_speed=jnp.array([0.0, 0.0]),
                                                           ego_lateral=jnp.float32(0.0)))


def policy_trace(policy, collect, track_name: str = "expressway", cars: int = 8, steps: int = 2000,
                 seed: int = 7):
    """A time trial of a saved policy, step by step, for analysis scripts.

    The deterministic policy in `policy` (a run directory or a policy file) drives `cars` cars
    alone from rest (starts spread over the lap, as in `gtsjax eval`) for `steps` steps, with the
    car and physics substeps it was trained with. `collect(track, state, info)` picks what to keep after each step (a
    tuple of arrays); returns (track, tuple of numpy arrays with a leading (steps,) axis).
    """
    from gtsjax.rl.policy import load_policy
    from gtsjax.rl.train import trained_substeps, trained_vehicle
    from gtsjax.track import get_track

    apply, pp, meta = load_policy(policy)
    track = get_track(track_name)
    env = Env.for_track(track, n_sims=1, n_egos=cars, n_opponents=0, substeps=trained_substeps(meta))
    params = time_trial_params(env, track, steps, vehicle=trained_vehicle(meta))

    @jax.jit
    def run(key):
        st, obs = env.reset(key, params)

        def body(c, k):
            st, obs = c
            st, obs, *_, info = env.step(k, st, apply(pp, obs), params)
            return (st, obs), tuple(collect(track, st, info))

        return jax.lax.scan(body, (st, obs), jax.random.split(key, steps))[1]

    return track, tuple(np.asarray(x) for x in run(jax.random.key(seed)))


def time_trial(track, policy_apply, pparams, params=None, n_cars: int = 4, laps: float = 2.2,
               key=None, driver=None, vehicle=None, substeps: int | None = None) -> dict:
    """Best flying lap of a policy alone on the track.

    `policy_apply(pparams, obs (G, 96)) -> (G, 2)` env actions. Cars start at rest on the centre
    line at `n_cars` random points. Returns lap_time_s (best flying lap, None if none),
    avg_speed_kmh (over that lap), completed_laps (flying laps, all cars), wall_contact_s (mean
    per car over the run), wall_contact_per_lap_s (summed over completed flying laps / laps),
    best_lap_wall_contact_s (wall contact during the best lap), best_clean_lap_s (best flying lap
    with no wall contact, None if none), lap_times_s (all flying laps). `vehicle`: the car's
    parameters when `params` is None (a run's `TrainConfig.vehicle()`; None: audi_tt_cup).
    `substeps`: physics substeps per step (a run's `TrainConfig.substeps`; None: the env's).
    """
    kw = {} if driver is None else {"driver": driver}
    env = Env.for_track(track, n_sims=1, n_egos=n_cars, n_opponents=0, substeps=substeps, **kw)
    steps = int(math.ceil(laps * float(track.length) / 40.0 / 0.1))  # enough at 40 m/s average
    params = time_trial_params(env, track, steps, params, vehicle)
    key = jax.random.key(12345) if key is None else key
    st, (lap_t, rho_w, _, speed, _, _, lap_w) = _runner(env, policy_apply, steps)(key, pparams, params)
    lap_t, lap_w = np.asarray(lap_t), np.asarray(lap_w)
    done = np.isfinite(lap_t)
    laps_all, walls = lap_t[done], lap_w[done]
    wall_s = np.asarray(st.wall_time[:, 0])
    n_laps = int(laps_all.size)
    best_i = int(np.argmin(laps_all)) if n_laps else None
    clean = laps_all[walls == 0.0]
    return {
        "lap_time_s": round(float(laps_all[best_i]), 2) if n_laps else None,
        "avg_speed_kmh": round(3.6 * float(track.length) / float(laps_all[best_i]), 1) if n_laps else None,
        "completed_laps": n_laps,
        "lap_times_s": [round(float(x), 2) for x in np.sort(laps_all)],
        "best_lap_wall_contact_s": round(float(walls[best_i]), 2) if n_laps else None,
        "best_clean_lap_s": round(float(clean.min()), 2) if clean.size else None,
        "clean_laps": int(clean.size),
        "wall_contact_s": round(float(wall_s.mean()), 2),
        "wall_contact_per_lap_s": round(float(walls.sum()) / n_laps, 2) if n_laps else None,
        "eval_steps": steps,
        "mean_speed_kmh": round(3.6 * float(np.asarray(speed).mean()), 1),
    }


def overtaking(policy_apply, pparams, params, env: Env, steps: int = 1500, key=None) -> dict:
    """The paper's four metrics for settings A/B: ego travel time and distance until it leads every
    opponent (None if it never does), total car-contact and wall-contact time."""
    key = jax.random.key(777) if key is None else key
    st, (_, rho_w, rho_c, _, s, progress, _) = _runner(env, policy_apply, steps)(key, pparams, params)
    s = np.asarray(s)  # (T, G, C)
    prog = np.asarray(progress)
    # Ego ahead of opponent j when the ego's progress exceeds the opponent's start gap plus its
    # own progress (cumulative, so laps count).
    gaps = np.asarray(params.scenario.gaps)[None, None, :]
    ahead = prog[:, :, :1] > prog[:, :, 1:] + gaps[..., : prog.shape[2] - 1]
    act = np.asarray(st.active[:, 1:])
    all_passed = np.all(ahead | ~act[None], axis=-1)  # (T, G)
    out = []
    for g in range(all_passed.shape[1]):
        idx = np.argmax(all_passed[:, g]) if all_passed[:, g].any() else None
        out.append({
            "travel_time_s": None if idx is None else round((idx + 1) * 0.1, 1),
            "travel_distance_m": None if idx is None else round(float(prog[idx, g, 0]), 1),
            "car_contact_s": round(float(np.asarray(st.car_time)[g, 0]), 2),
            "wall_contact_s": round(float(np.asarray(st.wall_time)[g, 0]), 2),
            "overtaken": int(np.sum(ahead[-1, g] & act[g])),
        })
    return {"runs": out}


def overtaking_summary(runs: list, scenario: str) -> dict:
    """The paper's four metrics over repeated runs of `overtaking`: travel time and distance are
    medians over the runs that led all five cars (only those have them; None if none did), contact
    times medians over all runs."""
    done = [r for r in runs if r["travel_time_s"] is not None]
    med = lambda rs, k: float(np.median([r[k] for r in rs])) if rs else None
    return {"scenario": scenario, "runs": len(runs), "all_five_passed": len(done),
            "median_travel_time_s": med(done, "travel_time_s"),
            "median_travel_distance_m": med(done, "travel_distance_m"),
            "median_car_contact_s": med(runs, "car_contact_s"),
            "median_wall_contact_s": med(runs, "wall_contact_s")}
