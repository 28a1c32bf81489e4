"""Gymnasium adapters over the pure env core (`gtsjax.env.Env`): one car (`GtsEnv`, for
Stable-Baselines3, CleanRL and `gymnasium.utils.env_checker.check_env`) and a vector of N cars
stepped as one jitted array program (`GtsVectorEnv`).

    import gymnasium, gtsjax.env  # importing gtsjax.env registers the id
    env = gymnasium.make("gtsjax/Racing-v0", track="expressway")
    venv = gymnasium.make_vec("gtsjax/Racing-v0", num_envs=16, vectorization_mode="vector_entry_point")

Both hold the world's state and a JAX key between calls (Gymnasium's API is stateful); the
arithmetic is the core's `reset` / `step`, jitted once per adapter. Spaces, in the core's units:
observation Box(-inf, inf, (96,), float32) (Table I, unnormalised; layout in
`gtsjax.sensors.observation`), action Box([-max_steer, -1], [max_steer, 1], float32) =
(steering angle in rad, throttle/brake). Out-of-range actions are clipped and NaN/inf replaced by 0
by the core (counted in `info["n_nonfinite_actions"]`). Episodes are truncated after `max_steps`
steps of 0.1 s (never terminated: the paper's episodes end by time only).

Auto-reset: the vector env declares `AutoresetMode.SAME_STEP`: a finished car's observation is
already its fresh start (a new random start each time, drawn by the core), and the observation it
finished with is `info["final_obs"]`, masked by `info["_final_obs"]`. The single env returns the
finishing observation itself; call `reset()` after `terminated or truncated`, as Gymnasium asks.
Keys: `reset(seed=s)` seeds `self.np_random` and derives the JAX key from it, so the same seed
gives the same episode bit for bit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import gymnasium
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from gtsjax.env.rewards import RewardParams
from gtsjax.env.world import adapter_world
from gtsjax.sensors.observation import OBS_DIM

ENV_ID = "gtsjax/Racing-v0"
_LAP_KEYS = ("lap_time", "lap_wall_time")  # NaN in the core's info unless a lap ends this step


def _spaces(params):
    steer = float(params.vehicle.max_steer)
    obs = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
    act = spaces.Box(np.array([-steer, -1.0], np.float32), np.array([steer, 1.0], np.float32), dtype=np.float32)
    return obs, act


def _key_from(np_random: np.random.Generator) -> jax.Array:
    return jax.random.key(int(np_random.integers(0, 2**63 - 1)))


def _np_info(info: dict) -> dict:
    """Writable numpy copies (wrappers may write into them; jax's own buffers are read-only)."""
    return {k: np.array(v) for k, v in info.items()}


class _World:
    """What both adapters hold: the core, its params, its jitted reset / step (the same programs
    a user of `Env` compiles), the world's state and the JAX key between calls."""

    def __init__(self, track, num_envs, n_opponents, scenario, max_steps, substeps, reward, vehicle):
        self.core, self.params = adapter_world(track, num_envs, n_opponents, scenario, max_steps, substeps,
                                               reward, vehicle)
        self._reset, self._step = jax.jit(self.core.reset), jax.jit(self.core.step)
        self.key = self.state = None

    def reset(self, np_random: np.random.Generator, seeded: bool):
        """obs (G, 96) of fresh starts; the key drawn from np_random when seeded (or first)."""
        k, self.key = jax.random.split(_key_from(np_random) if seeded or self.key is None else self.key)
        self.state, obs = self._reset(k, self.params)
        return obs

    def step(self, who: str, action):
        """The core's step outputs as numpy: (obs, reward, terminated, truncated, info)."""
        if self.state is None:
            raise RuntimeError(f"{who}.step before reset(): call reset() first")
        a = np.asarray(action, np.float32).reshape(self.core.n_groups, 2)
        self.key, k = jax.random.split(self.key)
        self.state, obs, rew, term, trunc, info = self._step(k, self.state, jnp.asarray(a), self.params)
        info = _np_info(info)
        # per car, from the actions as given (the core counts them over the whole batch)
        info["n_nonfinite_actions"] = np.sum(~np.isfinite(a), -1)
        return np.array(obs), np.array(rew, np.float32), np.array(term), np.array(trunc), info


class GtsEnv(gymnasium.Env):
    """One learning car (plus `n_opponents` AI cars) on `track`; the core with n_sims = n_egos = 1."""

    metadata = {"render_modes": []}

    def __init__(self, track="expressway", n_opponents: int = 0, scenario: str = "stage1",
                 max_steps: int = 1000, substeps: int | None = None, reward: RewardParams | None = None,
                 vehicle=None):
        self.world = _World(track, 1, n_opponents, scenario, max_steps, substeps, reward, vehicle)
        self.observation_space, self.action_space = _spaces(self.world.params)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return np.array(self.world.reset(self.np_random, seed is not None)[0]), {}

    def step(self, action):
        obs, rew, term, trunc, info = self.world.step("GtsEnv", action)
        # car 0's values as Python scalars; a lap's entries only on the step that completes one
        # (the core writes NaN otherwise, as the vector env's masks say)
        car0 = {k: v[0] for k, v in info.items()}  # every entry is per car
        info = {k: (v.item() if v.ndim == 0 else v) for k, v in car0.items()
                if not (v.ndim == 0 and np.isnan(v))}
        final = info.pop("final_obs")
        done = bool(term[0] | trunc[0])
        # The observation the car finished in, not the core's fresh start (Gymnasium's contract).
        return (final if done else obs[0]), float(rew[0]), bool(term[0]), bool(trunc[0]), info


class GtsVectorEnv(VectorEnv):
    """`num_envs` learning cars (each with `n_opponents` AI cars in its own copy of the race),
    stepped together in one jitted call; SAME_STEP auto-reset with fresh random starts."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 16, track="expressway", n_opponents: int = 0,
                 scenario: str = "stage1", max_steps: int = 1000, substeps: int | None = None,
                 reward: RewardParams | None = None, vehicle=None):
        self.world = _World(track, num_envs, n_opponents, scenario, max_steps, substeps, reward, vehicle)
        self.num_envs = int(num_envs)
        self.single_observation_space, self.single_action_space = _spaces(self.world.params)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return np.array(self.world.reset(self.np_random, seed is not None)), {}

    def step(self, actions):
        obs, rew, term, trunc, info = self.world.step("GtsVectorEnv", actions)
        # Gymnasium's vector-info convention: every entry is per car, with its "_key" mask.
        done = term | trunc
        out = {}
        for k, v in info.items():
            if k == "final_obs":
                # as SyncVectorEnv gives it: an object array, each finished car's observation, None
                # for the others
                obj = np.empty(self.num_envs, dtype=object)
                for i in np.flatnonzero(done):
                    obj[i] = v[i]
                v = obj
                out["_final_obs"] = done
            else:
                # a lap's entries exist for the cars that completed one this step (NaN elsewhere)
                out["_" + k] = ~np.isnan(v) if k in _LAP_KEYS else np.ones(self.num_envs, bool)
            out[k] = v
        return obs, rew, term, trunc, out


gymnasium.register(id=ENV_ID, entry_point="gtsjax.env.gymnasium_env:GtsEnv",
                   vector_entry_point="gtsjax.env.gymnasium_env:GtsVectorEnv")
