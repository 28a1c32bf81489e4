"""The training program: SAC (or TD3) on the racing world, one compiled chunk at a time.

A chunk is one jitted `lax.scan` over world steps. In each step every ego acts (random actions
for the first `start_steps` transitions, then the policy), the world steps, the G transitions go
into the device-resident FIFO buffer, and `updates_per_step` gradient updates run. No host round
trip happens inside a chunk; between chunks the host logs, evaluates, saves and shows progress.

The whole training state (`TrainState`) is one pytree: learner, buffer, env state, normaliser,
RNG key and counters, so a checkpoint of it resumes bit-exactly.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from gtsjax.env import Env, EnvParams
from gtsjax.replay import buffer as rb
from gtsjax.rl import networks as nets
from gtsjax.rl.sac import SACConfig, sac_act, sac_init, sac_update_unjitted
from gtsjax.rl.td3 import TD3Config, td3_act, td3_init
from gtsjax.rl.td3 import td3_update_unjitted
from gtsjax.sensors.observation import OBS_DIM, ObsNormalizer
from gtsjax.vehicle import VehicleParams, audi_tt_cup


def run_vehicle(wall_friction: float | None = None) -> VehicleParams:
    """The car a run trains and is evaluated with: `audi_tt_cup`, with its `wall_friction` when set."""
    car = audi_tt_cup()
    return car if wall_friction is None else car.replace(wall_friction=jnp.float32(wall_friction))


def trained_vehicle(meta: dict) -> VehicleParams:
    """The car of the run that wrote a policy's or checkpoint's metadata `meta` (older runs: the
    default car)."""
    return run_vehicle((meta.get("config") or {}).get("wall_friction"))


# Every run before `TrainConfig.substeps` existed (session 12) stepped the physics 10 times.
LEGACY_SUBSTEPS = 10


def trained_substeps(meta: dict) -> int:
    """Physics substeps per step of the run that wrote a policy's or checkpoint's metadata `meta`:
    its config's `substeps`; a config without the field is from before it and ran 10; metadata
    without a config (not written by `train`) gets the env's default."""
    cfg = meta.get("config")
    if not isinstance(cfg, dict):
        return Env.substeps
    return int(cfg.get("substeps", LEGACY_SUBSTEPS))


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run. Presets: `PRESETS["paper"]` (Table III) and `PRESETS["cpu"]`."""

    algo: str = "sac"
    """'sac' or 'td3'."""
    n_sims: int = 4
    """Simulators (paper: 4)."""
    n_egos: int = 20
    """Learning cars per simulator (paper: 20)."""
    n_opponents: int = 1
    """Opponent slots per ego (0 for stage-1-only runs; 1 for the curriculum)."""
    hidden: tuple[int, ...] = (256, 256)
    """Actor / critic hidden layers (paper: 2 x 256 ReLU)."""
    lr: float = 1e-3
    """Learning rate (paper: 0.001)."""
    lr_end: float | None = None
    """SAC only: the actor's and critics' learning rate falls linearly from `lr` to this over
    `total_steps` transitions (None: constant, as in the paper)."""
    gamma: float = 0.99
    """Discount (paper: 0.99)."""
    batch_size: int = 4096
    """Mini-batch (paper: 4096)."""
    buffer_size: int = 1_000_000
    """FIFO replay capacity (paper: 1e6)."""
    start_steps: int = 40_000
    """Transitions with uniformly random actions before the policy acts (paper: 4e4)."""
    stage1_c_w: float = 0.005
    """c_w of Eq. (1) for stage-1 training without a curriculum (0.005: the paper's overtaking-stage
    weight, as it gives none for stage 1; a curriculum keeps the paper's weights)."""
    stage1_wall_margin: float = 0.0
    """Stage-1 training without a curriculum (like `stage1_c_w`, it builds the default stage;
    explicit `stages` carry their own `Stage.wall_margin`): Eq. (1)'s wall penalty also applies
    when the ego ends a step closer than this to a wall, m (0: contact only, the paper's; the
    observation and every evaluation metric keep the true contact)."""
    greedy_egos: int = 0
    """Learning cars that act with the deterministic policy (SAC: the mean action; TD3: without
    exploration noise) once the random start phase is over, so that the buffer also holds the
    states the evaluated policy visits (per-actor exploration levels, as in Ape-X). 0: every car
    explores (the paper)."""
    updates_per_step: int = 1
    """Gradient updates per world step (one world step = n_sims * n_egos transitions)."""
    n_step: int = 1
    """Rewards summed into each critic target before it bootstraps (`replay.sample_nstep`; 1: the
    one-step target of the paper's SAC and TD3)."""
    episode_steps: int = 1000
    """Episode length at 10 Hz (paper: 1000)."""
    chunk_steps: int = 250
    """World steps per compiled chunk (host logs between chunks)."""
    total_steps: int = 2_000_000
    """Total transitions (all egos together)."""
    eval_every_chunks: int = 4
    """Evaluate the deterministic policy every this many chunks (0: never)."""
    init_alpha: float = 1.0
    """SAC initial entropy temperature."""
    target_entropy: float | tuple[float, ...] | None = None
    """SAC entropy target of the temperature loss (None: -act_dim = -2, the usual choice); a tuple
    (steering, throttle/brake) gives each action its own temperature and target (SACConfig)."""
    tau: float = 0.005
    """Polyak rate."""
    reward_scale: float = 1.0
    """Reward multiplier inside the critic target."""
    matmul_dtype: str = "float32"
    """Products of the learner's wide layers in its updates: "float32", or "bfloat16" for mixed
    precision (bfloat16 operands; float32 accumulation, parameters and optimiser; faster on CPUs
    with AMX or AVX512-BF16, slower at batch 256 on one without, docs/benchmarks.md). Acting and evaluation
    stay float32."""
    norm_steps: int = 100
    """World steps of AI-driven (noisy) rollouts whose states fit the observation z-score."""
    wall_friction: float | None = None
    """Scrape friction of the wall contact (`VehicleParams.wall_friction`, every car's, opponents
    included) in training and its evaluations; None: the car's own (0.15, assumed;
    docs/model.md). An experiment's knob."""
    substeps: int = Env.substeps
    """Physics substeps per 0.1 s step (`Env.substeps`), recorded so that a resume, an evaluation
    and a recording of this run's policy step the physics as it was trained (runs saved before
    this field ran 10: `trained_substeps`)."""
    seed: int = 0

    @property
    def n_groups(self) -> int:
        return self.n_sims * self.n_egos

    def vehicle(self) -> VehicleParams:
        """The car of this run (`run_vehicle`)."""
        return run_vehicle(self.wall_friction)

    @property
    def lr_decay_updates(self) -> int:
        """Updates over which `lr` decays to `lr_end`: those of `total_steps` transitions (none
        during the random start phase; `updates_per_step` per world step of n_groups transitions)."""
        if self.lr_end is None:
            return 0
        return max(1, (self.total_steps - self.start_steps) // self.n_groups * self.updates_per_step)

    def learner_config(self):
        if self.algo != "sac" and self.lr_end is not None:
            raise ValueError("lr_end (a decaying learning rate) is implemented for SAC only")
        if self.algo == "sac":
            return SACConfig(hidden=self.hidden, lr=self.lr, gamma=self.gamma, tau=self.tau,
                             batch_size=self.batch_size, init_alpha=self.init_alpha,
                             reward_scale=self.reward_scale, target_entropy=self.target_entropy,
                             lr_end=self.lr_end, lr_decay_updates=self.lr_decay_updates,
                             matmul_dtype=self.matmul_dtype)
        if self.algo == "td3":
            return TD3Config(hidden=self.hidden, lr=self.lr, gamma=self.gamma, tau=self.tau,
                             batch_size=self.batch_size, reward_scale=self.reward_scale,
                             matmul_dtype=self.matmul_dtype)
        raise ValueError(f"algo must be 'sac' or 'td3', got {self.algo!r}")


PRESETS: dict[str, TrainConfig] = {
    # Table III exactly; updates_per_step is not in the paper (see docs/training.md).
    "paper": TrainConfig(),
    # Sized to learn quickly on 2 CPU cores: fewer cars and a smaller batch so that updates are
    # cheap, more updates per transition, a shorter random phase (docs/training.md).
    # The last five settings are the learning benchmark's best (docs/results.md): a 4x wall
    # weight, a lower entropy target, 4 of the 16 cars driving the noise-free policy, a 0.2 m
    # wall margin in the reward (0.3 m until 2026-12-17) and 3-step critic targets (one step
    # until 2026-12-25: with the axle-load cap it passed 1 seed of 4, 3-step targets all 4).
    "cpu": TrainConfig(n_sims=1, n_egos=16, n_opponents=0, batch_size=256, buffer_size=300_000,
                       start_steps=8_000, updates_per_step=2, chunk_steps=250,
                       total_steps=2_000_000, eval_every_chunks=4, init_alpha=0.2,
                       reward_scale=0.1, stage1_c_w=0.02, target_entropy=-4.0, greedy_egos=4,
                       stage1_wall_margin=0.2, n_step=3),
    # A tiny run for smoke tests.
    "smoke": TrainConfig(n_sims=1, n_egos=8, n_opponents=0, hidden=(64, 64), batch_size=128,
                         buffer_size=20_000, start_steps=800, updates_per_step=1, chunk_steps=50,
                         total_steps=4000, eval_every_chunks=0, episode_steps=200, norm_steps=20,
                         init_alpha=0.2, reward_scale=0.1),
}


@struct.dataclass
class TrainState:
    """Everything that a resumed run needs, bit for bit."""

    learner: Any
    buffer: rb.ReplayState
    env_state: Any
    obs: jax.Array  # (G, 96) raw observation of the current step
    norm: ObsNormalizer
    key: jax.Array  # raw uint32 key data (checkpoint-friendly)
    transitions: jax.Array  # () int32, transitions collected
    chunk: jax.Array  # () int32, chunks completed


def make_env(cfg: TrainConfig, track, driver=None) -> Env:
    kw = {} if driver is None else {"driver": driver}
    return Env.for_track(track, n_sims=cfg.n_sims, n_egos=cfg.n_egos, n_opponents=cfg.n_opponents,
                         substeps=cfg.substeps, **kw)


class Trainer:
    """Builds the compiled chunk for one (config, env). Holds no training state."""

    def __init__(self, cfg: TrainConfig, env: Env):
        self.cfg = cfg
        self.env = env
        self.lcfg = cfg.learner_config()
        if not (math.isfinite(cfg.stage1_wall_margin) and cfg.stage1_wall_margin >= 0):
            raise ValueError(f"stage1_wall_margin must be finite and >= 0 (m), got {cfg.stage1_wall_margin}")
        if cfg.wall_friction is not None and not cfg.wall_friction >= 0:
            raise ValueError(f"wall_friction must be >= 0 (or None), got {cfg.wall_friction}")
        if not (isinstance(cfg.n_step, int) and 1 <= cfg.n_step and (cfg.n_step - 1) * env.n_groups < cfg.buffer_size):
            raise ValueError(f"n_step must be an integer >= 1 whose look-ahead ((n_step - 1) x {env.n_groups} rows) "
                             f"fits the buffer of {cfg.buffer_size}, got {cfg.n_step!r}")
        if not 0 <= cfg.greedy_egos < env.n_groups:
            raise ValueError(f"greedy_egos must be in [0, {env.n_groups}) (the learning cars), got {cfg.greedy_egos}")
        self.scale = jnp.asarray(self.lcfg.action_scale, jnp.float32)
        if cfg.algo == "sac":
            self._init, self._update, self._act = sac_init, sac_update_unjitted, sac_act
        else:
            # the config's noise, not td3_act's default
            self._init, self._update = td3_init, td3_update_unjitted
            self._act = functools.partial(td3_act, noise=self.lcfg.exploration_noise)
        self.run_chunk = jax.jit(self._chunk, donate_argnums=(0,))

    # ------------------------------------------------------------------ init
    def init(self, key, params: EnvParams, norm_driver=None) -> TrainState:
        cfg = self.cfg
        k_learn, k_env, k_norm, k_run = jax.random.split(key, 4)
        learner = self._init(k_learn, self.lcfg, OBS_DIM, 2)
        buffer = rb.init(cfg.buffer_size, OBS_DIM, 2)
        norm = self.fit_normalizer(k_norm, params, norm_driver)
        env_state, obs = jax.jit(self.env.reset)(k_env, params)
        return TrainState(learner=learner, buffer=buffer, env_state=env_state, obs=obs, norm=norm,
                          key=jax.random.key_data(k_run), transitions=jnp.int32(0),
                          chunk=jnp.int32(0))

    def fit_normalizer(self, key, params: EnvParams, driver=None) -> ObsNormalizer:
        """z-score statistics from states sampled by a line-following driver with noisy actions
        (so the samples span the speeds and angles a racing policy sees)."""
        env = self.env
        driver = env.driver if driver is None else driver

        def body(carry, k):
            st, obs = carry
            k_d, k_n, k_s = jax.random.split(k, 3)
            act = driver(k_d, st, params)[:, 0]
            noise = jax.random.normal(k_n, act.shape) * jnp.array([0.1, 0.5])
            st, obs2, *_ = env.step(k_s, st, act + noise, params)
            return (st, obs2), obs2

        @jax.jit
        def collect(key):
            k0, k1 = jax.random.split(key)
            st, obs = env.reset(k0, params)
            _, samples = jax.lax.scan(body, (st, obs), jax.random.split(k1, self.cfg.norm_steps))
            return samples

        return ObsNormalizer.fit(collect(key))

    # ------------------------------------------------------------------ chunk
    def _chunk(self, ts: TrainState, params: EnvParams):
        cfg, env = self.cfg, self.env
        G = env.n_groups

        def update_many(learner, buffer, key):
            def one(carry, k):
                learner = carry
                k_s, k_u = jax.random.split(k)
                if cfg.n_step == 1:
                    b = rb.sample(k_s, buffer, cfg.batch_size)
                else:  # one add per world step writes G rows, car by car: the stride
                    b = rb.sample_nstep(k_s, buffer, cfg.batch_size, cfg.n_step, G, cfg.gamma)
                b = b.replace(obs=ts.norm(b.obs), next_obs=ts.norm(b.next_obs))
                learner, m = self._update(k_u, learner, b, self.lcfg)
                return learner, m["critic_loss"]

            learner, losses = jax.lax.scan(one, learner, jax.random.split(key, cfg.updates_per_step))
            return learner, jnp.mean(losses)

        def body(carry, _):
            learner, buffer, st, obs, key, n = carry
            key, k_pol, k_rand, k_env, k_upd = jax.random.split(key, 5)
            # The act functions take a traced (broadcasting) `deterministic`: one actor pass serves
            # the greedy cars (mean action) and the exploring ones.
            greedy = (jnp.arange(G) < cfg.greedy_egos)[:, None] if cfg.greedy_egos else False
            a_pol = self._act(k_pol, learner, ts.norm(obs), greedy)
            a_rand = jax.random.uniform(k_rand, (G, 2), minval=-1.0, maxval=1.0)
            a = jnp.where(n < cfg.start_steps, a_rand, a_pol)
            st, obs2, rew, term, trunc, info = env.step(k_env, st, nets.to_env_action(a, self.scale), params)
            buffer = rb.add(buffer, rb.Transition(obs=obs, action=a, reward=rew,
                                                   next_obs=info["final_obs"], terminated=term,
                                                   truncated=trunc))
            n = n + G
            # n-step targets also need every sampled first row's n - 1 successors written
            ready = (buffer.size >= max(cfg.batch_size, (cfg.n_step - 1) * G + 1)) & (n >= cfg.start_steps)
            learner, closs = jax.lax.cond(
                ready, lambda l: update_many(l, buffer, k_upd), lambda l: (l, jnp.float32(jnp.nan)),
                learner)
            m = {"reward": jnp.mean(rew), "speed": jnp.mean(info["speed"]),
                 "wall": jnp.mean(info["rho_w"]), "lap_time": jnp.nanmin(info["lap_time"]),
                 "laps": jnp.sum(jnp.isfinite(info["lap_time"])), "critic_loss": closs}
            return (learner, buffer, st, obs2, key, n), m

        key = jax.random.wrap_key_data(ts.key)
        carry = (ts.learner, ts.buffer, ts.env_state, ts.obs, key, ts.transitions)
        (learner, buffer, st, obs, key, n), m = jax.lax.scan(body, carry, None, length=cfg.chunk_steps)
        ts = ts.replace(learner=learner, buffer=buffer, env_state=st, obs=obs,
                        key=jax.random.key_data(key), transitions=n, chunk=ts.chunk + 1)
        metrics = {
            "reward": jnp.mean(m["reward"]), "speed_kmh": 3.6 * jnp.mean(m["speed"]),
            "wall_frac": jnp.mean(m["wall"]), "laps": jnp.sum(m["laps"]),
            "best_lap_s": jnp.nanmin(jnp.where(m["laps"] > 0, m["lap_time"], jnp.nan)),
            "critic_loss": jnp.nanmean(m["critic_loss"]),
        }
        if cfg.algo == "sac":
            # The temperature on each action's log-probability at the chunk's end (equal when one
            # summed target serves both actions).
            alpha = jnp.broadcast_to(jnp.exp(learner.log_alpha), (2,))
            metrics["alpha_steer"], metrics["alpha_throttle"] = alpha[0], alpha[1]
        return ts, metrics

    def reset_exploration(self, learner, key_data):
        """Curriculum switch: SAC's temperature and log-std head re-initialised; TD3 unchanged
        (its exploration noise is a fixed hyper-parameter)."""
        if self.cfg.algo != "sac":
            return learner
        from gtsjax.rl.sac import reset_exploration

        key = jax.random.fold_in(jax.random.wrap_key_data(key_data), 17)
        return reset_exploration(learner, self.lcfg, key)

    # ------------------------------------------------------------------ policy
    def policy_fn(self):
        """(actor_params, norm, obs) -> env action, deterministic."""
        act, scale = self._act, self.scale

        def pol(actor_params, norm, obs):
            a = act(jax.random.key(0), actor_params, norm(obs), True)
            return nets.to_env_action(a, scale)

        return pol

