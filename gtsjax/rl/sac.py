"""Soft Actor-Critic (Haarnoja et al. 2018, automatic temperature) as pure functions over a pytree.

Defaults follow Table III of Song et al. (ICRA 2021): 2 x [256, ReLU] MLPs, mini-batch 4096,
learning rate 1e-3, gamma 0.99; replay 1e6 and 4e4 start steps live with the trainer.

One `sac_update` is one jitted function that computes the critic, actor and temperature losses and
gradients from the same pre-update parameters in one pass (a simultaneous update; brax and CleanRL
run them one after another) and then applies Adam and the Polyak target update; a batch larger than
`SACConfig.grad_chunk` rows is computed in chunks whose gradients are averaged (`loss_and_grads`).
Actions are in policy units [-1, 1]; `gtsjax.rl.networks.to_env_action(a, config.action_scale)` maps
them to env units.

Bootstrapping: target = r + gamma * (1 - terminated) * (min_j Q'_j(s', a') - alpha * log pi(a'|s')),
a' ~ pi(.|s'). Truncated transitions still bootstrap (truncation only ends the episode). An n-step
batch (`replay.sample_nstep`) carries its own `discount` = gamma^m in place of gamma.

Temperature: one alpha for the summed log-probability (Haarnoja et al.; the default), or, with a
tuple `target_entropy`, one alpha_i per action component with its own target H_i: every
`alpha log pi` above becomes sum_i alpha_i log pi_i, which is exact because the tanh-squashed
diagonal Gaussian factorises over the components (an extension, not the paper's SAC; why it is
offered: docs/results.md, a saturated throttle spends the summed target that the steering needs).

Non-finite guard: if any loss or the sum of squared gradients is not finite (`finite_step`: then
every new parameter and Adam moment is finite too), the whole state is kept as it was, except
`n_skipped_updates` + 1 (`step` is not advanced).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from gtsjax.replay.buffer import Transition, bootstrap_discount, check_learner_batch
from gtsjax.rl import networks as nets
from gtsjax.rl.chunks import check_grad_chunk, grad_chunks, mean_value_and_grad


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """SAC hyper-parameters (hashable: pass as a static argument)."""

    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of actor and critics (paper: 2 x 256 ReLU)."""
    lr: float = 1e-3
    """Adam learning rate of actor and critics (paper: 0.001)."""
    alpha_lr: float | None = None
    """Adam learning rate of log_alpha; None means `lr`."""
    lr_end: float | None = None
    """With `lr_decay_updates` > 0: the actor's and critics' learning rate falls linearly from `lr`
    to `lr_end` over that many applied updates and then stays there (the temperature's does not)."""
    lr_decay_updates: int = 0
    """Length of the linear decay in applied updates; 0 keeps `lr` constant."""
    gamma: float = 0.99
    """Discount factor (paper: 0.99)."""
    tau: float = 0.005
    """Polyak rate of the target critics: target <- (1 - tau) target + tau online."""
    batch_size: int = 4096
    """Mini-batch size (paper: 4096); used by the trainer when sampling, not inside the update."""
    target_entropy: float | tuple[float, ...] | None = None
    """Entropy target of the temperature loss; None means -act_dim. A tuple (one per action
    component) gives each component its own temperature and target (module docstring)."""
    init_alpha: float = 1.0
    """Initial entropy temperature (also what `reset_exploration` returns to)."""
    learn_alpha: bool = True
    """Tune alpha automatically; False keeps it at init_alpha."""
    n_critics: int = 2
    """Critic ensemble size; the target takes the minimum over the ensemble."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this inside the critic target."""
    action_scale: tuple[float, ...] = nets.GTS_ACTION_SCALE
    """Policy units -> env units per action component ([steer rad, throttle/brake])."""
    matmul_dtype: str = "float32"
    """Products of the update's wide layers: "float32", or "bfloat16" for mixed precision
    (bfloat16 operands, float32 accumulation; `gtsjax.rl.networks.matmul`). Acting is always float32."""
    grad_chunk: int | None = None
    """Rows per chunk of the losses and gradients: a larger mini-batch is split into
    `chunks.grad_chunks` equal chunks, run one after another in a `lax.scan`, and their gradients
    averaged: the same gradient as one pass (to float rounding; the same noise draws), with ~4x
    smaller temporaries (batch 4096 on the 2-core CPU, one update per call: 1.28-1.40x the
    updates/s of one pass; in a scan of updates about the same; `gtsjax.rl.chunks`). None: 1,024
    rows on a CPU backend, one pass on others (`chunks.resolve_grad_chunk`); 0: one pass."""

    def __post_init__(self):
        # A list (e.g. from a config.json) means per-action targets too, and must stay hashable.
        if isinstance(self.target_entropy, list):
            object.__setattr__(self, "target_entropy", tuple(self.target_entropy))
        nets.check_matmul_dtype("SACConfig.matmul_dtype", self.matmul_dtype)
        check_grad_chunk("SACConfig.grad_chunk", self.grad_chunk)


