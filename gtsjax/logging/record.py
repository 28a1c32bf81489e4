"""The recorder: runs the jitted world in `lax.scan` chunks and writes every step to an MCAP log.

Each chunk of `chunk` steps runs on the device as one call; the next chunk is dispatched before the
host pulls the finished one (one device->host transfer per chunk, never a sync per step), so
encoding and writing overlap the stepping. The writer is flushed every `flush_every` chunks: a
killed recorder leaves a file from which every message up to the last flush is read back.

Ego drivers (`--driver`):
  ai      the opponents' AI driver (`gtsjax.opponents.ai.ai_driver`) driving the ego as well;
  random  uniform random actions over the action box (steer +-max_steer, throttle/brake +-1);
  DIR     a trained policy, loaded by `gtsjax.rl.policy.load_policy(DIR)` as
          `(policy_apply, pparams, meta)` with `policy_apply(pparams, obs (G, 96)) -> (G, 2)` env
          actions (deterministic). The identity in the log is the policy's metadata + the
          directory's path + the SHA-256 of its policy file, which a replay checks.

Randomness: key = PRNGKey(seed); k_reset, k_run = split(key). Episode e resets with
fold_in(k_reset, e); its step t (1-based) uses fold_in(fold_in(k_run, e), t), split into the
driver's key and the env's key. Nothing depends on the chunk size except XLA's program, and
`resimulate` uses the same chunk function, so a re-run gives the recorded poses bit for bit.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib
import json
import math
import time
import warnings
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from gtsjax.logging import mcap_io as io_
from gtsjax.logging.mcap_io import CAR_FIELDS, EGO_FIELDS

SCENARIO_OPPONENTS = {"stage1": 0, "stage2": 1, "stage3": 1, "A": 5, "B": 5}


def _user_error(msg: str) -> Exception:
    from gtsjax.cli import UserError

    return UserError(msg)


@dataclasses.dataclass(frozen=True)
class RecordConfig:
    out: str
    driver: str = "ai"
    track: str = "expressway"
    track_file: str | None = None
    scenario: str = "stage2"
    episodes: int = 1
    steps: int = 1000  # control steps per episode (1000 = 100 s)
    seed: int = 0
    chunk: int = 100  # steps per device call
    flush_every: int = 1  # chunks between writer flushes


# ---------------------------------------------------------------------------- drivers
# Every 'module:function' a gtsjax log has ever named (drivers, their parameters, the random ego).
# A log's metadata names the code a replay runs; importing any other name would run code of the
# file's choosing, so nothing outside this list is imported.
LOG_FUNCTIONS = frozenset({
    "gtsjax.opponents.ai:ai_driver", "gtsjax.opponents.ai:ai_driver_params",
    "gtsjax.opponents.scripted:scripted_driver", "gtsjax.opponents.scripted:centre_line_driver_params",
    "gtsjax.opponents.scripted:default_driver_params", "gtsjax.logging.record:random_driver",
})


def _import(ref, field: str | None = None):
    """The function that `ref` ('module:function', one of LOG_FUNCTIONS) names; LogReadError naming
    the log's metadata field (`field`; None: a driver given to the recorder) otherwise, before
    anything is imported."""
    if not isinstance(ref, str) or ref not in LOG_FUNCTIONS:
        where = f"gtsjax.run {field}" if field else "the driver"
        raise io_.LogReadError(f"{where} is {ref!r}; expected one of gtsjax's own functions: "
                               + ", ".join(sorted(LOG_FUNCTIONS)))
    mod, name = ref.split(":")
    return getattr(importlib.import_module(mod), name)


_TAKE_VEHICLE = frozenset({"gtsjax.opponents.ai:ai_driver_params", "gtsjax.opponents.scripted:default_driver_params"})


def opponent_driver_ref() -> str:
    """'module:function' of the opponents' driver, the built-in AI (stored in the log, so that a
    replay re-simulates with the driver the recording used)."""
    return "gtsjax.opponents.ai:ai_driver"


def driver_params_ref(opp_ref: str) -> str:
    """'module:function(track) -> DriverParams' that goes with an opponent driver (the racing line,
    its speed profile and the AI's tables for the AI; the centre line for any other driver, as the
    logs recorded before the AI existed hold)."""
    if opp_ref == "gtsjax.opponents.ai:ai_driver":
        return "gtsjax.opponents.ai:ai_driver_params"
    return "gtsjax.opponents.scripted:centre_line_driver_params"


def random_driver(key, state, obs, params):
    vp = params.vehicle
    G = obs.shape[0]
    u = jax.random.uniform(key, (G, 2), minval=-1.0, maxval=1.0)
    return jnp.stack([u[:, 0] * vp.max_steer, u[:, 1]], -1)


@functools.lru_cache(maxsize=None)
def _line_ego(fn):
    def ego(key, state, obs, params):
        return fn(key, state, params)[:, 0]

    return ego


def _dir_digest(d: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(d.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(d)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def _file_digest(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def resolve_ego(spec: str, dir_digest: bool = False) -> tuple[Callable, dict]:
    """(ego(key, state, obs, params) -> (G, 2), identity dict) for a --driver value; `dir_digest`:
    whether a policy's identity includes the SHA-256 of its whole directory (what logs before
    session 29 hold; a replay of one needs it, a recording no longer: it read every file of the
    run, the ~0.8 GB checkpoint too)."""
    if spec == "random":
        return random_driver, {"kind": "random", "function": "gtsjax.logging.record:random_driver"}
    if spec == "ai":
        ref = opponent_driver_ref()
        return _line_ego(_import(ref)), {"kind": "ai", "function": ref}
    d = Path(spec)
    if not d.exists():
        raise _user_error(f"--driver {spec}: expected 'ai', 'random' or a directory with a trained policy")
    if not d.is_dir():
        raise _user_error(f"--driver {spec}: a trained policy is a directory, not a file")
    from gtsjax.rl.policy import POLICY_FILE, load_policy

    # The digest of the file as loaded: training replaces it atomically at every save, so hash
    # before and after the load and load again if a save came in between.
    path = d / POLICY_FILE
    for _ in range(5):
        before = _file_digest(path) if path.is_file() else None  # none: load_policy says so
        apply, pparams, pmeta = load_policy(d)
        digest = _file_digest(path)
        if digest == before:
            break
    else:
        raise _user_error(f"--driver {spec}: {POLICY_FILE} changed during every one of 5 loads (a training run "
                          f"saving into it?); record from a copy of the run")

    def pol(key, obs):
        return apply(pparams, obs)

    ident = {k: v for k, v in dict(pmeta).items() if _jsonable(v)}
    # policy_sha256: the one file the policy loads from, which a replay checks (training rewrites
    # it at every save); sha256: the whole directory, what logs before session 29 hold instead.
    ident.update({"kind": "policy", "path": str(d.resolve()), "policy_sha256": digest})
    if dir_digest:
        ident["sha256"] = _dir_digest(d)

    def ego(key, state, obs, params):
        return pol(key, obs)

    return ego, ident


def _jsonable(v) -> bool:
    try:
        json.dumps(v)
    except (TypeError, ValueError):
        return False
    return True


def _check_same_policy(recorded: dict, now: dict, where: str) -> None:
    """LogReadError when the policy a replay would drive is not the one the log recorded (its file's
    SHA-256 differs); a warning for logs from before that digest, whose directory changed since."""
    from gtsjax.rl.policy import POLICY_FILE
    if "policy_sha256" in recorded:
        if recorded["policy_sha256"] != now["policy_sha256"]:
            raise io_.LogReadError(
                f"{where}: {POLICY_FILE} has SHA-256 {now['policy_sha256'][:16]}..., but the log was recorded "
                f"with {str(recorded['policy_sha256'])[:16]}...: another policy (retrained or overwritten "
                f"since); pass policy_dir= a directory holding the recorded policy")
    elif recorded.get("sha256") != now["sha256"]:
        warnings.warn(f"{where}: the directory changed since the log was recorded, and the log (older than "
                      f"the policy file's digest) cannot tell whether its policy did: the replay may differ",
                      stacklevel=4)


def _ego_from_identity(ident: dict, policy_dir=None) -> Callable:
    kind = ident.get("kind")
    if kind in ("random", "ai"):
        fn = _import(ident.get("function"), "ego_driver.function")
        return fn if kind == "random" else _line_ego(fn)
    if kind == "policy":
        where = str(policy_dir or ident["path"])
        ego, now = resolve_ego(where, dir_digest="policy_sha256" not in ident)
        _check_same_policy(ident, now, where)
        return ego
    raise io_.LogReadError(f"unknown ego driver in the log: {ident}")


# ---------------------------------------------------------------------------- world
def build_world(track, scenario: str, steps: int, opp_ref: str | None = None,
                dp_ref: str | None = "auto", vehicle=None, substeps: int | None = None):
    """(env, params, opp_ref, dp_ref) of a recording; `vehicle`: every car's parameters (None:
    audi_tt_cup; a trained policy's run may have changed them, `rl.train.trained_vehicle`);
    `substeps`: the physics substeps per step (None: the env's; a policy's run may have had
    others, `rl.train.trained_substeps`)."""
    from gtsjax.env import Env

    if scenario not in SCENARIO_OPPONENTS:
        raise _user_error(f"--scenario {scenario}: expected one of {', '.join(SCENARIO_OPPONENTS)}")
    opp_ref = opp_ref or opponent_driver_ref()
    env = Env.for_track(track, n_sims=1, n_egos=1, n_opponents=SCENARIO_OPPONENTS[scenario],
                        driver=_import(opp_ref), substeps=substeps)
    dp_ref = driver_params_ref(opp_ref) if dp_ref == "auto" else dp_ref
    from gtsjax.env.world import StartsOverlapError

    # the opponents drive the recorded car: its own line, profile and tables where the function
    # takes a car (the centre line's does not)
    if dp_ref:
        dp_fn = _import(dp_ref, "driver_params")
        dp = dp_fn(track, vehicle) if dp_ref in _TAKE_VEHICLE else dp_fn(track)
    else:
        dp = None
    # max_steps = steps + 1: the recorded window never contains the env's auto-reset.
    try:
        params = env.default_params(track, scenario, driver=dp, max_steps=steps + 1, vehicle=vehicle)
    except StartsOverlapError as e:  # a scenario this track cannot hold: one line, not a traceback
        raise _user_error(f"--scenario {scenario}: {e}") from None
    return env, params, opp_ref, dp_ref


def _frame(state, obs, cmd, action, reward):
    c = state.car
    cars = {"x": c.pos[..., 0], "y": c.pos[..., 1], "yaw": c.yaw, "vx": c.vx, "vy": c.vy,
            "yaw_rate": c.r, "steer": c.steer, "speed": c.speed, "steer_cmd": cmd[..., 0],
            "throttle_cmd": cmd[..., 1], "wall_contact": state.rho_w, "car_contact": state.rho_c,
            "s": state.s, "progress": state.progress, "laps": state.laps,
            "lap_clock": state.lap_clock, "last_lap": state.last_lap, "best_lap": state.best_lap,
            "active": state.active}
    ego = {"reward": reward, "action_steer": action[:, 0], "action_throttle": action[:, 1]}
    from gtsjax.sensors.observation import LIDAR

    return {"cars": cars, "ego": ego, "lidar": obs[:, LIDAR]}


@functools.lru_cache(maxsize=32)
def make_chunk_fn(env, ego: Callable, chunk: int):
    """jit(params, state, obs, key_ep, t0) -> (state, obs, frames (chunk, G, ...))."""
    G = env.n_groups

    def run(params, state, obs, key_ep, t0):
        def body(carry, t):
            st, ob = carry
            k_act, k_step = jax.random.split(jax.random.fold_in(key_ep, t))
            a = jnp.asarray(ego(k_act, st, ob, params), jnp.float32).reshape(G, 2)
            st2, ob2, rew, _, _, info = env.step(k_step, st, a, params)
            cmd = info["commands"]  # exactly what the step applied (sanitised, clipped)
            return (st2, ob2), _frame(st2, ob2, cmd, a, rew)

        (state, obs), frames = jax.lax.scan(body, (state, obs), t0 + jnp.arange(chunk))
        return state, obs, frames

    return jax.jit(run)


@functools.lru_cache(maxsize=32)
def _jit_reset(env):
    def reset(key, params):
        # Strong dtypes: the scan's carry out is never weakly typed, so the chunk function would
        # otherwise compile twice (once for the reset state, once for its own output).
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=x.dtype), env.reset(key, params))

    return jax.jit(reset)


@functools.lru_cache(maxsize=32)
def _jit_initial(env):
    G, C = env.n_groups, env.n_cars
    return jax.jit(lambda state, obs: _frame(state, obs, jnp.zeros((G, C, 2)), jnp.zeros((G, 2)),
                                             jnp.zeros(G)))


def _host(frames, g: int = 0, upto: int | None = None):
    """Device frames (K, G, ...) -> numpy of group g, first `upto` steps."""
    f = jax.device_get(frames)
    sl = slice(None, upto)
    return ({k: np.asarray(v)[sl, g] for k, v in f["cars"].items()},
            {k: np.asarray(v)[sl, g] for k, v in f["ego"].items()},
            np.asarray(f["lidar"])[sl, g])


def _first(frame):
    f = jax.device_get(frame)
    return ({k: np.asarray(v)[None, 0] for k, v in f["cars"].items()},
            {k: np.asarray(v)[None, 0] for k, v in f["ego"].items()},
            np.asarray(f["lidar"])[None, 0])


def episode_keys(seed: int):
    k_reset, k_run = jax.random.split(jax.random.PRNGKey(seed))
    return k_reset, k_run


def rollout(env, params, ego, seed: int, episodes: int, steps: int, chunk: int, sink=None):
    """Run the episodes; `sink(episode, step0, cars, ego, lidar)` gets each block on the host
    (step 0 = the reset state). Returns the chunk function's compile+run time split."""
    chunk = max(1, min(int(chunk), int(steps)))
    fn = make_chunk_fn(env, ego, chunk)
    reset = _jit_reset(env)
    k_reset, k_run = episode_keys(seed)
    n_chunks = math.ceil(steps / chunk)
    for e in range(episodes):
        st, ob = reset(jax.random.fold_in(k_reset, e), params)
        key_ep = jax.random.fold_in(k_run, e)
        if sink is not None:
            sink(e, 0, *_first(_jit_initial(env)(st, ob)))
        pending = fn(params, st, ob, key_ep, jnp.int32(1))
        for i in range(n_chunks):
            st, ob, frames = pending
            if i + 1 < n_chunks:  # dispatch the next chunk before pulling this one
                pending = fn(params, st, ob, key_ep, jnp.int32(1 + (i + 1) * chunk))
            upto = min(chunk, steps - i * chunk)
            block = _host(frames, 0, upto)
            if sink is not None:
                sink(e, 1 + i * chunk, *block)


