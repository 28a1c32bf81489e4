"""SAC / TD3 learner: stable log-prob, hand-computed targets and losses, skip of non-finite updates,
determinism, no recompiles, exploration reset, and a small learning smoke test."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gtsjax import replay
from gtsjax.rl import networks as nets
from gtsjax.rl import chunks, sac, td3

OBS, ACT = 3, 2
TINY = sac.SACConfig(hidden=(4, 4), gamma=0.9, tau=0.1, lr=1e-2, action_scale=(1.0, 1.0))
# jitted views of the pure helpers (eager dispatch compiles every primitive: slower in tests)
critic_target = jax.jit(sac.critic_target, static_argnames="config")
sac_losses = jax.jit(sac.sac_losses, static_argnames="config")


def make_batch(seed, b=8, obs_dim=OBS, act_dim=ACT):
    """A random batch from numpy (eager jax.random would compile a kernel per shape)."""
    rng = np.random.default_rng(seed)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return replay.Transition(
        obs=f32(rng.normal(size=(b, obs_dim))),
        action=f32(rng.uniform(-1, 1, size=(b, act_dim))),
        reward=f32(rng.normal(size=(b,))),
        next_obs=f32(rng.normal(size=(b, obs_dim))),
        terminated=jnp.asarray(np.arange(b) % 3 == 0),
        truncated=jnp.asarray(np.arange(b) % 4 == 1),
    )


def np_mlp(p, x, activate_last=False):
    layers = p["layers"]
    for i, l in enumerate(layers):
        x = x @ np.asarray(l["w"], np.float64) + np.asarray(l["b"], np.float64)
        if i < len(layers) - 1 or activate_last:
            x = np.maximum(x, 0)
    return x


def np_actor(p, obs):
    h = np_mlp(p["torso"], obs, activate_last=True)
    mean = h @ np.asarray(p["mean"]["w"], np.float64) + np.asarray(p["mean"]["b"], np.float64)
    log_std = np.clip(h @ np.asarray(p["log_std"]["w"], np.float64) + np.asarray(p["log_std"]["b"], np.float64),
                      nets.LOG_STD_MIN, nets.LOG_STD_MAX)
    return mean, log_std


def np_q(cp, obs, act):
    x = np.concatenate([obs, act], -1)
    return np.stack([np_mlp(m, x)[:, 0] for m in cp["members"]])


def np_sample(p, obs, eps):
    """Naive formula: Normal log-density minus log(1 - tanh(u)^2)."""
    mean, log_std = np_actor(p, obs)
    std = np.exp(log_std)
    u = mean + std * eps
    logp = np.sum(-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi), -1)
    logp -= np.sum(np.log(1 - np.tanh(u) ** 2), -1)
    return np.tanh(u), logp


# ----------------------------------------------------------------------------------------- log-prob


def test_tanh_log_det_finite_at_50():
    u = jnp.array([-50.0, -20.0, 0.0, 20.0, 50.0])
    v = nets.tanh_log_det_jacobian(u)
    assert bool(jnp.all(jnp.isfinite(v)))
    np.testing.assert_allclose(np.asarray(v), 2 * (math.log(2) - np.abs(u) - np.log1p(np.exp(-2 * np.abs(u)))),
                               rtol=1e-6)
    assert not bool(jnp.all(jnp.isfinite(jnp.log(1 - jnp.tanh(u) ** 2))))  # the naive form fails here
    g = jax.grad(lambda x: jnp.sum(nets.tanh_log_det_jacobian(x)))(u)
    assert bool(jnp.all(jnp.isfinite(g)))


@settings(max_examples=60, deadline=None)
@given(st.floats(-50, 50), st.floats(-5, 5), st.floats(nets.LOG_STD_MIN, nets.LOG_STD_MAX))
def test_squashed_log_prob_finite_property(u, mean, log_std):
    lp = nets.squashed_log_prob(jnp.array([u], jnp.float32), jnp.array([mean]), jnp.array([log_std]))
    assert bool(jnp.isfinite(lp).all())


def test_log_prob_matches_naive_where_accurate():
    u = jnp.linspace(-3, 3, 61)
    naive = np.log(1 - np.tanh(np.asarray(u, np.float64)) ** 2)
    np.testing.assert_allclose(np.asarray(nets.tanh_log_det_jacobian(u)), naive, rtol=1e-5, atol=1e-5)


def test_actor_sample_log_prob_matches_naive():
    key = jax.random.key(0)
    p = nets.actor_init(key, OBS, ACT, (4, 4))
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(16, OBS)), jnp.float32)
    a, logp = nets.actor_sample(jax.random.key(2), p, obs)
    eps = np.asarray(jax.random.normal(jax.random.key(2), (16, ACT)), np.float64)
    a_np, logp_np = np_sample(p, np.asarray(obs, np.float64), eps)
    np.testing.assert_allclose(np.asarray(a), a_np, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(logp), logp_np, rtol=1e-4, atol=1e-4)
    assert bool(jnp.all(jnp.abs(a) <= 1))


def test_saturated_actor_log_prob_finite():
    p = nets.actor_init(jax.random.key(0), OBS, ACT, (4, 4))
    p["mean"]["b"] = jnp.array([50.0, -50.0])
    _, logp = nets.actor_sample(jax.random.key(1), p, jnp.zeros((4, OBS)))
    assert bool(jnp.all(jnp.isfinite(logp)))


def test_action_scaling_round_trip():
    a = jnp.array([[1.0, -1.0], [0.5, 0.25]])
    env = nets.to_env_action(a, nets.GTS_ACTION_SCALE)
    np.testing.assert_allclose(np.asarray(env[0]), [math.pi / 6, -1.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(nets.to_policy_action(env, nets.GTS_ACTION_SCALE)), np.asarray(a), rtol=1e-6)


# ------------------------------------------------------------------------------ SAC target / losses


def test_critic_target_hand_computed():
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    # make target critics differ from the online ones
    rng = np.random.default_rng(7)
    tgt = jax.tree.map(lambda x: x + jnp.asarray(0.3 * rng.normal(size=x.shape), jnp.float32),
                       state.target_critic_params)
    batch = make_batch(1)
    key, alpha = jax.random.key(3), 0.37
    y = critic_target(key, state.actor_params, tgt, alpha, batch, config=TINY)
    eps = np.asarray(jax.random.normal(key, (8, ACT)), np.float64)
    nobs = np.asarray(batch.next_obs, np.float64)
    a2, logp2 = np_sample(state.actor_params, nobs, eps)
    qmin = np_q(tgt, nobs, a2).min(0)
    term = np.asarray(batch.terminated, np.float64)
    y_np = np.asarray(batch.reward, np.float64) + 0.9 * (1 - term) * (qmin - alpha * logp2)
    np.testing.assert_allclose(np.asarray(y), y_np, rtol=1e-5, atol=1e-5)
    # terminal rows are pure reward; truncated rows bootstrap like any other
    np.testing.assert_allclose(np.asarray(y)[term == 1], np.asarray(batch.reward)[term == 1], rtol=1e-6)
    y_untrunc = critic_target(key, state.actor_params, tgt, alpha,
                                  batch.replace(truncated=jnp.zeros_like(batch.truncated)), config=TINY)
    np.testing.assert_array_equal(np.asarray(y), np.asarray(y_untrunc))


def test_an_nstep_batch_bootstraps_with_its_own_discount_in_sac_and_td3_targets():
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    batch = make_batch(2)
    key, alpha = jax.random.key(4), 0.37
    disc = jnp.asarray(0.9 ** np.array([1, 2, 3, 3, 1, 2, 3, 2]), jnp.float32)
    y1 = np.asarray(critic_target(key, state.actor_params, state.target_critic_params, alpha, batch, config=TINY), np.float64)
    yn = np.asarray(critic_target(key, state.actor_params, state.target_critic_params, alpha,
                                  batch.replace(discount=disc), config=TINY), np.float64)
    r, term = np.asarray(batch.reward, np.float64), np.asarray(batch.terminated, np.float64)
    # the bootstrapped part (y - r) scales from gamma to the row's own discount; terminal rows stay r
    np.testing.assert_allclose(yn - r, (y1 - r) / 0.9 * np.asarray(disc, np.float64), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(yn[term == 1], r[term == 1], rtol=1e-6)
    # a discount of gamma everywhere is the one-step target, bit for bit
    same = critic_target(key, state.actor_params, state.target_critic_params, alpha,
                         batch.replace(discount=jnp.full((8,), 0.9, jnp.float32)), config=TINY)
    np.testing.assert_array_equal(np.asarray(same), y1.astype(np.float32))
    s = td3.td3_init(jax.random.key(0), TD3TINY, OBS, ACT)
    z = jax.random.normal(key, (8, ACT))
    t1 = np.asarray(td3.critic_target(None, s.target_actor_params, s.target_critic_params, batch, TD3TINY, z), np.float64)
    tn = np.asarray(td3.critic_target(None, s.target_actor_params, s.target_critic_params,
                                      batch.replace(discount=disc), TD3TINY, z), np.float64)
    np.testing.assert_allclose(tn - r, (t1 - r) / 0.9 * np.asarray(disc, np.float64), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="discount"):
        sac.sac_update(key, state, batch.replace(discount=disc[:4]), TINY)


def test_losses_hand_computed():
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    batch = make_batch(1)
    key, log_alpha = jax.random.key(4), jnp.float32(-0.5)
    lc, la, lal, aux = sac_losses(key, state.actor_params, state.critic_params, state.target_critic_params,
                                      log_alpha, batch, config=TINY)
    k_next, k_pi = jax.random.split(key)
    alpha = math.exp(-0.5)
    y = np.asarray(critic_target(k_next, state.actor_params, state.target_critic_params, alpha, batch, config=TINY),
                   np.float64)
    obs = np.asarray(batch.obs, np.float64)
    q = np_q(state.critic_params, obs, np.asarray(batch.action, np.float64))
    np.testing.assert_allclose(float(lc), np.sum(np.mean(0.5 * (q - y) ** 2, -1)), rtol=1e-5)
    eps = np.asarray(jax.random.normal(k_pi, (8, ACT)), np.float64)
    a, logp = np_sample(state.actor_params, obs, eps)
    qpi = np_q(state.critic_params, obs, a).min(0)
    np.testing.assert_allclose(float(la), np.mean(alpha * logp - qpi), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(float(lal), 0.5 * np.mean(logp - ACT), rtol=1e-4, atol=1e-5)  # -log_a*(logp+H)
    # d alpha_loss / d log_alpha = -(mean logp + target_entropy)
    g = jax.grad(lambda la_: sac_losses(key, state.actor_params, state.critic_params,
                                            state.target_critic_params, la_, batch, config=TINY)[2])(log_alpha)
    np.testing.assert_allclose(float(g), -(np.mean(logp) - ACT), rtol=1e-4)


PER_ACTION = dataclasses.replace(TINY, target_entropy=(-0.5, -1.5))


def test_per_action_log_probs_sum_to_the_joint_log_prob():
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    obs = make_batch(2).obs
    a, logp = nets.actor_sample(jax.random.key(5), state.actor_params, obs)
    a2, logp2 = nets.actor_sample_per_action(jax.random.key(5), state.actor_params, obs)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(a2))
    assert logp2.shape == (8, ACT)
    np.testing.assert_allclose(np.asarray(logp2).sum(-1), np.asarray(logp), rtol=1e-5, atol=1e-5)
    # each component against the naive formula of that component alone
    mean, log_std = np_actor(state.actor_params, np.asarray(obs, np.float64))
    eps = np.asarray(jax.random.normal(jax.random.key(5), (8, ACT)), np.float64)
    u = mean + np.exp(log_std) * eps
    naive = -0.5 * eps**2 - log_std - 0.5 * np.log(2 * np.pi) - np.log(1 - np.tanh(u) ** 2)
    np.testing.assert_allclose(np.asarray(logp2), naive, rtol=1e-4, atol=1e-4)


def test_per_action_temperatures_with_equal_alphas_give_the_summed_losses_and_own_targets():
    state = sac.sac_init(jax.random.key(0), PER_ACTION, OBS, ACT)
    assert state.log_alpha.shape == (ACT,)
    batch, key = make_batch(1), jax.random.key(4)
    args = (key, state.actor_params, state.critic_params, state.target_critic_params)
    lc1, la1, _, aux1 = sac_losses(*args, jnp.float32(-0.5), batch, config=TINY)
    lc2, la2, lal2, aux2 = sac_losses(*args, jnp.full((ACT,), -0.5, jnp.float32), batch, config=PER_ACTION)
    np.testing.assert_allclose(float(lc2), float(lc1), rtol=1e-5)
    np.testing.assert_allclose(float(la2), float(la1), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(aux2["entropy"]), float(aux1["entropy"]), rtol=1e-5)
    # alpha_loss = sum_i -log_alpha_i (mean_b log pi_i + H_i); its gradient is -(mean_b log pi_i + H_i)
    _, k_pi = jax.random.split(key)
    _, lp = nets.actor_sample_per_action(k_pi, state.actor_params, batch.obs)
    mean_lp = np.asarray(lp, np.float64).mean(0)
    target = np.array([-0.5, -1.5])
    np.testing.assert_allclose(float(lal2), np.sum(0.5 * (mean_lp + target)), rtol=1e-4, atol=1e-5)
    g = jax.grad(lambda la_: sac_losses(*args, la_, batch, config=PER_ACTION)[2])(jnp.array([-0.5, 0.3]))
    np.testing.assert_allclose(np.asarray(g), -(mean_lp + target), rtol=1e-4, atol=1e-6)


def test_per_action_temperatures_weight_each_log_prob_by_its_own_alpha():
    state = sac.sac_init(jax.random.key(0), PER_ACTION, OBS, ACT)
    batch, key = make_batch(3), jax.random.key(6)
    log_alpha = jnp.array([-0.5, 0.3], jnp.float32)
    alpha = np.exp(np.asarray(log_alpha, np.float64))
    # critic target: r + gamma (1 - term) (min Q' - sum_i alpha_i log pi_i(a'|s'))
    y = critic_target(key, state.actor_params, state.target_critic_params, jnp.exp(log_alpha), batch,
                      config=PER_ACTION)
    nobs = np.asarray(batch.next_obs, np.float64)
    a2, lp2 = nets.actor_sample_per_action(key, state.actor_params, batch.next_obs)
    qmin = np_q(state.target_critic_params, nobs, np.asarray(a2, np.float64)).min(0)
    term = np.asarray(batch.terminated, np.float64)
    y_np = np.asarray(batch.reward) + 0.9 * (1 - term) * (qmin - np.asarray(lp2, np.float64) @ alpha)
    np.testing.assert_allclose(np.asarray(y), y_np, rtol=1e-5, atol=1e-5)
    # actor loss: mean_b (sum_i alpha_i log pi_i(a~|s) - min Q(s, a~))
    _, la, _, _ = sac_losses(key, state.actor_params, state.critic_params, state.target_critic_params,
                             log_alpha, batch, config=PER_ACTION)
    _, k_pi = jax.random.split(key)
    a, lp = nets.actor_sample_per_action(k_pi, state.actor_params, batch.obs)
    qpi = np_q(state.critic_params, np.asarray(batch.obs, np.float64), np.asarray(a, np.float64)).min(0)
    np.testing.assert_allclose(float(la), np.mean(np.asarray(lp, np.float64) @ alpha - qpi), rtol=1e-4, atol=1e-5)


def test_per_action_temperatures_at_equal_alphas_give_the_summed_gradients():
    # Pins the stop-gradients too: every parameter's gradient of the summed losses must match.
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    batch, key = make_batch(4), jax.random.key(8)

    def grads(log_alpha, config):
        def total(p):
            lc, la, lal, _ = sac.sac_losses(key, p[0], p[1], state.target_critic_params, p[2], batch, config)
            return lc + la + lal
        return jax.jit(jax.grad(total))((state.actor_params, state.critic_params, log_alpha))

    g1 = grads(jnp.float32(-0.7), dataclasses.replace(TINY, target_entropy=-2.0))
    g2 = grads(jnp.full((ACT,), -0.7, jnp.float32), dataclasses.replace(TINY, target_entropy=(-0.5, -1.5)))
    for x, y in zip(jax.tree.leaves(g1[:2]), jax.tree.leaves(g2[:2])):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=2e-4, atol=1e-6)
    np.testing.assert_allclose(float(jnp.sum(g2[2])), float(g1[2]), rtol=1e-4)


def test_sac_losses_gradients_equal_the_unshared_textbook_losses():
    # sac_losses shares the critics' first-layer product with s between Q(s, a) and Q(s, pi(s)) and
    # sums the three losses for one backward pass; its gradients must equal plain autodiff of the
    # losses written one network at a time, the actor term seeing the critics through stop_gradient.
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    rng = np.random.default_rng(3)
    tgt = jax.tree.map(lambda x: x + jnp.asarray(0.3 * rng.normal(size=x.shape), jnp.float32),
                       state.target_critic_params)
    batch, key, sg = make_batch(5, b=16), jax.random.key(9), jax.lax.stop_gradient

    def textbook(p):
        actor, critic, log_alpha = p
        k_next, k_pi = jax.random.split(key)
        alpha = sg(jnp.exp(log_alpha))
        a2, logp2 = nets.actor_sample(k_next, actor, batch.next_obs)
        q2 = jnp.min(nets.critic_apply(tgt, batch.next_obs, a2), axis=0)
        y = sg(batch.reward + TINY.gamma * (1.0 - batch.terminated) * (q2 - alpha * logp2))
        lc = jnp.sum(jnp.mean(0.5 * (nets.critic_apply(critic, batch.obs, batch.action) - y) ** 2, axis=-1))
        a, logp = nets.actor_sample(k_pi, actor, batch.obs)
        la = jnp.mean(alpha * logp - jnp.min(nets.critic_apply(sg(critic), batch.obs, a), axis=0))
        lal = -log_alpha * jnp.mean(sg(logp) - ACT)
        return lc + la + lal

    def ours(p):
        lc, la, lal, _ = sac.sac_losses(key, p[0], p[1], tgt, p[2], batch, TINY)
        return lc + la + lal

    params = (state.actor_params, state.critic_params, jnp.float32(-0.4))
    v1, g1 = jax.jit(jax.value_and_grad(textbook))(params)
    v2, g2 = jax.jit(jax.value_and_grad(ours))(params)
    np.testing.assert_allclose(float(v2), float(v1), rtol=1e-5)
    for x, y in zip(jax.tree.leaves(g1), jax.tree.leaves(g2)):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-4, atol=1e-6)
    # not vacuous: the actor, the critics and the temperature all get a gradient
    for part in g2:
        assert any(float(jnp.max(jnp.abs(x))) > 1e-3 for x in jax.tree.leaves(part))


@pytest.mark.parametrize("batch_size, grad_chunk, n_chunks", [
    (4096, 1024, 4), (3000, 1024, 3), (2048, 1000, 4), (1024, 1024, 1), (1000, 1024, 1), (4096, 0, 1),
    (1025, 1024, 1),  # 1025 = 5^2 x 41: no split into 2-4 equal chunks, so one pass
])
def test_grad_chunks_are_the_fewest_equal_chunks_of_at_most_grad_chunk_rows(batch_size, grad_chunk, n_chunks):
    assert chunks.grad_chunks(batch_size, grad_chunk) == n_chunks


def test_grad_chunk_default_is_1024_rows_on_cpu_one_pass_elsewhere_and_bad_values_are_rejected(monkeypatch):
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert chunks.resolve_grad_chunk(None) == 1024 and chunks.grad_chunks(4096, None) == 4
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert chunks.resolve_grad_chunk(None) == 0 and chunks.grad_chunks(4096, None) == 1
    assert chunks.resolve_grad_chunk(0) == 0 and chunks.resolve_grad_chunk(512) == 512
    sac.SACConfig(grad_chunk=np.int64(512))  # any integer type
    for cls, name in [(sac.SACConfig, "SACConfig.grad_chunk"), (td3.TD3Config, "TD3Config.grad_chunk")]:
        for bad in (-1, 2.5, True):
            with pytest.raises(ValueError, match=name):
                cls(grad_chunk=bad)


def test_mean_value_and_grad_rejects_rows_that_do_not_split_into_equal_chunks():
    f = lambda p, rows: (jnp.mean(rows[0] * p), ())
    with pytest.raises(ValueError, match="same leading batch size, divisible by n = 2"):
        chunks.mean_value_and_grad(f, jnp.float32(1.0), (jnp.ones(6), jnp.ones(4)), 2)
    with pytest.raises(ValueError, match="divisible by n = 4"):
        chunks.mean_value_and_grad(f, jnp.float32(1.0), (jnp.ones(6),), 4)
    (v, _), g = chunks.mean_value_and_grad(f, jnp.float32(2.0), (jnp.arange(6.0),), 3)
    assert float(v) == 5.0 and float(g) == 2.5  # mean(2 x) and mean(x) of 0..5


@pytest.mark.parametrize("config", [TINY, PER_ACTION], ids=["summed_alpha", "per_action_alpha"])
def test_chunked_losses_and_gradients_equal_the_one_pass_ones(config):
    # 12 rows in 3 chunks of 4 (a lax.scan) against one pass: same noise rows, same means.
    state = sac.sac_init(jax.random.key(0), config, OBS, ACT)
    rng = np.random.default_rng(4)
    state = state.replace(target_critic_params=jax.tree.map(
        lambda x: x + jnp.asarray(0.3 * rng.normal(size=x.shape), jnp.float32), state.target_critic_params))
    batch, key = make_batch(6, b=12), jax.random.key(10)
    f = jax.jit(sac.loss_and_grads, static_argnames="config")
    one = f(key, state, batch, config=dataclasses.replace(config, grad_chunk=0))
    assert chunks.grad_chunks(12, 4) == 3
    chunked = f(key, state, batch, config=dataclasses.replace(config, grad_chunk=4))
    assert jax.tree.structure(one) == jax.tree.structure(chunked)
    for x, y in zip(jax.tree.leaves(one), jax.tree.leaves(chunked)):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=2e-5, atol=1e-6)
    # not vacuous: the losses differ between chunks (a chunk's own value is not the mean)
    first = f(key, state, jax.tree.map(lambda x: x[:4], batch), config=dataclasses.replace(config, grad_chunk=0))
    assert abs(float(first[0][0]) - float(one[0][0])) > 1e-3
    # and the noise is the draws of the key as before chunks existed: normal(k, (B, act_dim)) for
    # each of split(key) = (k_next, k_pi), as actor_sample(k, ...) draws them
    k_next, k_pi = jax.random.split(key)
    for k, eps in zip((k_next, k_pi), sac.sac_noise(key, 12, ACT)):
        np.testing.assert_array_equal(np.asarray(eps), np.asarray(jax.random.normal(k, (12, ACT))))
    lc, la, lal, _ = sac_losses(key, state.actor_params, state.critic_params, state.target_critic_params,
                                state.log_alpha, batch, config=config)
    np.testing.assert_allclose(np.asarray(one[0]), np.asarray([lc, la, lal]), rtol=1e-6)  # compiled apart


def test_chunked_update_equals_the_one_pass_update():
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    batch, key = make_batch(7, b=16), jax.random.key(11)
    s1, m1 = sac.sac_update(key, state, batch, config=dataclasses.replace(TINY, grad_chunk=0))
    s2, m2 = sac.sac_update(key, state, batch, config=dataclasses.replace(TINY, grad_chunk=8))
    for x, y in zip(jax.tree.leaves((s1, m1)), jax.tree.leaves((s2, m2))):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-5, atol=1e-6)
    assert int(s2.step) == 1 and float(m2["alpha"]) == float(m1["alpha"]) == 1.0


def _assert_same_state_but_skip_count(new, old, n_skipped):
    assert int(new.n_skipped_updates) == n_skipped
    new = new.replace(n_skipped_updates=old.n_skipped_updates)
    assert jax.tree.structure(new) == jax.tree.structure(old)
    jax.tree.map(lambda x, y: np.testing.assert_array_equal(np.asarray(x), np.asarray(y)), new, old)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_chunked_update_with_a_non_finite_row_in_a_later_chunk_is_skipped(algo):
    # The bad reward sits in the second chunk: the average over chunks must still reject it.
    batch = make_batch(8, b=16)
    batch = batch.replace(reward=batch.reward.at[12].set(jnp.inf))
    if algo == "sac":
        cfg = dataclasses.replace(TINY, grad_chunk=8)
        state = sac.sac_init(jax.random.key(0), cfg, OBS, ACT)
        new, m = sac.sac_update(jax.random.key(1), state, batch, cfg)
    else:
        cfg = dataclasses.replace(TD3TINY, grad_chunk=8)
        state = td3.td3_init(jax.random.key(0), cfg, OBS, ACT)
        new, m = td3.td3_update(jax.random.key(1), state, batch, cfg)
    assert bool(m["skipped"]) and int(new.step) == 0
    _assert_same_state_but_skip_count(new, state, 1)


def test_per_action_temperature_moves_each_alpha_towards_its_own_target():
    # One component's target far above its entropy, the other's far below: their alphas part ways.
    cfg = dataclasses.replace(PER_ACTION, target_entropy=(10.0, -10.0))
    s = sac.sac_init(jax.random.key(0), cfg, OBS, ACT)
    for i in range(3):
        s, m = sac.sac_update(jax.random.key(i), s, make_batch(i), cfg)
    assert m["alpha"].shape == (ACT,) and not bool(m["skipped"])
    assert float(s.log_alpha[0]) > 0.0 > float(s.log_alpha[1])
    r = sac.reset_exploration(s, cfg)
    assert r.log_alpha.shape == (ACT,) and int(r.alpha_opt_state[0].count) == 0
    np.testing.assert_array_equal(np.asarray(r.log_alpha), np.zeros(ACT, np.float32))
    assert r.alpha_opt_state[0].mu.shape == (ACT,)
    with pytest.raises(ValueError, match="log_alpha has shape"):  # a scalar state with per-action targets
        sac.sac_update(jax.random.key(0), sac.sac_init(jax.random.key(0), TINY, OBS, ACT), make_batch(0), cfg)
    with pytest.raises(ValueError, match="one per action component"):
        sac.sac_init(jax.random.key(0), dataclasses.replace(TINY, target_entropy=(-1.0, -1.0, -1.0)), OBS, ACT)


def test_update_polyak_and_counters():
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    new, m = sac.sac_update(jax.random.key(1), state, make_batch(2), TINY)
    assert int(new.step) == 1 and int(new.n_skipped_updates) == 0 and not bool(m["skipped"])
    for t_new, c_new, t_old in zip(jax.tree.leaves(new.target_critic_params), jax.tree.leaves(new.critic_params),
                                   jax.tree.leaves(state.target_critic_params)):
        np.testing.assert_allclose(np.asarray(t_new), 0.9 * np.asarray(t_old) + 0.1 * np.asarray(c_new), rtol=1e-6,
                                   atol=1e-7)
    changed = lambda a, b: any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    assert changed(new.actor_params, state.actor_params) and changed(new.critic_params, state.critic_params)
    assert float(new.log_alpha) != float(state.log_alpha)


@pytest.mark.parametrize("step, factor", [(0, 1.0), (5, 0.55), (10, 0.1), (40, 0.1)])
def test_decaying_learning_rate_scales_the_actor_and_critic_steps_linearly(step, factor):
    decay = dataclasses.replace(TINY, lr_end=1e-3, lr_decay_updates=10)  # lr 1e-2 -> 1e-3
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT).replace(step=jnp.int32(step))
    b = make_batch(2)
    const, _ = sac.sac_update(jax.random.key(1), state, b, TINY)
    dec, _ = sac.sac_update(jax.random.key(1), state, b, decay)
    assert float(sac.lr_factor(jnp.int32(step), decay)) == pytest.approx(factor, rel=1e-6)
    for part in ("actor_params", "critic_params"):
        for c, d, o in zip(*(jax.tree.leaves(getattr(x, part)) for x in (const, dec, state))):
            np.testing.assert_allclose(np.asarray(d) - np.asarray(o), factor * (np.asarray(c) - np.asarray(o)),
                                       rtol=1e-4, atol=1e-8)
    # the temperature keeps its own, constant rate; the default config stays bit-identical
    assert float(dec.log_alpha) == float(const.log_alpha)
    same, _ = sac.sac_update(jax.random.key(1), state, b, dataclasses.replace(TINY, lr_end=1e-3))
    assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(same), jax.tree.leaves(const)))


def test_scan_of_updates_equals_python_loop():
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    b = make_batch(2)
    keys = jax.random.split(jax.random.key(1), 4)
    loop = state
    for k in keys:
        loop, _ = sac.sac_update(k, loop, b, TINY)
    scanned, _ = jax.jit(lambda s: jax.lax.scan(lambda s, k: sac.sac_update(k, s, b, TINY), s, keys))(state)
    assert int(scanned.step) == 4
    for x, y in zip(jax.tree.leaves(loop), jax.tree.leaves(scanned)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("field", ["reward", "obs", "action"])
def test_nonfinite_batch_is_skipped(field):
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    b = make_batch(2)
    bad = b.replace(**{field: getattr(b, field).at[0].set(jnp.nan)})
    new, m = sac.sac_update(jax.random.key(1), state, bad, TINY)
    assert bool(m["skipped"]) and int(new.n_skipped_updates) == 1 and int(new.step) == 0
    for x, y in zip(jax.tree.leaves(new.replace(n_skipped_updates=state.n_skipped_updates)), jax.tree.leaves(state)):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()
    # a good batch afterwards still trains
    new2, m2 = sac.sac_update(jax.random.key(1), new, b, TINY)
    assert not bool(m2["skipped"]) and int(new2.step) == 1 and int(new2.n_skipped_updates) == 1


def test_finite_step_rejects_gradients_whose_square_overflows():
    ok = sac.finite_step(jnp.zeros(3), {"a": jnp.ones((2, 2)), "b": jnp.array([3.0])})
    assert bool(ok)
    # 1e20 is finite but its square is not: Adam's second moment would become inf
    assert not bool(sac.finite_step(jnp.zeros(3), {"a": jnp.ones((2, 2)), "b": jnp.array([1e20])}))
    assert not bool(sac.finite_step(jnp.array([0.0, jnp.inf, 0.0]), {"a": jnp.ones(2)}))


def test_huge_reward_update_is_skipped_not_poisoning_adam():
    state = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    b = make_batch(2)
    new, m = sac.sac_update(jax.random.key(1), state, b.replace(reward=b.reward * 1e25), TINY)
    assert bool(m["skipped"]) and int(new.step) == 0
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(new.critic_opt_state))


def test_determinism_bits():
    def run(seed):
        s = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
        for i in range(3):
            s, _ = sac.sac_update(jax.random.fold_in(jax.random.key(seed), i), s, make_batch(i), TINY)
        return [np.asarray(x).tobytes() for x in jax.tree.leaves(s)]

    assert run(1) == run(1)
    assert run(1) != run(2)


def test_second_call_does_not_recompile():
    s = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    b = make_batch(2)
    s, _ = sac.sac_update(jax.random.key(1), s, b, TINY)
    sac.sac_act(jax.random.key(0), s, b.obs, True)
    with jax.log_compiles():
        n0 = sac.sac_update._cache_size()
        s, _ = sac.sac_update(jax.random.key(2), s, b, TINY)
        s = sac.reset_exploration(s, TINY)
        s, _ = sac.sac_update(jax.random.key(3), s, b, TINY)
        assert sac.sac_update._cache_size() == n0
        n1 = sac.sac_act._cache_size()
        sac.sac_act(jax.random.key(0), s, b.obs, False)
        assert sac.sac_act._cache_size() == n1  # a traced flag: the other value compiles nothing
        sac.sac_act(jax.random.key(0), s.actor_params, b.obs, jnp.array(True))
        assert sac.sac_act._cache_size() <= n1 + 1  # params-only call is another input structure


def test_bad_batch_shape_fails_at_trace_time():
    s = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    with pytest.raises(ValueError, match=r"batch.obs must be \(B, 3\)"):
        sac.sac_update(jax.random.key(1), s, make_batch(2, obs_dim=4), TINY)


def test_td3_and_sac_refuse_a_discount_or_reward_that_would_broadcast_to_a_matrix():
    # A (B, 1) field would make the (B,) target a (B, B) matrix; TD3 once took it without a check.
    b = make_batch(2)
    col = b.replace(discount=jnp.full((b.reward.shape[0], 1), 0.9, jnp.float32))
    s3 = td3.td3_init(jax.random.key(0), TD3TINY, OBS, ACT)
    with pytest.raises(ValueError, match=r"td3_update: batch.discount must be \(8,\), got \(8, 1\)"):
        td3.td3_update(jax.random.key(1), s3, col, TD3TINY)
    with pytest.raises(ValueError, match=r"td3_update: batch.reward must be \(8,\), got \(8, 1\)"):
        td3.td3_update(jax.random.key(1), s3, b.replace(reward=b.reward[:, None]), TD3TINY)
    with pytest.raises(ValueError, match=r"td3_update: batch.obs must be \(B, 3\)"):
        td3.td3_update(jax.random.key(1), s3, make_batch(2, obs_dim=4), TD3TINY)
    s = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    with pytest.raises(ValueError, match=r"sac_update: batch.discount must be \(8,\), got \(8, 1\)"):
        sac.sac_update(jax.random.key(1), s, col, TINY)
    new, _ = td3.td3_update(jax.random.key(1), s3, b.replace(discount=jnp.full((8,), 0.9, jnp.float32)), TD3TINY)
    assert int(new.step) == 1  # a (B,) discount goes through


def test_act_deterministic_and_stochastic():
    s = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(5, OBS)), jnp.float32)
    d1 = sac.sac_act(jax.random.key(2), s, obs, True)
    d2 = sac.sac_act(jax.random.key(3), s.actor_params, obs, True)
    np.testing.assert_array_equal(np.asarray(d1), np.asarray(d2))
    mean, _ = nets.actor_apply(s.actor_params, obs)
    np.testing.assert_allclose(np.asarray(d1), np.tanh(np.asarray(mean)), rtol=1e-6)
    r1 = sac.sac_act(jax.random.key(2), s, obs, False)
    assert r1.shape == (5, ACT) and not np.array_equal(np.asarray(r1), np.asarray(d1))
    assert bool(jnp.all(jnp.abs(r1) <= 1))


def test_reset_exploration():
    s = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    for i in range(3):
        s, _ = sac.sac_update(jax.random.key(i), s, make_batch(i), TINY)
    assert float(s.log_alpha) != 0.0
    r = sac.reset_exploration(s, TINY)
    assert float(r.log_alpha) == 0.0 and int(r.alpha_opt_state[0].count) == 0
    assert jax.tree.structure(r) == jax.tree.structure(s)
    for x, y in zip(jax.tree.leaves(r.actor_params), jax.tree.leaves(s.actor_params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    r2 = sac.reset_exploration(s, TINY, key=jax.random.key(9))
    np.testing.assert_array_equal(np.asarray(r2.actor_params["log_std"]["b"]), 0.0)
    np.testing.assert_array_equal(np.asarray(r2.actor_params["mean"]["w"]), np.asarray(s.actor_params["mean"]["w"]))
    explore, policy = (r2.actor_opt_state.inner_states[k].inner_state[0] for k in ("exploration", "policy"))
    assert int(explore.count) == 0 and float(jnp.abs(explore.mu["log_std"]["w"]).max()) == 0.0
    assert int(policy.count) == 3 and float(jnp.abs(policy.mu["mean"]["w"]).max()) > 0.0
    assert jax.tree.structure(r2) == jax.tree.structure(s)


def test_reinitialised_exploration_head_takes_fresh_adam_steps():
    # Regression: with one Adam count for the whole actor, the zeroed head moments met the count
    # of the updates before (200 here: the first step was 1.35 lr; ~1e5 in a curriculum run, up to
    # 6.5 lr). A fresh Adam's first step is lr * g / (|g| + eps): at most lr per element.
    s = sac.sac_init(jax.random.key(0), TINY, OBS, ACT)
    for i in range(200):
        s, _ = sac.sac_update(jax.random.key(i), s, make_batch(i), TINY)
    r = sac.reset_exploration(s, TINY, key=jax.random.key(9))
    r1, _ = sac.sac_update(jax.random.key(500), r, make_batch(500), TINY)
    assert int(r1.n_skipped_updates) == 0
    step = np.abs(np.asarray(r1.actor_params["log_std"]["w"]) - np.asarray(r.actor_params["log_std"]["w"]))
    assert step.max() <= TINY.lr * (1 + 1e-5)
    assert step.max() > 0.99 * TINY.lr  # (rows of dead ReLU units get no gradient)


# ----------------------------------------------------------------------------------------------- TD3

TD3TINY = td3.TD3Config(hidden=(4, 4), gamma=0.9, tau=0.1, lr=1e-2, action_scale=(1.0, 1.0))


def test_td3_target_smoothing_clip():
    import dataclasses
    cfg = dataclasses.replace(TD3TINY, policy_noise=10.0, noise_clip=0.3)
    s = td3.td3_init(jax.random.key(0), cfg, OBS, ACT)
    nobs = jnp.asarray(np.random.default_rng(1).normal(size=(512, OBS)) * 0.1, jnp.float32)
    mu = np.asarray(nets.det_actor_apply(s.target_actor_params, nobs))
    a = np.asarray(td3.target_action(jax.random.key(2), s.target_actor_params, nobs, cfg))
    assert np.all(np.abs(a) <= 1.0)
    d = a - mu
    inside = np.abs(mu + np.sign(d) * 0.3) < 1  # rows where the action clip does not bind
    assert np.all(np.abs(d) <= 0.3 + 1e-6)
    # noise std 10: P(|eps| < 0.3) is 2.4 %, so nearly every offset sits exactly on the clip
    assert np.mean(np.isclose(np.abs(d[inside]), 0.3, rtol=1e-5)) > 0.9
    # target = r + gamma (1 - term) min Q'(s', a')
    batch = make_batch(3)
    y = td3.critic_target(jax.random.key(4), s.target_actor_params, s.target_critic_params, batch, cfg)
    a2 = np.asarray(td3.target_action(jax.random.key(4), s.target_actor_params, batch.next_obs, cfg), np.float64)
    q = np_q(s.target_critic_params, np.asarray(batch.next_obs, np.float64), a2).min(0)
    y_np = np.asarray(batch.reward) + 0.9 * (1 - np.asarray(batch.terminated, np.float64)) * q
    np.testing.assert_allclose(np.asarray(y), y_np, rtol=1e-5, atol=1e-5)


def np_det_actor(p, obs):
    h = np_mlp(p["torso"], obs, activate_last=True)
    return np.tanh(h @ np.asarray(p["out"]["w"], np.float64) + np.asarray(p["out"]["b"], np.float64))


def test_td3_losses_and_target_networks_against_hand_computed_values():
    s = td3.td3_init(jax.random.key(0), TD3TINY, OBS, ACT)
    # targets apart from the online networks, so that the Polyak check can tell them apart
    s = s.replace(target_actor_params=jax.tree.map(lambda x: x * 0.5, s.target_actor_params),
                  target_critic_params=jax.tree.map(lambda x: x * 0.7, s.target_critic_params),
                  step=jnp.int32(1))  # (step + 1) % policy_delay == 0: a delayed step
    b = make_batch(11)
    key = jax.random.key(5)
    new, m = td3.td3_update(key, s, b, TD3TINY)
    assert bool(m["actor_updated"]) and not bool(m["skipped"])
    f64 = lambda x: np.asarray(x, np.float64)
    obs, act, nobs = f64(b.obs), f64(b.action), f64(b.next_obs)
    # y = r + gamma (1 - term) min_j Q'_j(s', clip(mu'(s') + clip(0.2 z, -0.5, 0.5), -1, 1)),
    # z the update key's standard normal draw over the batch
    z = f64(jax.random.normal(key, (8, ACT)))
    a2 = np.clip(np_det_actor(s.target_actor_params, nobs) + np.clip(0.2 * z, -0.5, 0.5), -1, 1)
    y = f64(b.reward) + 0.9 * (1 - f64(b.terminated)) * np_q(s.target_critic_params, nobs, a2).min(0)
    q = np_q(s.critic_params, obs, act)
    np.testing.assert_allclose(float(m["critic_loss"]), np.sum(np.mean(0.5 * (q - y) ** 2, -1)), rtol=1e-5)
    np.testing.assert_allclose(float(m["q_mean"]), q.mean(), rtol=1e-5, atol=1e-6)
    # the actor's loss -mean Q_1(s, mu(s)) at the critics just updated (Q_1 only)
    la = -np.mean(np_q(new.critic_params, obs, np_det_actor(s.actor_params, obs))[0])
    np.testing.assert_allclose(float(m["actor_loss"]), la, rtol=1e-5, atol=1e-6)
    # targets <- tau * online (new) + (1 - tau) * target, tau = 0.1
    for online, old, got in [(new.actor_params, s.target_actor_params, new.target_actor_params),
                             (new.critic_params, s.target_critic_params, new.target_critic_params)]:
        for o, t, g in zip(jax.tree.leaves(online), jax.tree.leaves(old), jax.tree.leaves(got)):
            np.testing.assert_allclose(f64(g), 0.1 * f64(o) + 0.9 * f64(t), rtol=1e-6, atol=1e-7)


def test_td3_delayed_actor_and_skip():
    s = td3.td3_init(jax.random.key(0), TD3TINY, OBS, ACT)
    b = make_batch(1)
    s1, m1 = td3.td3_update(jax.random.key(2), s, b, TD3TINY)
    assert not bool(m1["actor_updated"])
    np.testing.assert_array_equal(np.asarray(s1.actor_params["out"]["w"]), np.asarray(s.actor_params["out"]["w"]))
    np.testing.assert_array_equal(np.asarray(s1.target_critic_params["members"][0]["layers"][0]["w"]),
                                  np.asarray(s.target_critic_params["members"][0]["layers"][0]["w"]))
    s2, m2 = td3.td3_update(jax.random.key(3), s1, b, TD3TINY)
    assert bool(m2["actor_updated"]) and int(s2.step) == 2
    assert not np.array_equal(np.asarray(s2.actor_params["out"]["w"]), np.asarray(s1.actor_params["out"]["w"]))
    bad = b.replace(reward=b.reward.at[2].set(jnp.inf))
    s3, m3 = td3.td3_update(jax.random.key(4), s2, bad, TD3TINY)
    assert bool(m3["skipped"]) and int(s3.n_skipped_updates) == 1 and int(s3.step) == 2
    a = td3.td3_act(jax.random.key(0), s3, b.obs, True)
    np.testing.assert_allclose(np.asarray(a), np.asarray(nets.det_actor_apply(s3.actor_params, b.obs)), rtol=1e-6, atol=1e-6)
    assert bool(jnp.all(jnp.abs(td3.td3_act(jax.random.key(0), s3, b.obs, False, 5.0)) <= 1))


def test_td3_chunked_updates_equal_the_one_pass_updates_critic_and_delayed_actor():
    # Two updates (the second updates the actor and the targets), 16 rows in 2 chunks of 8.
    s = td3.td3_init(jax.random.key(0), TD3TINY, OBS, ACT)
    b = make_batch(8, b=16)
    one, chunked = (dataclasses.replace(TD3TINY, grad_chunk=c) for c in (0, 8))
    assert chunks.grad_chunks(16, 8) == 2
    s1, s2 = s, s
    for k in (5, 6):
        s1, m1 = td3.td3_update(jax.random.key(k), s1, b, one)
        s2, m2 = td3.td3_update(jax.random.key(k), s2, b, chunked)
        for x, y in zip(jax.tree.leaves((s1, m1)), jax.tree.leaves((s2, m2))):
            np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-5, atol=1e-6)
    assert bool(m2["actor_updated"]) and np.isfinite(float(m2["actor_loss"]))
    assert not np.array_equal(np.asarray(s2.actor_params["out"]["w"]), np.asarray(s.actor_params["out"]["w"]))
    # not vacuous: the first chunk alone gives another critic update than the whole batch
    s3, _ = td3.td3_update(jax.random.key(5), s, jax.tree.map(lambda x: x[:8], b), one)
    s4, _ = td3.td3_update(jax.random.key(5), s, b, one)
    w3, w4 = (np.asarray(x.critic_params["members"][0]["layers"][1]["w"]) for x in (s3, s4))
    assert np.max(np.abs(w3 - w4)) > 1e-4


def test_td3_huge_reward_update_is_skipped_not_poisoning_adam():
    s = td3.td3_init(jax.random.key(0), TD3TINY, OBS, ACT)
    b = make_batch(2)
    new, m = td3.td3_update(jax.random.key(1), s, b.replace(reward=b.reward * 1e25), TD3TINY)
    assert bool(m["skipped"]) and int(new.step) == 0 and int(new.n_skipped_updates) == 1
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(new.critic_opt_state))
    ok, _ = td3.td3_update(jax.random.key(1), s, b, TD3TINY)
    assert int(ok.step) == 1 and int(ok.n_skipped_updates) == 0


def test_td3_skipped_update_keeps_the_whole_state_critic_or_delayed_actor_at_fault():
    s = td3.td3_init(jax.random.key(0), TD3TINY, OBS, ACT)
    b = make_batch(2)
    # the critic's loss is not finite (a non-delayed step): nothing changes, not even the critics
    kept, m = td3.td3_update(jax.random.key(1), s, b.replace(reward=b.reward.at[0].set(jnp.nan)), TD3TINY)
    assert bool(m["skipped"]) and not bool(m["actor_updated"])
    _assert_same_state_but_skip_count(kept, s, 1)
    # the delayed actor's gradient is not finite (an inf actor weight; the critic target reads the
    # target actor, so the critic's own step is finite): its critic step is dropped with it
    s1, _ = td3.td3_update(jax.random.key(1), s, b, TD3TINY)
    w = s1.actor_params["out"]["w"]
    bad = s1.replace(actor_params={**s1.actor_params, "out": {**s1.actor_params["out"], "w": w.at[0, 0].set(jnp.inf)}})
    kept, m = td3.td3_update(jax.random.key(2), bad, b, TD3TINY)
    assert bool(m["actor_updated"]) and bool(m["skipped"]) and np.isfinite(float(m["critic_loss"]))
    _assert_same_state_but_skip_count(kept, bad, 1)
    # the critic's loss is not finite on a delayed step: the actor step and both Polyak updates go too
    kept, m = td3.td3_update(jax.random.key(2), s1, b.replace(reward=b.reward.at[1].set(jnp.inf)), TD3TINY)
    assert bool(m["actor_updated"]) and bool(m["skipped"])
    _assert_same_state_but_skip_count(kept, s1, 1)
    # the same step from the finite state is applied: critics, actor and both targets move
    s2, m = td3.td3_update(jax.random.key(2), s1, b, TD3TINY)
    assert not bool(m["skipped"]) and int(s2.step) == 2
    for part in ("critic_params", "actor_params", "target_actor_params", "target_critic_params"):
        assert not np.array_equal(*(np.asarray(jax.tree.leaves(getattr(x, part))[0]) for x in (s1, s2))), part


# ------------------------------------------------------------------------------- mixed precision


def _cosine_and_max_diff(tree_a, tree_b) -> tuple[float, float]:
    """Cosine similarity and largest absolute difference of two pytrees flattened to vectors."""
    a, b = (jnp.concatenate([x.ravel() for x in jax.tree.leaves(t)]) for t in (tree_a, tree_b))
    return float(a @ b / (jnp.linalg.norm(a) * jnp.linalg.norm(b))), float(jnp.max(jnp.abs(b - a)))


def _bf16_rounded(x):
    return np.asarray(jnp.asarray(x, jnp.float32).astype(jnp.bfloat16).astype(jnp.float32), np.float64)


@pytest.mark.parametrize("lead", [(48,), (37,), (3, 16)])
def test_mixed_matmul_is_the_float32_product_of_bfloat16_rounded_operands_forward_and_backward(lead):
    # (37,): a batch the 16-row transpose blocks do not divide; (3, 16): leading axes.
    rng = np.random.default_rng(0)
    x, w, g = rng.normal(size=(*lead, 40)), rng.normal(size=(40, 32)), rng.normal(size=(*lead, 32))
    x32, w32, g32 = (jnp.asarray(a, jnp.float32) for a in (x, w, g))
    y, vjp = jax.vjp(jax.jit(nets.mixed_matmul), x32, w32)
    dx, dw = vjp(g32)
    xr, wr, gr = _bf16_rounded(x), _bf16_rounded(w), _bf16_rounded(g)
    assert y.dtype == dx.dtype == dw.dtype == jnp.float32
    # float32 accumulation of exact bfloat16 products: float32 rounding only
    np.testing.assert_allclose(y, xr @ wr, rtol=0, atol=2e-5 * np.abs(xr @ wr).max())
    np.testing.assert_allclose(dx, gr @ wr.T, rtol=0, atol=2e-5 * np.abs(gr @ wr.T).max())
    dw_ref = xr.reshape(-1, 40).T @ gr.reshape(-1, 32)
    np.testing.assert_allclose(dw, dw_ref, rtol=0, atol=2e-5 * np.abs(dw_ref).max())
    # and not the float32 product itself: the operands really were rounded
    assert np.abs(np.asarray(y) - x @ w).max() > 1e-3


@pytest.mark.parametrize("rows", [64, 37, 24, 100])  # blocks of 16, 1, 8 and 4 rows
def test_physical_transpose_is_the_transpose(rows):
    x = jnp.arange(rows * 24, dtype=jnp.float32).reshape(rows, 24)
    np.testing.assert_array_equal(jax.jit(nets._physical_transpose)(x), x.T)


def test_matmul_keeps_narrow_products_in_float32_and_rejects_unknown_dtypes():
    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.normal(size=(8, 64)), jnp.float32)
    head = jnp.asarray(rng.normal(size=(64, 1)), jnp.float32)  # a critic's output layer
    wide = jnp.asarray(rng.normal(size=(64, 64)), jnp.float32)
    np.testing.assert_array_equal(nets.matmul(x, head, "bfloat16"), x @ head)
    a = x[:, :2]
    act_share = jnp.asarray(rng.normal(size=(2, 64)), jnp.float32)  # the action's share of a first layer
    np.testing.assert_array_equal(nets.matmul(a, act_share, "bfloat16"), a @ act_share)
    assert float(jnp.max(jnp.abs(nets.matmul(x, wide, "bfloat16") - x @ wide))) > 1e-3
    np.testing.assert_array_equal(nets.matmul(x, wide, "float32"), x @ wide)
    with pytest.raises(ValueError, match="matmul_dtype"):
        nets.matmul(x, wide, "float16")
    with pytest.raises(TypeError, match="float32 operands"):
        nets.mixed_matmul(x.astype(jnp.bfloat16), wide)
    with pytest.raises(ValueError, match="SACConfig.matmul_dtype"):
        sac.SACConfig(matmul_dtype="float16")
    with pytest.raises(ValueError, match="TD3Config.matmul_dtype"):
        td3.TD3Config(matmul_dtype="bf16")


def test_bfloat16_sac_losses_and_gradients_track_the_float32_ones():
    cfg32 = sac.SACConfig(hidden=(64, 64), action_scale=(1.0, 1.0))
    cfg16 = dataclasses.replace(cfg32, matmul_dtype="bfloat16")
    s = sac.sac_init(jax.random.key(0), cfg32, 24, ACT)
    b = make_batch(3, b=64, obs_dim=24)

    def grads(cfg):
        f = lambda p: sum(sac.sac_losses(jax.random.key(1), p[0], p[1], s.target_critic_params, p[2], b, cfg)[:3])
        return jax.jit(jax.value_and_grad(f))((s.actor_params, s.critic_params, s.log_alpha))

    (l32, g32), (l16, g16) = grads(cfg32), grads(cfg16)
    assert abs(float(l16) - float(l32)) <= 2e-2 * abs(float(l32))
    cos, diff = _cosine_and_max_diff(g32, g16)
    assert 0.999 < cos and diff > 0  # close, and not the same program
    # the update itself: finite and applied, also with one temperature per action
    new, m = sac.sac_update(jax.random.key(2), s, b, cfg16)
    assert int(new.step) == 1 and not bool(m["skipped"])
    per = dataclasses.replace(cfg16, target_entropy=(-1.0, -1.0))
    new, m = sac.sac_update(jax.random.key(2), sac.sac_init(jax.random.key(0), per, 24, ACT), b, per)
    assert int(new.step) == 1 and not bool(m["skipped"]) and new.log_alpha.shape == (ACT,)


def test_bfloat16_td3_update_tracks_the_float32_one_critic_and_delayed_actor():
    t32 = td3.TD3Config(hidden=(64, 64), action_scale=(1.0, 1.0))
    t16 = dataclasses.replace(t32, matmul_dtype="bfloat16")
    # from step 1, so that this update is a delayed-actor step (policy_delay 2)
    s = td3.td3_init(jax.random.key(0), t32, 24, ACT).replace(step=jnp.int32(1))
    b = make_batch(4, b=64, obs_dim=24)
    (n32, m32), (n16, m16) = (td3.td3_update(jax.random.key(2), s, b, c) for c in (t32, t16))
    assert bool(m16["actor_updated"]) and not bool(m16["skipped"]) and int(n16.step) == 2
    for k in ("critic_loss", "actor_loss"):
        assert abs(float(m16[k]) - float(m32[k])) <= 2e-2 * abs(float(m32[k])), k
    for name in ("actor_params", "critic_params"):
        d32 = jax.tree.map(lambda a, b: b - a, getattr(s, name), getattr(n32, name))
        d16 = jax.tree.map(lambda a, b: b - a, getattr(s, name), getattr(n16, name))
        cos, diff = _cosine_and_max_diff(d32, d16)
        # Adam's first step is sign(g) * lr: signs of the bfloat16 gradients agree almost everywhere
        assert cos > 0.9 and diff > 0, (name, cos)


# --------------------------------------------------------------------------------- learning smoke


def _point_env_step(x, a):
    """1-D point that moves 0.1 * a per step toward target 0; reward -|x'|."""
    x2 = jnp.clip(x + 0.1 * a[..., 0], -2.0, 2.0)
    return x2, -jnp.abs(x2)


