"""brax adapter over the pure env core (`gtsjax.env.Env`): one learning car (plus `n_opponents`
AI cars) as a `brax.envs.base.Env`, so brax's trainers and wrappers run on our simulator.

    from gtsjax.env.brax_env import BraxEnv       # needs the `brax` extra: pip install -e '.[brax]'
    from brax.training.agents.sac import train as brax_sac
    env = BraxEnv(track="expressway")
    make_policy, params, metrics = brax_sac.train(environment=env, num_timesteps=..., episode_length=1000, ...)

brax vmaps the env over its batch (`brax.envs.training.wrap`); one adapter instance is one group
of the core (n_sims = n_egos = 1). Its step is the core's `Env.transition` (no reset inside):
brax's `EpisodeWrapper` truncates at `episode_length`, and brax's `AutoResetWrapper` restores the
state saved at reset, so with brax's default wrapping every episode of one env starts where that
env first did. `wrap_fresh_starts` (pass `wrap_env_fn=wrap_fresh_starts` to brax's trainers)
swaps in `FreshStartWrapper`, which draws a fresh random start for each new episode, the core's
rule. Episodes end by time only (`done` is 1 only at brax's time limit, with
`info["truncation"]` = 1).

Units and spaces: observation (96,) float32, unnormalised (Table I; `gtsjax.sensors.observation`).
Action (2,) in brax's [-1, 1]: (steering / max_steer, throttle-brake); the adapter multiplies the
first by the car's `max_steer` (rad) before the core, which clips and replaces NaN/inf by 0.
`state.pipeline_state` is the core's `WorldState` (all dynamic state, as AutoResetWrapper needs);
`state.info["rng"]` the key for the opponents' draws and `FreshStartWrapper`'s starts. `state.metrics` are additive per step, so
brax's episode sums mean something: `progress_m` (centre-line progress, m), `wall_contact` and
`car_contact` (1 in a step with contact), `laps_completed`.

The parameters (`EnvParams`) are constants of the adapter: brax's API has none, so a curriculum
stage or a sweep point is a new `BraxEnv` (and a new compile), unlike in the core.
"""

from __future__ import annotations

import contextlib
import sys

import jax
import jax.numpy as jnp
import numpy as np


def quiet_stdout():
    """Send what importing brax prints to stderr: mujoco's mjx prints "Failed to import warp" on
    stdout, which would corrupt the JSON a script prints there (`gtsjax bench sac --json`,
    benchmarks/brax_sac_learning.py)."""
    return contextlib.redirect_stdout(sys.stderr)


try:
    with quiet_stdout():
        from brax.envs.base import Env as _BraxBase
        from brax.envs.base import State, Wrapper
        from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper
except ImportError as e:  # one clear line instead of a bare traceback deep in brax
    raise ImportError("gtsjax.env.brax_env needs brax: pip install -e '.[brax]' in the gtsjax checkout "
                      f"(brax==0.14.2, mujoco==3.3.7, mujoco-mjx==3.3.7); import failed: {e}") from e

from gtsjax.env.rewards import RewardParams
from gtsjax.env.world import adapter_world
from gtsjax.sensors.observation import OBS_DIM

NEVER = np.iinfo(np.int32).max  # the core's own time limit, off: brax's EpisodeWrapper owns episodes
METRICS = ("progress_m", "wall_contact", "car_contact", "laps_completed")


def brax_compat() -> None:
    """Give jax 0.10 back `jax.device_put_replicated`, which brax 0.14's trainers still call (brax
    issue 671; removed from jax). Adds the name only where it is missing; idempotent."""
    if hasattr(jax, "device_put_replicated"):
        return

    def device_put_replicated(x, devices):
        # as jax's was: a leading axis of len(devices), one copy on each device
        mesh = jax.sharding.Mesh(np.asarray(devices), ("d",))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
        return jax.tree.map(
            lambda a: jax.device_put(jnp.broadcast_to(jnp.asarray(a), (len(devices),) + jnp.shape(a)), sharding), x)

    jax.device_put_replicated = device_put_replicated