# ---------------------------------------------------------------------------- metadata
def _tree_leaves(tree) -> dict:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(p): io_.encode_array(np.asarray(v)) for p, v in flat}


def _track_meta(track) -> dict:
    t = {"name": track.name, "n_points": track.n_points, "length": float(track.length),
         "ds": float(track.ds), "origin": [float(v) for v in np.asarray(track.origin)],
         "encoding": "each array field: JSON {dtype, shape, b64 = little-endian bytes}"}
    for f in dataclasses.fields(track):
        if f.name != "name":
            t[f.name + "_array"] = io_.encode_array(np.asarray(getattr(track, f.name)))
    return {k: json.dumps(v) if not isinstance(v, str) else v for k, v in t.items()}


def track_from_meta(meta: dict):
    from gtsjax.track import Track

    kw = {f.name: jnp.asarray(io_.decode_array(meta[f.name + "_array"]))
          for f in dataclasses.fields(Track) if f.name != "name"}
    return Track(name=str(meta["name"]), **kw)


def build_metadata(cfg: RecordConfig, env, params, ego_ident: dict, opp_ref: str, dp_ref,
                   start_ns: int) -> dict:
    import gtsjax
    from gtsjax.env.world import PHYSICS_VERSION

    no_track = params.replace(track=None)
    run = {
        "format": io_.FORMAT, "gtsjax_version": gtsjax.__version__, "jax_version": jax.__version__,
        "physics_version": PHYSICS_VERSION, "created_ns": start_ns, "seed": cfg.seed, "scenario": cfg.scenario, "track": params.track.name,
        "episodes": cfg.episodes, "steps": cfg.steps, "dt": 0.1, "chunk": cfg.chunk,
        "n_cars": env.n_cars, "ego_driver": ego_ident, "opponent_driver": opp_ref,
        "driver_params": dp_ref or "gtsjax.opponents.scripted:default_driver_params",
        "env": {"n_sims": env.n_sims, "n_egos": env.n_egos, "n_opponents": env.n_opponents,
                "substeps": env.substeps, "lidar_window": env.lidar_window,
                "wall_window": env.wall_search},
        "config": dataclasses.asdict(cfg),
        "episode_gap_s": io_.EPISODE_GAP_S,
        "keys": "k_reset, k_run = split(PRNGKey(seed)); reset e: fold_in(k_reset, e); step t of "
                "episode e: split(fold_in(fold_in(k_run, e), t)) -> (driver key, env key)",
    }
    vp = params.vehicle
    vehicle = {f.name: float(np.asarray(getattr(vp, f.name))) for f in dataclasses.fields(vp)}
    return {
        "gtsjax.run": {k: json.dumps(v) if not isinstance(v, str) else v for k, v in run.items()},
        "gtsjax.track": _track_meta(params.track),
        "gtsjax.params": {k: json.dumps(v) for k, v in _tree_leaves(no_track).items()},
        "gtsjax.vehicle": {k: repr(v) for k, v in vehicle.items()},
    }