@struct.dataclass
class SACState:
    """Everything a SAC learner needs to continue bit-identically (with the replay buffer and key)."""

    actor_params: Any
    critic_params: Any
    target_critic_params: Any
    actor_opt_state: Any
    critic_opt_state: Any
    log_alpha: jax.Array  # () float32, or (act_dim,) with a per-action target_entropy
    alpha_opt_state: Any
    step: jax.Array  # () int32, applied updates
    n_skipped_updates: jax.Array  # () int32, updates rejected as non-finite


def _exploration_labels(actor_params):
    return {k: jax.tree.map(lambda _: "exploration" if k == "log_std" else "policy", v)
            for k, v in actor_params.items()}


def _optimizers(config: SACConfig):
    alpha_lr = config.lr if config.alpha_lr is None else config.alpha_lr
    # The actor's log_std head has its own Adam (own step count), so that re-initialising it
    # between curriculum stages gives it a fresh Adam: with one shared count, zeroed moments under
    # a large count skip the bias correction and the new head's first steps reach ~6x lr.
    actor = optax.multi_transform({"policy": optax.adam(config.lr), "exploration": optax.adam(config.lr)},
                                  _exploration_labels)
    return actor, optax.adam(config.lr), optax.adam(alpha_lr)


def legacy_actor_opt_state(actor_params, config: SACConfig):
    """The actor's optimiser state as saved before its two Adam groups (one `optax.adam` over the
    whole actor): the template `upgrade_actor_opt_state` restores an older checkpoint into."""
    return optax.adam(config.lr).init(actor_params)


def upgrade_actor_opt_state(old, actor_params, config: SACConfig):
    """A one-group actor Adam state (`legacy_actor_opt_state`'s layout) as the two-group state:
    each group gets the shared count and its own leaves' moments, so a resumed older run takes
    exactly the steps the old optimiser would have taken until its next exploration reset."""
    adam_old = old[0]
    labels = _exploration_labels(actor_params)
    state = _optimizers(config)[0].init(actor_params)
    inner = {}
    for group, masked in state.inner_states.items():
        pick = lambda tree, g=group: jax.tree.map(lambda lab, x: x if lab == g else optax.MaskedNode(), labels, tree)
        # a copy each: one buffer in two leaves cannot be donated (the training chunk donates its state)
        adam = masked.inner_state[0]._replace(count=jnp.array(adam_old.count, copy=True), mu=pick(adam_old.mu),
                                              nu=pick(adam_old.nu))
        inner[group] = masked._replace(inner_state=(adam, *masked.inner_state[1:]))
    new = state._replace(inner_states=inner)
    if jax.tree.structure(new) != jax.tree.structure(state):  # optax changed its masked layout
        raise ValueError("upgrade_actor_opt_state: the converted state does not have the optimiser's layout")
    return new