brax_compat()


class BraxEnv(_BraxBase):
    """One group of the core (1 learning car + `n_opponents` AI cars) as a brax env."""

    def __init__(self, track="expressway", n_opponents: int = 0, scenario: str = "stage1",
                 substeps: int | None = None, reward: RewardParams | None = None, vehicle=None):
        # the same world the Gymnasium adapters build, one group, the core's time limit off
        self.core, self.params = adapter_world(track, 1, n_opponents, scenario, NEVER, substeps, reward, vehicle)
        self._act_scale = jnp.array([self.params.vehicle.max_steer, 1.0], jnp.float32)

    @property
    def observation_size(self) -> int:
        return OBS_DIM

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "gtsjax"

    def reset(self, rng: jax.Array) -> State:
        """A fresh random start drawn from `rng` (brax's raw uint32 key, shape (2,))."""
        k_start, k_next = jax.random.split(rng)
        world, obs = self.core.reset(k_start, self.params)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=world, obs=obs[0], reward=zero, done=zero,
                     metrics={m: zero for m in METRICS}, info={"rng": k_next})

    def step(self, state: State, action: jax.Array) -> State:
        """One 0.1 s step; action (2,) in [-1, 1]."""
        rng, k = jax.random.split(state.info["rng"])
        a = jnp.reshape(action, (1, 2)) * self._act_scale
        world, obs, reward, terminated, _, info = self.core.transition(k, state.pipeline_state, a, self.params)
        # keep any key a wrapper added (brax's EvalWrapper adds "reward" at reset)
        metrics = {**state.metrics, "progress_m": info["progress"][0], "wall_contact": info["rho_w"][0],
                   "car_contact": info["rho_c"][0],
                   "laps_completed": jnp.isfinite(info["lap_time"][0]).astype(jnp.float32)}
        return state.replace(pipeline_state=world, obs=obs[0], reward=reward[0],
                             done=terminated[0].astype(jnp.float32), metrics=metrics,
                             info={**state.info, "rng": rng})


class FreshStartWrapper(Wrapper):
    """brax's `AutoResetWrapper`, but a finished env gets a fresh random start (the core's rule)
    instead of the one it drew at reset. Wraps the batched env (outside `VmapWrapper`), so the
    reset is one `lax.cond` for the batch, taken only on a step where some env is done."""

    def step(self, state: State, action: jax.Array) -> State:
        if "steps" in state.info:  # EpisodeWrapper's counter restarts with the episode (a new
            # dict: the caller's state stays as it was)
            state = state.replace(info={**state.info, "steps": jnp.where(state.done, 0, state.info["steps"])})
        state = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)
        keys = jax.vmap(jax.random.split)(state.info["rng"])  # (B, 2, key): next, start
        base = self.env.unwrapped

        def fresh(st):
            new = jax.vmap(base.reset)(keys[:, 1])
            d = st.done > 0
            pick = lambda f, o: jnp.where(d.reshape(d.shape + (1,) * (f.ndim - 1)), f, o)
            return jax.tree.map(pick, new.pipeline_state, st.pipeline_state), pick(new.obs, st.obs)

        world, obs = jax.lax.cond(jnp.any(state.done > 0), fresh,
                                  lambda st: (st.pipeline_state, st.obs), state)
        return state.replace(pipeline_state=world, obs=obs, info={**state.info, "rng": keys[:, 0]})


def wrap_fresh_starts(env: BraxEnv, episode_length: int = 1000, action_repeat: int = 1,
                      randomization_fn=None) -> Wrapper:
    """`brax.envs.training.wrap` with `FreshStartWrapper` in place of `AutoResetWrapper`; pass
    it to brax's trainers as `wrap_env_fn=wrap_fresh_starts` (their evaluation env too)."""
    if randomization_fn is not None:
        raise ValueError("wrap_fresh_starts: brax's domain randomisation (randomization_fn) "
                         "needs a brax System; BraxEnv has none")
    return FreshStartWrapper(EpisodeWrapper(VmapWrapper(env), episode_length, action_repeat))