def _rollout_return(key, policy, n=256, horizon=20):
    x = jax.random.uniform(key, (n,), minval=-1, maxval=1)

    def body(carry, k):
        x, ret = carry
        x, r = _point_env_step(x, policy(k, x[:, None]))
        return (x, ret + r), None

    (_, ret), _ = jax.lax.scan(body, (x, jnp.zeros(n)), jax.random.split(jax.random.key(123), horizon))
    return float(jnp.mean(ret))


@pytest.mark.parametrize("matmul_dtype", ["float32", "bfloat16"])
def test_sac_learns_point_mass(matmul_dtype):
    cfg = sac.SACConfig(hidden=(64, 64), lr=3e-3, gamma=0.9, tau=0.02, batch_size=128, action_scale=(1.0,),
                        matmul_dtype=matmul_dtype)
    n_envs, horizon, iters = 16, 20, 1000

    @jax.jit
    def train(key):
        k0, k1, key = jax.random.split(key, 3)
        st_ = sac.sac_init(k0, cfg, 1, 1)
        rb = replay.init(20_000, 1, 1)
        x = jax.random.uniform(k1, (n_envs,), minval=-1, maxval=1)

        def it(carry, k):
            st_, rb, x, t = carry
            ka, kr, ks, ku = jax.random.split(k, 4)
            a = sac.sac_act(ka, st_, x[:, None], False)
            x2, r = _point_env_step(x, a)
            done = jnp.full((n_envs,), (t + 1) % horizon == 0)
            rb = replay.add(rb, replay.Transition(x[:, None], a, r, x2[:, None], jnp.zeros(n_envs, bool), done))
            x_reset = jax.random.uniform(kr, (n_envs,), minval=-1, maxval=1)
            x = jnp.where(done, x_reset, x2)
            st_, _ = sac.sac_update(ku, st_, replay.sample(ks, rb, cfg.batch_size), cfg)
            return (st_, rb, x, t + 1), None

        (st_, *_), _ = jax.lax.scan(it, (st_, rb, x, jnp.int32(0)), jax.random.split(key, iters))
        return st_

    st_ = train(jax.random.key(0))
    assert int(st_.n_skipped_updates) == 0
    ek = jax.random.key(77)
    rand = _rollout_return(ek, lambda k, o: jax.random.uniform(k, (o.shape[0], 1), minval=-1, maxval=1))
    learned = _rollout_return(ek, lambda k, o: sac.sac_act(k, st_, o, True))
    best = _rollout_return(ek, lambda k, o: -jnp.sign(o) * jnp.minimum(1.0, jnp.abs(o) / 0.1))
    print(f"random {rand:.2f} learned {learned:.2f} best {best:.2f}")
    assert learned > -3.0 > rand + 5.0  # random is about -11, optimal about -1.7