# Parameters added after logs were written, at the value those logs had: the contact coefficients
# were module constants until commit c719ae6 (same values as the defaults); the reward's wall
# margin did not exist before d3dddab (0: contact only).
_ADDED_AFTER_OLD_LOGS = frozenset(
    [f".vehicle.{n}" for n in ("wall_restitution", "wall_friction", "car_restitution")]
    + [".reward.wall_margin"])


def params_from_meta(meta: dict, env, track):
    """Rebuild EnvParams exactly from the gtsjax.track and gtsjax.params metadata. The tree's
    structure comes from the code named in the log (driver_params); every value from the file."""
    run = meta["gtsjax.run"]
    dp = _import(run.get("driver_params"), "driver_params")(track)
    # the start check off: the log holds how its cars did start, even from before the check
    template = env.default_params(track, run["scenario"], driver=dp, check_starts=False)
    no_track = template.replace(track=None)
    flat, treedef = jax.tree_util.tree_flatten_with_path(no_track)
    stored = meta["gtsjax.params"]
    leaves = []
    for p, leaf in flat:
        k = jax.tree_util.keystr(p)
        if k not in stored and k in _ADDED_AFTER_OLD_LOGS:
            # A log from before these were parameters: they were constants of today's defaults.
            leaves.append(leaf)
            continue
        if k not in stored:
            raise io_.LogReadError(f"metadata gtsjax.params lacks {k}")
        leaves.append(jnp.asarray(io_.decode_array(stored[k])))
    # A stored parameter the named code does not make would be dropped without a word, and the
    # replay would drive other physics than the recording (e.g. the AI's actuation delay).
    extra = sorted(set(stored) - {jax.tree_util.keystr(p) for p, _ in flat})
    if extra:
        raise io_.LogReadError(
            f"metadata gtsjax.params holds {', '.join(extra[:4])}{' ...' if len(extra) > 4 else ''}, "
            f"which {run['driver_params']} and scenario {run['scenario']!r} do not make: the log was "
            "recorded by other code than this replay's")
    return jax.tree_util.tree_unflatten(treedef, leaves).replace(track=track)