def _lr_decays(config: SACConfig) -> bool:
    return config.lr_decay_updates > 0 and config.lr_end is not None


def lr_factor(step: jax.Array, config: SACConfig) -> jax.Array:
    """() float32: the actor's and critics' learning rate at `step` applied updates, over `config.lr`."""
    if not _lr_decays(config):
        return jnp.float32(1.0)
    done = jnp.minimum(step.astype(jnp.float32) / config.lr_decay_updates, 1.0)
    return 1.0 - (1.0 - config.lr_end / config.lr) * done


def _decayed(updates, step, config: SACConfig):
    # Adam's update is linear in its learning rate, so scaling the step of adam(lr) is adam(lr * f);
    # the optimiser state keeps the layout of a constant-rate run (checkpoints stay compatible).
    if not _lr_decays(config):
        return updates
    f = lr_factor(step, config)
    return jax.tree.map(lambda u: u * f, updates)


def per_action_temperature(config: SACConfig) -> bool:
    """True when `config.target_entropy` is a tuple: one temperature per action component."""
    return isinstance(config.target_entropy, tuple)


def _target_entropy(config: SACConfig, act_dim: int):
    if config.target_entropy is None:
        return float(-act_dim)
    if per_action_temperature(config):
        return jnp.asarray(config.target_entropy, jnp.float32)
    return float(config.target_entropy)


def _log_alpha_shape(config: SACConfig, act_dim: int) -> tuple[int, ...]:
    return (act_dim,) if per_action_temperature(config) else ()


def _initial_log_alpha(config: SACConfig, act_dim: int) -> jax.Array:
    return jnp.full(_log_alpha_shape(config, act_dim), math.log(config.init_alpha), jnp.float32)


def _sample_with_entropy_term(key: jax.Array | None, actor_params, obs: jax.Array, alpha, config: SACConfig,
                              eps: jax.Array | None = None):
    """(a, log_prob, alpha log pi(a|s)): a ~ pi(s) (..., act_dim); log_prob (...) summed over the
    components, or (..., act_dim) with per-action temperatures; the weighted term is (...).
    eps: the standard normal draw (..., act_dim) to use instead of one from key."""
    if per_action_temperature(config):
        a, logp = nets.actor_sample_per_action(key, actor_params, obs, config.matmul_dtype, eps)
        return a, logp, jnp.sum(alpha * logp, axis=-1)
    a, logp = nets.actor_sample(key, actor_params, obs, config.matmul_dtype, eps)
    return a, logp, alpha * logp


def sac_init(key: jax.Array, config: SACConfig, obs_dim: int, act_dim: int) -> SACState:
    """Fresh parameters, target critics equal to the critics, Adam states, log_alpha = log(init_alpha)."""
    if len(config.action_scale) != act_dim:
        raise ValueError(f"sac_init: config.action_scale has {len(config.action_scale)} entries, act_dim is {act_dim}")
    if per_action_temperature(config) and len(config.target_entropy) != act_dim:
        raise ValueError(f"sac_init: config.target_entropy has {len(config.target_entropy)} entries (one per "
                         f"action component), act_dim is {act_dim}")
    return _sac_init(key, config, obs_dim, act_dim)


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def _sac_init(key: jax.Array, config: SACConfig, obs_dim: int, act_dim: int) -> SACState:
    ka, kc = jax.random.split(key)
    actor = nets.actor_init(ka, obs_dim, act_dim, config.hidden)
    critic = nets.critic_init(kc, obs_dim, act_dim, config.hidden, config.n_critics)
    opt_a, opt_c, opt_al = _optimizers(config)
    log_alpha = _initial_log_alpha(config, act_dim)
    return SACState(
        actor_params=actor,
        critic_params=critic,
        target_critic_params=jax.tree.map(jnp.copy, critic),
        actor_opt_state=opt_a.init(actor),
        critic_opt_state=opt_c.init(critic),
        log_alpha=log_alpha,
        alpha_opt_state=opt_al.init(log_alpha),
        step=jnp.zeros((), jnp.int32),
        n_skipped_updates=jnp.zeros((), jnp.int32),
    )


