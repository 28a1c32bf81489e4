"""A trained policy on disk: actor parameters + observation normaliser + metadata, one
safetensors file (`policy.safetensors`) in the run directory. Loading executes no code."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp

from gtsjax.rl import checkpoint
from gtsjax.rl import networks as nets
from gtsjax.sensors.observation import OBS_DIM, ObsNormalizer

POLICY_FILE = "policy.safetensors"


def save_policy(run_dir, actor_params, norm: ObsNormalizer, meta: dict,
                name: str = POLICY_FILE) -> Path:
    path = Path(run_dir) / name
    checkpoint.save(path, {"actor": actor_params, "norm": norm}, metadata=meta)
    return path


def _template(meta: dict):
    hidden = tuple(meta["hidden"])
    key = jax.random.key(0)
    if meta["algo"] == "td3":
        actor = nets.det_actor_init(key, OBS_DIM, 2, hidden)
    else:
        actor = nets.actor_init(key, OBS_DIM, 2, hidden)
    return {"actor": actor, "norm": ObsNormalizer.identity()}


def load_policy(run_dir):
    """Returns (policy_apply, pparams, meta): policy_apply(pparams, obs (G, 96)) -> env actions."""
    run_dir = Path(run_dir)
    path = run_dir / POLICY_FILE if run_dir.is_dir() else run_dir
    if not path.exists():
        raise checkpoint.CheckpointError(f"{path}: no trained policy here (expected {POLICY_FILE})")
    meta = checkpoint.read_metadata(path)
    _check_meta(path, meta)
    tree = checkpoint.restore(path, _template(meta))
    return make_policy_apply(meta["algo"], tuple(meta["action_scale"])), tree, meta


def _check_meta(path, meta) -> None:
    """One CheckpointError naming the file and the field for metadata a policy cannot be built from."""
    import math

    def bad(field, value, expected):
        raise checkpoint.CheckpointError(f"{path}: metadata field {field!r} is {value!r}; expected {expected}")

    def number(x) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    if not isinstance(meta, dict):
        bad("<root>", type(meta).__name__, "a JSON object")
    for field in ("algo", "hidden", "action_scale"):
        if field not in meta:
            raise checkpoint.CheckpointError(f"{path}: metadata lacks the field {field!r}")
    if meta["algo"] not in ("sac", "td3"):
        bad("algo", meta["algo"], "'sac' or 'td3'")
    h = meta["hidden"]
    if not (isinstance(h, list) and h and all(type(x) is int and x > 0 for x in h)):
        bad("hidden", h, "a list of positive integers")
    a = meta["action_scale"]
    if not (isinstance(a, list) and len(a) == 2 and all(number(x) and x > 0 for x in a)):
        bad("action_scale", a, "a list of 2 finite numbers > 0")
    cfg = meta.get("config")
    if cfg is not None and not isinstance(cfg, dict):
        bad("config", type(cfg).__name__, "a JSON object")
    if cfg:  # what evaluation reads from it (trained_substeps, trained_vehicle)
        n = cfg.get("substeps", 1)
        if not (type(n) is int and n >= 1):
            bad("config.substeps", n, "an integer >= 1")
        mu = cfg.get("wall_friction")
        if mu is not None and not (number(mu) and mu >= 0):
            bad("config.wall_friction", mu, "null or a finite number >= 0")


def average_policies(paths, out) -> dict:
    """Writes to `out` the policy whose actor parameters are the mean of the policies in `paths`
    (snapshots of one run: the same algo, sizes, config and track, and the same observation
    normaliser, which is fitted once per run and shared); returns its metadata: the newest
    policy's (by `transitions`) without its `eval`, plus `averaged_from` (each file's name and
    transitions, in the given order). One CheckpointError names the file and the field that
    differs. `out` is written atomically and never replaced (a new name each time)."""
    import numpy as np

    paths = [Path(p) for p in paths]
    if not paths:
        raise checkpoint.CheckpointError("average: no policy files given")
    out = Path(out)
    if out.exists():
        raise checkpoint.CheckpointError(f"{out}: exists; choose a new --out (nothing was written)")
    loaded = [load_policy(p)[1:] for p in paths]
    (tree0, meta0), p0 = loaded[0], paths[0]
    for p, (tree, meta) in zip(paths[1:], loaded[1:]):
        # The track by its geometry's hash where both have one: a resume may spell it otherwise
        # (a name, a file) for the same track.
        track_key = "track_hash" if meta.get("track_hash") and meta0.get("track_hash") else "track"
        for field in ("algo", "hidden", "action_scale", track_key, "config"):
            a, b = meta.get(field), meta0.get(field)
            if a != b:
                if isinstance(a, dict) and isinstance(b, dict):  # name the keys, not two whole configs
                    said = ", ".join(f"{field}.{k} is {a.get(k)!r}, there {b.get(k)!r}"
                                     for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k))
                else:
                    said = f"{field} is {a!r}, there {b!r}"
                raise checkpoint.CheckpointError(
                    f"{p}: metadata field {field!r} differs from {p0} ({said}): only snapshots of "
                    "one run average")
        for a, b in zip(jax.tree_util.tree_leaves(tree["norm"]), jax.tree_util.tree_leaves(tree0["norm"])):
            if not np.array_equal(np.asarray(a), np.asarray(b)):
                raise checkpoint.CheckpointError(
                    f"{p}: its observation normaliser differs from {p0}'s (only snapshots of one run average)")
    # Summed in float64: the order of the files cannot change the float32 mean beyond its last bit.
    actor = jax.tree_util.tree_map(
        lambda *xs: (np.sum([np.asarray(x, np.float64) for x in xs], axis=0) / len(xs)).astype(np.float32),
        *[t["actor"] for t, _ in loaded])
    newest = max(range(len(paths)), key=lambda i: loaded[i][1].get("transitions") or 0)
    meta = {k: v for k, v in loaded[newest][1].items() if k != "eval"}
    meta["averaged_from"] = [{"file": p.name, "transitions": m.get("transitions")}
                             for p, (_, m) in zip(paths, loaded)]
    save_policy(out.parent, actor, tree0["norm"], meta, name=out.name)
    return meta


_APPLY_CACHE: dict = {}


def make_policy_apply(algo: str, action_scale: tuple):
    """Deterministic policy (pparams={'actor','norm'}, obs) -> env action; cached per (algo, scale)
    so evaluations reuse compiled code."""
    ck = (algo, tuple(float(x) for x in action_scale))
    if ck not in _APPLY_CACHE:
        scale = jnp.asarray(ck[1], jnp.float32)

        def apply(pparams, obs):
            x = pparams["norm"](obs)
            if algo == "td3":
                a = nets.det_actor_apply(pparams["actor"], x)
            else:
                a = nets.actor_act(jax.random.key(0), pparams["actor"], x, True)
            return nets.to_env_action(a, scale)

        _APPLY_CACHE[ck] = apply
    return _APPLY_CACHE[ck]