def test_bench_sac_gives_one_row_per_matmul_dtype_with_the_issue_keys():
    from gtsjax.rl.bench import bench_sac

    rows = bench_sac(batches=(16,), seconds=0.05, repeats=1)
    ours = [r for r in rows if r["impl"] == "gtsjax"]
    # both protocols: one update per call, and a scan of 5 in one call
    assert [(r["matmul_dtype"], r["updates_per_call"]) for r in ours] == [
        ("float32", 1), ("bfloat16", 1), ("float32", 5), ("bfloat16", 5)]
    assert all(r["batch"] == 16 and r["updates_per_s"] > 0 for r in ours)
    # brax comes with the test extra, so its rows are there, side by side in the same run; the
    # mixed row's ratio says that it is against brax's float32
    assert [(r["batch"], r["updates_per_call"]) for r in rows if r["impl"] == "brax"] == [(16, 1), (16, 5)]
    assert "ratio_vs_brax" in ours[0] and "ratio_vs_brax_float32" in ours[1]
    lo, mid, hi = ours[0]["ratio_vs_brax_windows"]
    assert 0 < lo <= mid <= hi


def test_window_ratios_take_each_round_apart_and_interleaving_times_every_step():
    from gtsjax.bench import interleaved_windows, window_ratios

    # round by round, not of medians: (1/2, 4/2, 9/3) -> min 0.5, median 2, max 3
    assert window_ratios([1.0, 4.0, 9.0], [2.0, 2.0, 3.0]) == [0.5, 2.0, 3.0]
    with pytest.raises(ValueError):
        window_ratios([1.0], [1.0, 2.0])
    calls = {"a": 0, "b": 0}

    def counter(name):
        def step(c):
            calls[name] += 1
            return c + 1
        return step

    w = interleaved_windows({"a": (counter("a"), 0), "b": (counter("b"), 0)}, seconds=0.01, repeats=3)
    assert list(w) == ["a", "b"] and all(len(v) == 3 and min(v) > 0 for v in w.values())
    assert calls["a"] >= 2 + 3 and calls["b"] >= 2 + 3  # warm-up, one sizing call, >= 1 per window