def _check_batch(state: SACState, batch: Transition, config: SACConfig) -> None:
    obs_dim = state.actor_params["torso"]["layers"][0]["w"].shape[0]
    act_dim = state.actor_params["mean"]["w"].shape[1]
    check_learner_batch(batch, obs_dim, act_dim, "sac_update")
    want = _log_alpha_shape(config, act_dim)
    if tuple(state.log_alpha.shape) != want:
        # A scalar temperature with per-action targets would silently act as one summed target.
        raise ValueError(f"sac_update: state.log_alpha has shape {tuple(state.log_alpha.shape)}, config.target_entropy "
                         f"{config.target_entropy!r} needs {want}")


def critic_target(
    key: jax.Array | None, actor_params, target_critic_params, alpha, batch: Transition, config: SACConfig,
    eps: jax.Array | None = None,
) -> jax.Array:
    """r * reward_scale + gamma * (1 - terminated) * (min_j Q'_j(s', a') - alpha log pi(a'|s')), a' ~ pi(s')
    (gamma: `batch.discount` where the batch carries one, an n-step batch's gamma^m).

    alpha: () or, with per-action temperatures, (act_dim,). eps (B, act_dim): the noise of a'
    (default `jax.random.normal(key, (B, act_dim))`)."""
    next_a, _, ent_term = _sample_with_entropy_term(key, actor_params, batch.next_obs, alpha, config, eps)
    q_next = jnp.min(nets.critic_apply(target_critic_params, batch.next_obs, next_a, config.matmul_dtype), axis=0)
    mask = 1.0 - batch.terminated.astype(jnp.float32)
    y = config.reward_scale * batch.reward + bootstrap_discount(batch, config.gamma) * mask * (q_next - ent_term)
    return jax.lax.stop_gradient(y)


def sac_noise(key: jax.Array, batch_size: int, act_dim: int) -> tuple[jax.Array, jax.Array]:
    """The standard normal draws of one update, (eps_next, eps_pi), each (batch_size, act_dim):
    the noise of a' ~ pi(s') in the critic target and of a~ ~ pi(s) in the actor loss."""
    k_next, k_pi = jax.random.split(key)
    return (jax.random.normal(k_next, (batch_size, act_dim), jnp.float32),
            jax.random.normal(k_pi, (batch_size, act_dim), jnp.float32))


