"""TD3 (Fujimoto et al. 2018) on the same MLPs and replay buffer as SAC.

Clipped double Q (min over the twin target critics), target policy smoothing
a' = clip(mu'(s') + clip(N(0, policy_noise), -noise_clip, noise_clip), -1, 1), and a delayed actor
and target update every `policy_delay` critic updates. Actions are in policy units [-1, 1].
Same signatures as SAC: `td3_update(key, state, batch, config)`, `td3_act(key, state, obs, deterministic)`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from gtsjax.replay.buffer import Transition, bootstrap_discount, check_learner_batch
from gtsjax.rl import networks as nets
from gtsjax.rl.chunks import check_grad_chunk, grad_chunks, mean_value_and_grad
from gtsjax.rl.sac import finite_step


@dataclasses.dataclass(frozen=True)
class TD3Config:
    """TD3 hyper-parameters (hashable: pass as a static argument)."""

    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of actor and critics."""
    lr: float = 1e-3
    """Adam learning rate of actor and critics."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak rate of the target networks (applied on delayed steps)."""
    batch_size: int = 4096
    """Mini-batch size; used by the trainer when sampling."""
    policy_noise: float = 0.2
    """Std of the target policy smoothing noise (policy units)."""
    noise_clip: float = 0.5
    """The smoothing noise is clipped to [-noise_clip, noise_clip]."""
    policy_delay: int = 2
    """Actor and target networks are updated every `policy_delay` critic updates."""
    exploration_noise: float = 0.1
    """Std of the Gaussian noise `td3_act` adds when not deterministic."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this inside the critic target."""
    action_scale: tuple[float, ...] = nets.GTS_ACTION_SCALE
    """Policy units -> env units per action component."""
    matmul_dtype: str = "float32"
    """Products of the update's wide layers: "float32" or "bfloat16" (mixed precision, as
    `SACConfig.matmul_dtype`). Acting is always float32."""
    grad_chunk: int | None = None
    """Rows per chunk of the critic's and the actor's losses and gradients (as
    `SACConfig.grad_chunk`: a larger batch in equal chunks in a `lax.scan`, gradients averaged;
    None: 1,024 rows on a CPU backend, one pass on others; 0: one pass)."""

    def __post_init__(self):
        nets.check_matmul_dtype("TD3Config.matmul_dtype", self.matmul_dtype)
        check_grad_chunk("TD3Config.grad_chunk", self.grad_chunk)


@struct.dataclass
class TD3State:
    actor_params: Any
    target_actor_params: Any
    critic_params: Any
    target_critic_params: Any
    actor_opt_state: Any
    critic_opt_state: Any
    step: jax.Array  # () int32, applied critic updates
    n_skipped_updates: jax.Array  # () int32


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def td3_init(key: jax.Array, config: TD3Config, obs_dim: int, act_dim: int) -> TD3State:
    ka, kc = jax.random.split(key)
    actor = nets.det_actor_init(ka, obs_dim, act_dim, config.hidden)
    critic = nets.critic_init(kc, obs_dim, act_dim, config.hidden, 2)
    opt = optax.adam(config.lr)
    return TD3State(
        actor_params=actor, target_actor_params=jax.tree.map(jnp.copy, actor),
        critic_params=critic, target_critic_params=jax.tree.map(jnp.copy, critic),
        actor_opt_state=opt.init(actor), critic_opt_state=opt.init(critic),
        step=jnp.zeros((), jnp.int32), n_skipped_updates=jnp.zeros((), jnp.int32),
    )


def target_action(key: jax.Array | None, target_actor_params, next_obs: jax.Array, config: TD3Config,
                  z: jax.Array | None = None) -> jax.Array:
    """Smoothed target action clip(mu'(s') + clip(eps, -c, c), -1, 1), eps = policy_noise * z,
    z ~ N(0, 1) drawn from key (..., act_dim) unless given."""
    mu = nets.det_actor_apply(target_actor_params, next_obs, config.matmul_dtype)
    if z is None:
        z = jax.random.normal(key, mu.shape, mu.dtype)
    eps = config.policy_noise * z
    return jnp.clip(mu + jnp.clip(eps, -config.noise_clip, config.noise_clip), -1.0, 1.0)


def critic_target(key, target_actor_params, target_critic_params, batch: Transition, config: TD3Config,
                  z: jax.Array | None = None):
    """r * reward_scale + gamma * (1 - terminated) * min_j Q'_j(s', a'~) (gamma: `batch.discount`
    where the batch carries one, an n-step batch's gamma^m); z: the smoothing noise's
    standard normal draw (B, act_dim), default `jax.random.normal(key, (B, act_dim))`."""
    a = target_action(key, target_actor_params, batch.next_obs, config, z)
    q = jnp.min(nets.critic_apply(target_critic_params, batch.next_obs, a, config.matmul_dtype), axis=0)
    mask = 1.0 - batch.terminated.astype(jnp.float32)
    return jax.lax.stop_gradient(config.reward_scale * batch.reward + bootstrap_discount(batch, config.gamma) * mask * q)