def track_geometry(track, params) -> dict:
    """numpy left/right/centre/racing-line polylines (world frame, re-centred coordinates)."""
    xy = np.asarray(track.xy)
    racing = xy + np.asarray(track.normal) * np.asarray(params.driver.line_offset)[:, None]
    return {"xy": xy, "left": np.asarray(track.left), "right": np.asarray(track.right),
            "racing": racing}


# ---------------------------------------------------------------------------- record / resimulate
def record(cfg: RecordConfig, track=None) -> dict:
    """Record `cfg.episodes` episodes to `cfg.out`. Returns a summary with sizes and timings."""
    from gtsjax.sensors import lidar as lid

    if cfg.episodes < 1 or cfg.steps < 1 or cfg.chunk < 1:
        raise _user_error("--episodes, --steps and --chunk must be >= 1")
    if track is None:
        from gtsjax.track import get_track

        track = get_track(cfg.track_file or cfg.track)
    ego, ident = resolve_ego(cfg.driver)
    vehicle = substeps = None
    if ident.get("kind") == "policy":
        from gtsjax.rl.train import trained_substeps, trained_vehicle

        vehicle = trained_vehicle(ident)  # the identity carries the policy's run config
        substeps = trained_substeps(ident)
    env, params, opp_ref, dp_ref = build_world(track, cfg.scenario, cfg.steps, vehicle=vehicle,
                                               substeps=substeps)
    start_ns = io_.now_ns()
    meta = build_metadata(cfg, env, params, ident, opp_ref, dp_ref, start_ns)
    out = Path(cfg.out)
    if out.parent and not out.parent.exists():
        raise _user_error(f"--out {out}: directory {out.parent} does not exist")
    dt = 0.1
    ep_ns = int(round((cfg.steps * dt + io_.EPISODE_GAP_S) * 1e9))
    vp = params.vehicle
    t_write = 0.0
    n_blocks = [0]
    t0 = time.perf_counter()
    with io_.LogWriter(out, meta, env.n_cars, (float(vp.length), float(vp.width)),
                       np.asarray(lid.beam_angles()), lid.RANGE_M, dt) as w:
        w.write_track(track_geometry(track, params), start_ns)

        def sink(e, step0, cars, egos, lidar):
            nonlocal t_write
            ts = time.perf_counter()
            if step0 == 0:
                w.write_episode_start(start_ns + e * ep_ns, {
                    "episode": e, "steps": cfg.steps, "n_cars": env.n_cars, "dt": dt,
                    "scenario": cfg.scenario, "seed": cfg.seed})
            w.write_frames(e, step0, start_ns + e * ep_ns, cars, egos, lidar)
            if step0 > 0:
                n_blocks[0] += 1
                if n_blocks[0] % cfg.flush_every == 0:
                    w.flush()
            t_write += time.perf_counter() - ts

        rollout(env, params, ego, cfg.seed, cfg.episodes, cfg.steps, cfg.chunk, sink)
        n_msgs = w.n_messages
    total = time.perf_counter() - t0
    return {"out": str(out), "bytes": out.stat().st_size, "messages": n_msgs,
            "episodes": cfg.episodes, "steps": cfg.steps, "n_cars": env.n_cars,
            "ego_driver": ident, "opponent_driver": opp_ref, "seconds": round(total, 3),
            "write_seconds": round(t_write, 3)}