def sac_losses(key: jax.Array | None, actor_params, critic_params, target_critic_params, log_alpha,
               batch: Transition, config: SACConfig, noise: tuple[jax.Array, jax.Array] | None = None):
    """(critic_loss, actor_loss, alpha_loss, aux) at the given parameters.

    noise: `sac_noise(key, B, act_dim)` (the default, drawn from key) or the rows of it that
    belong to `batch` (a chunk of a larger batch, `loss_and_grads`).

    critic_loss = sum_j mean_b 0.5 (Q_j(s,a) - y)^2
    actor_loss  = mean_b (alpha log pi(a~|s) - min_j Q_j(s, a~)),  a~ ~ pi(s) reparameterised
    alpha_loss  = mean_b -log_alpha (log pi(a~|s) + target_entropy)
    With per-action temperatures: alpha log pi -> sum_i alpha_i log pi_i and
    alpha_loss = sum_i mean_b -log_alpha_i (log pi_i(a~|s) + target_entropy_i).
    """
    act_dim = batch.action.shape[-1]
    eps_next, eps_pi = sac_noise(key, batch.action.shape[0], act_dim) if noise is None else noise
    alpha = jnp.exp(log_alpha)
    sg_alpha = jax.lax.stop_gradient(alpha)
    y = critic_target(None, actor_params, target_critic_params, sg_alpha, batch, config, eps_next)
    # The critics see the same observations in both terms: their first-layer obs product is shared.
    feats = nets.critic_obs_features(critic_params, batch.obs, config.matmul_dtype)
    q = nets.critic_apply_features(critic_params, feats, batch.action, config.matmul_dtype)
    critic_loss = jnp.sum(jnp.mean(0.5 * (q - y[None]) ** 2, axis=-1))
    a_pi, logp, ent_term = _sample_with_entropy_term(None, actor_params, batch.obs, sg_alpha, config, eps_pi)
    sg = jax.lax.stop_gradient
    q_pi = jnp.min(nets.critic_apply_features(sg(critic_params), sg(feats), a_pi, config.matmul_dtype), axis=0)
    actor_loss = jnp.mean(ent_term - q_pi)
    if per_action_temperature(config):
        # (act_dim,): each component's mean log-probability against its own target.
        alpha_loss = -jnp.sum(log_alpha * (jnp.mean(sg(logp), axis=0) + _target_entropy(config, act_dim)))
        entropy = -jnp.mean(jnp.sum(logp, axis=-1))
    else:
        alpha_loss = -log_alpha * jnp.mean(jax.lax.stop_gradient(logp) + _target_entropy(config, act_dim))
        entropy = -jnp.mean(logp)
    aux = {"q_mean": jnp.mean(q), "target_mean": jnp.mean(y), "entropy": entropy, "alpha": alpha}
    return critic_loss, actor_loss, alpha_loss, aux


def finite_step(losses: jax.Array, grads) -> jax.Array:
    """True when the losses and the sum of squared gradients are finite.

    Enough for the Adam step to keep a finite state finite: every g and g^2 is then finite, so the
    moments stay finite and so do the parameters. One reduction over the gradients, where checking
    every new parameter and moment leaf separately cost ~10 % of an update at batch 256.
    """
    sq = sum(jnp.sum(jnp.square(g)) for g in jax.tree.leaves(grads))
    return jnp.all(jnp.isfinite(losses)) & jnp.isfinite(sq)


def loss_and_grads(key: jax.Array, state: SACState, batch: Transition, config: SACConfig):
    """(losses, aux, (g_actor, g_critic, g_alpha)) of the batch at the state's parameters, with the
    noise `sac_noise(key, B, act_dim)`; losses (3,) = [critic_loss, actor_loss, alpha_loss].

    With `grad_chunks(B, config.grad_chunk)` = n > 1 the batch is cut into n chunks of consecutive
    rows whose losses and gradients are averaged (`chunks.mean_value_and_grad`, a `lax.scan`):
    every loss is a mean over rows, so this is the one-pass result up to float rounding.
    """
    b, act_dim = batch.action.shape

    def total_loss(params, rows):
        (actor_p, critic_p, log_alpha), (rows_batch, rows_noise) = params, rows
        lc, la, lal, aux = sac_losses(None, actor_p, critic_p, state.target_critic_params, log_alpha, rows_batch,
                                      config, rows_noise)
        # The three losses touch disjoint parameters (stop_gradients inside), so one backward pass
        # over their sum gives each loss's own gradient.
        return lc + la + lal, (jnp.stack([lc, la, lal]), aux)

    params = (state.actor_params, state.critic_params, state.log_alpha)
    n = grad_chunks(b, config.grad_chunk)
    (_, (losses, aux)), grads = mean_value_and_grad(total_loss, params, (batch, sac_noise(key, b, act_dim)), n)
    return losses, {**aux, "alpha": jnp.exp(state.log_alpha)}, grads  # alpha exact, not a mean of chunks