def _td3_update(key: jax.Array, state: TD3State, batch: Transition, config: TD3Config):
    check_learner_batch(batch, state.actor_params["torso"]["layers"][0]["w"].shape[0],
                        state.actor_params["out"]["w"].shape[1], "td3_update")
    opt = optax.adam(config.lr)
    b, act_dim = batch.action.shape
    n = grad_chunks(b, config.grad_chunk)
    # The smoothing noise of the whole batch, drawn as `target_action(key, ...)` would: a chunk
    # takes its rows' draws, so chunked and one-pass updates see the same targets.
    z = jax.random.normal(key, (b, act_dim), jnp.float32)

    def critic_loss(cp, rows):
        rows_batch, rows_z = rows
        y = critic_target(None, state.target_actor_params, state.target_critic_params, rows_batch, config, rows_z)
        q = nets.critic_apply(cp, rows_batch.obs, rows_batch.action, config.matmul_dtype)
        return jnp.sum(jnp.mean(0.5 * (q - y[None]) ** 2, axis=-1)), jnp.mean(q)

    (lc, q_mean), g = mean_value_and_grad(critic_loss, state.critic_params, (batch, z), n)
    # The critics' Adam step comes before the guard: the delayed actor's gradient is taken at the
    # updated critics, and the guard needs that gradient.
    upd, critic_os = opt.update(g, state.critic_opt_state, state.critic_params)
    critic_p = optax.apply_updates(state.critic_params, upd)
    delayed = (state.step + 1) % config.policy_delay == 0

    def actor_loss(ap, obs):
        a = nets.det_actor_apply(ap, obs, config.matmul_dtype)
        return -jnp.mean(nets.critic_apply(critic_p, obs, a, config.matmul_dtype)[0]), ()  # Q1 only, as in TD3

    # The same one-reduction guard as SAC (`finite_step`): finite losses and squared gradients;
    # the actor's checked only on the steps that take its gradient.
    def actor_grads(_):
        (la, _), ga = mean_value_and_grad(actor_loss, state.actor_params, batch.obs, n)
        return la, ga, finite_step(la, ga)

    def no_actor_grads(_):
        return jnp.float32(jnp.nan), jax.tree.map(jnp.zeros_like, state.actor_params), jnp.bool_(True)

    la, ga, actor_ok = jax.lax.cond(delayed, actor_grads, no_actor_grads, None)
    ok = finite_step(lc, g) & actor_ok

    def apply(st):
        new = st.replace(critic_params=critic_p, critic_opt_state=critic_os, step=st.step + 1)

        def actor_step(st):
            u, aos = opt.update(ga, st.actor_opt_state, st.actor_params)
            ap = optax.apply_updates(st.actor_params, u)
            return st.replace(actor_params=ap, actor_opt_state=aos,
                              target_actor_params=optax.incremental_update(ap, st.target_actor_params, config.tau),
                              target_critic_params=optax.incremental_update(critic_p, st.target_critic_params,
                                                                            config.tau))

        return jax.lax.cond(delayed, actor_step, lambda st: st, new)

    # The updates inside the branch, not both states built and one selected: the kept state is
    # then the input itself, as in SAC's guard (at batch 256: 129 copy ops in the compiled HLO, now 55).
    out = jax.lax.cond(ok, apply, lambda st: st, state)
    out = out.replace(n_skipped_updates=state.n_skipped_updates + (~ok).astype(jnp.int32))
    return out, {"critic_loss": lc, "actor_loss": la, "q_mean": q_mean, "skipped": ~ok, "actor_updated": delayed}


#: td3_update(key, state, batch, config) -> (state, metrics); `config` static.
td3_update = jax.jit(_td3_update, static_argnames=("config",))
td3_update_unjitted = _td3_update


@jax.jit
def td3_act(key: jax.Array, state_or_actor_params, obs: jax.Array, deterministic, noise: float = 0.1) -> jax.Array:
    """mu(obs) if deterministic, else clip(mu(obs) + N(0, noise^2), -1, 1); policy units."""
    p = state_or_actor_params.actor_params if isinstance(state_or_actor_params, TD3State) else state_or_actor_params
    mu = nets.det_actor_apply(p, obs)
    eps = noise * jax.random.normal(key, mu.shape, mu.dtype)
    return jnp.where(deterministic, mu, jnp.clip(mu + eps, -1.0, 1.0))