def resimulate(log, policy_dir=None) -> list[dict]:
    """Re-run every episode of a log from its metadata alone. Returns per episode the same
    (cars, ego, lidar) arrays the log holds, freshly simulated."""
    from gtsjax.env import Env
    from gtsjax.env.world import PHYSICS_VERSION

    meta = log.metadata
    run = meta["gtsjax.run"]
    if run.get("format") != io_.FORMAT:
        raise io_.LogReadError(f"{log.path}: unsupported log format {run.get('format')!r}")
    # Absent: recorded before 40f4b5d, taken as version 1 (the few logs of 9ae83c1 and 6b938d2 ran
    # some or all of version 2 and warn all the same).
    recorded = run.get("physics_version", 1)
    if recorded != PHYSICS_VERSION:
        warnings.warn(f"{log.path}: recorded with physics version {recorded}, this gtsjax simulates version "
                      f"{PHYSICS_VERSION} (gtsjax.env.world.PHYSICS_VERSION): the replay may differ from the "
                      f"recording where the physics changed", stacklevel=2)
    track = track_from_meta(meta["gtsjax.track"])
    envc = run["env"]
    # Logs written before wall_window existed: None, so the Env derives the window from the
    # track's spacing and the substeps, as Env.for_track did for them.
    env = Env(n_sims=envc["n_sims"], n_egos=envc["n_egos"], n_opponents=envc["n_opponents"],
              substeps=envc["substeps"], lidar_window=envc["lidar_window"],
              wall_window=envc.get("wall_window"), point_spacing=float(track.ds),
              driver=_import(run.get("opponent_driver"), "opponent_driver"))
    params = params_from_meta(meta, env, track)
    ego = _ego_from_identity(run["ego_driver"], policy_dir)
    out: dict[int, list] = {}

    def sink(e, step0, cars, egos, lidar):
        out.setdefault(e, []).append((cars, egos, lidar))

    rollout(env, params, ego, int(run["seed"]), int(run["episodes"]), int(run["steps"]),
            int(run["chunk"]), sink)
    res = []
    for e in sorted(out):
        blocks = out[e]
        res.append({"cars": {f: np.concatenate([b[0][f] for b in blocks]) for f in CAR_FIELDS},
                    "ego": {f: np.concatenate([b[1][f] for b in blocks]) for f in EGO_FIELDS},
                    "lidar": np.concatenate([b[2] for b in blocks])})
    return res


def bench_recording(track=None, steps: int = 1000, chunk: int = 100, scenario: str = "stage2",
                    out: str = "/tmp/gtsjax_bench.mcap") -> dict:
    """Recording cost next to stepping: the same rollout with and without writing."""
    from gtsjax.track import get_track

    track = track or get_track("expressway")
    env, params, _, _ = build_world(track, scenario, steps)
    ego = _line_ego(_import(opponent_driver_ref()))
    rollout(env, params, ego, 0, 1, steps, chunk)  # compile
    t = time.perf_counter()
    rollout(env, params, ego, 0, 1, steps, chunk)
    t_step = time.perf_counter() - t
    cfg = RecordConfig(out=out, driver="ai", scenario=scenario, steps=steps, chunk=chunk)
    rec = record(cfg, track)
    return {"steps": steps, "n_cars": env.n_cars, "step_only_s": round(t_step, 3),
            "record_s": rec["seconds"], "write_s": rec["write_seconds"], "bytes": rec["bytes"],
            "messages": rec["messages"]}