def test_bench_stepper_runs_per_call_updates_in_one_call():
    from gtsjax.rl.bench import _ours_step

    step, carry = _ours_step(16, "float32", per_call=5)
    for _ in range(2):
        carry = step(carry)
    assert int(carry[1].step) == 10  # 2 calls x 5 updates (bench_sac multiplies calls/s by 5)


def _dot_operand_types(hlo: str) -> list[tuple[str, ...]]:
    """The element types of every dot's operands in compiled HLO text, looked up per computation."""
    import re

    out, defs = [], {}
    for line in hlo.splitlines():
        if line.rstrip().endswith("{"):
            defs = {m.group(1): m.group(2) for m in re.finditer(r"(\w[\w.\-]*): (\w+)\[", line)}
        m = re.match(r"\s*(?:ROOT )?%([\w.\-]+) = (\w+)\[", line)
        if m:
            defs[m.group(1)] = m.group(2)
        d = re.search(r" dot\(%([\w.\-]+), %([\w.\-]+)\)", line)
        if d:
            out.append((defs.get(d.group(1)), defs.get(d.group(2))))
    return out


def test_mixed_matmul_gradient_compiles_every_product_with_bfloat16_operands():
    # The speed of mixed precision rests on XLA keeping all three products (forward, dx, dw) in
    # bfloat16; written plainly, XLA CPU upcasts the backward ones to float32.
    x, w = jnp.ones((256, 256), jnp.float32), jnp.ones((256, 256), jnp.float32)
    f = jax.jit(jax.grad(lambda x, w: jnp.sum(nets.mixed_matmul(x, w) ** 2), argnums=(0, 1)))
    types = _dot_operand_types(f.lower(x, w).compile().as_text())
    assert len(types) == 3 and all(t == ("bf16", "bf16") for t in types), types
    plain = jax.jit(jax.grad(lambda x, w: jnp.sum(jnp.dot(x.astype(jnp.bfloat16), w.astype(jnp.bfloat16),
                                                              preferred_element_type=jnp.float32) ** 2), argnums=(0, 1)))
    assert any(t != ("bf16", "bf16") for t in _dot_operand_types(plain.lower(x, w).compile().as_text()))