def _apply_gradients(state: SACState, grads, config: SACConfig) -> SACState:
    """Adam on actor, critics and (with learn_alpha) log_alpha, the Polyak target update, step + 1."""
    opt_a, opt_c, opt_al = _optimizers(config)
    g_actor, g_critic, g_alpha = grads
    upd, actor_os = opt_a.update(g_actor, state.actor_opt_state, state.actor_params)
    actor_p = optax.apply_updates(state.actor_params, _decayed(upd, state.step, config))
    upd, critic_os = opt_c.update(g_critic, state.critic_opt_state, state.critic_params)
    critic_p = optax.apply_updates(state.critic_params, _decayed(upd, state.step, config))
    if config.learn_alpha:
        upd, alpha_os = opt_al.update(g_alpha, state.alpha_opt_state, state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, upd)
    else:
        alpha_os, log_alpha = state.alpha_opt_state, state.log_alpha
    target_p = optax.incremental_update(critic_p, state.target_critic_params, config.tau)
    return state.replace(
        actor_params=actor_p, critic_params=critic_p, target_critic_params=target_p,
        actor_opt_state=actor_os, critic_opt_state=critic_os, log_alpha=log_alpha,
        alpha_opt_state=alpha_os, step=state.step + 1,
    )


def _sac_update(key: jax.Array, state: SACState, batch: Transition, config: SACConfig):
    _check_batch(state, batch, config)
    losses, aux, grads = loss_and_grads(key, state, batch, config)
    lc, la, lal = losses
    ok = finite_step(losses, grads)
    # The optimiser step inside the branch, not both trees computed and one selected: the kept
    # state is then the input itself, where selecting made XLA copy every leaf (127 copy kernels
    # at batch 256, 48 after; 12-14 % faster at batch 256 in two of three paired runs).
    out = jax.lax.cond(ok, functools.partial(_apply_gradients, config=config), lambda s, g: s, state, grads)
    out = out.replace(n_skipped_updates=state.n_skipped_updates + (~ok).astype(jnp.int32))
    metrics = {"critic_loss": lc, "actor_loss": la, "alpha_loss": lal, "skipped": ~ok, **aux}
    return out, metrics


#: sac_update(key, state, batch, config) -> (state, metrics). Jitted with `config` static; inlines
#: when called inside another jit / scan. Wrap with donate_argnums=1 at the top level for in-place.
sac_update = jax.jit(_sac_update, static_argnames=("config",))
sac_update_unjitted = _sac_update


def _actor_params(state_or_params):
    return state_or_params.actor_params if isinstance(state_or_params, SACState) else state_or_params


@jax.jit
def sac_act(key: jax.Array, state_or_actor_params, obs: jax.Array, deterministic) -> jax.Array:
    """Action in policy units [-1, 1] for obs (..., obs_dim): tanh(mean) if deterministic, else a sample.

    `deterministic` may be a Python bool or a traced bool (no recompile when it changes).
    """
    return nets.actor_act(key, _actor_params(state_or_actor_params), obs, deterministic)


def reset_exploration(state: SACState, config: SACConfig, key: jax.Array | None = None) -> SACState:
    """Between curriculum stages: log_alpha (every component) back to log(init_alpha) with a fresh Adam state.

    With `key`, also re-initialise the policy's log_std head with a fresh Adam state (moments and
    step count; the paper's "reinitialize the weights of the exploration term"). Critics, targets,
    the torso and the mean head keep their parameters and Adam state.
    """
    opt_a, _, opt_al = _optimizers(config)
    log_alpha = jnp.full_like(state.log_alpha, math.log(config.init_alpha))
    state = state.replace(log_alpha=log_alpha, alpha_opt_state=opt_al.init(log_alpha))
    if key is not None:
        w = state.actor_params["log_std"]["w"]
        head = nets.log_std_head_init(key, w.shape[0], w.shape[1])
        actor = {**state.actor_params, "log_std": head}
        inner = dict(state.actor_opt_state.inner_states,
                     exploration=opt_a.init(actor).inner_states["exploration"])
        state = state.replace(actor_params=actor, actor_opt_state=state.actor_opt_state._replace(inner_states=inner))
    return state
