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
    for field in ("algo", "hidden", "action_scale"):
        if field not in meta:
            raise checkpoint.CheckpointError(f"{path}: metadata lacks the field {field!r}")
    tree = checkpoint.restore(path, _template(meta))
    return make_policy_apply(meta["algo"], tuple(meta["action_scale"])), tree, meta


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
