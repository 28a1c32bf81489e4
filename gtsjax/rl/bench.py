"""Benchmarks of the learner (numbers, not assertions): SAC updates/s and replay insert time.

    python -m gtsjax.rl.bench            # prints a table; brax's SAC side by side if importable

`bench_sac` times one full SAC update (critic + actor + temperature + Polyak, as one jitted call
with the state donated) on obs_dim=96, act_dim=2, 2 x 256 networks, warm-up and compile excluded,
the median of several timed repeats. brax's own SAC update (its losses, `gradient_update_fn` and the
`sgd_step` of brax/training/agents/sac/train.py, sequential alpha -> critic -> actor) runs in the same
process on the same sizes when brax is importable. Ours runs twice, with float32 products and with
mixed precision (`SACConfig.matmul_dtype = "bfloat16"`); brax's runs in float32, so only the
float32 row's `ratio_vs_brax` compares like with like, and the mixed row's ratio is named
`ratio_vs_brax_float32`.

Two protocols, both for every implementation (`updates_per_call`): one update per jitted call (the
issue's measurement), and a `lax.scan` of several updates in one call, as both trainers run them.
They differ by what a call costs besides the arithmetic: XLA CPU allocates a program's temporaries
per call, and a one-pass update at batch 4096 touches ~70-90 MB of fresh pages each time (minor page
faults), which a scan spreads over its updates; our chunked update (`SACConfig.grad_chunk`) needs
~2 MB (docs/benchmarks.md, session 13).
"""

from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp

from gtsjax import replay
from gtsjax.bench import interleaved_windows, window_ratios
from gtsjax.rl import sac

OBS_DIM, ACT_DIM, HIDDEN = 96, 2, (256, 256)


def _random_batch(key: jax.Array, b: int) -> replay.Transition:
    k = jax.random.split(key, 4)
    return replay.Transition(
        obs=jax.random.normal(k[0], (b, OBS_DIM)),
        action=jax.random.uniform(k[1], (b, ACT_DIM), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (b,)),
        next_obs=jax.random.normal(k[3], (b, OBS_DIM)),
        terminated=jnp.zeros((b,), jnp.bool_),
        truncated=jnp.zeros((b,), jnp.bool_),
    )


def _stepper(update, state, key, per_call: int, compiler_options: dict | None = None):
    """(step, carry) for `interleaved_windows`: each step one jitted call of `per_call` updates
    (update(key, state) -> state; a `lax.scan` when per_call > 1), the state donated.
    compiler_options: XLA options for this program alone (`jax.jit(compiler_options=)`)."""
    if per_call == 1:
        call = jax.jit(update, donate_argnums=1, compiler_options=compiler_options)
    else:
        call = jax.jit(lambda k, s: jax.lax.scan(lambda s, kk: (update(kk, s), None), s,
                                                 jax.random.split(k, per_call))[0], donate_argnums=1,
                       compiler_options=compiler_options)

    def step(carry):
        key, s = carry
        key, k = jax.random.split(key)
        return key, call(k, s)

    return step, (key, state)


def _ours_step(batch_size: int, matmul_dtype: str = "float32", per_call: int = 1):
    cfg = sac.SACConfig(hidden=HIDDEN, batch_size=batch_size, matmul_dtype=matmul_dtype)
    state = sac.sac_init(jax.random.key(0), cfg, OBS_DIM, ACT_DIM)
    batch = _random_batch(jax.random.key(1), batch_size)
    return _stepper(lambda k, s: sac.sac_update_unjitted(k, s, batch, cfg)[0], state, jax.random.key(2), per_call)


def _brax_sgd_step(batch_size: int):
    """brax's SAC sgd_step on our sizes, or ImportError when brax is missing."""
    import optax

    from gtsjax.env.brax_env import quiet_stdout  # brax's jax 0.10 shim comes with it

    with quiet_stdout():
        from brax.training import gradients
        from brax.training import types as btypes
        from brax.training.acme import running_statistics, specs
        from brax.training.agents.sac import losses as sac_losses
        from brax.training.agents.sac import networks as sac_networks

    net = sac_networks.make_sac_networks(OBS_DIM, ACT_DIM, hidden_layer_sizes=HIDDEN)
    alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
        sac_network=net, reward_scaling=1.0, discounting=0.99, action_size=ACT_DIM)
    opt = optax.adam(1e-3)
    alpha_update = gradients.gradient_update_fn(alpha_loss, opt, pmap_axis_name=None)
    critic_update = gradients.gradient_update_fn(critic_loss, opt, pmap_axis_name=None)
    actor_update = gradients.gradient_update_fn(actor_loss, opt, pmap_axis_name=None)
    tau = 0.005

    kp, kq = jax.random.split(jax.random.PRNGKey(0))
    policy_params = net.policy_network.init(kp)
    q_params = net.q_network.init(kq)
    log_alpha = jnp.asarray(0.0, jnp.float32)
    norm = running_statistics.init_state(specs.Array((OBS_DIM,), jnp.float32))
    state = dict(pp=policy_params, pos=opt.init(policy_params), qp=q_params, qos=opt.init(q_params),
                 tq=jax.tree.map(jnp.copy, q_params), la=log_alpha, laos=opt.init(log_alpha))

    b = _random_batch(jax.random.key(1), batch_size)
    tr = btypes.Transition(observation=b.obs, action=b.action, reward=b.reward,
                           discount=jnp.ones((batch_size,)), next_observation=b.next_obs,
                           extras={"state_extras": {"truncation": jnp.zeros((batch_size,))}, "policy_extras": {}})

    def sgd_step(key, s):  # as in brax/training/agents/sac/train.py
        key_alpha, key_critic, key_actor = jax.random.split(key, 3)
        _, la, laos = alpha_update(s["la"], s["pp"], norm, tr, key_alpha, optimizer_state=s["laos"])
        alpha = jnp.exp(s["la"])
        _, qp, qos = critic_update(s["qp"], s["pp"], norm, s["tq"], alpha, tr, key_critic, optimizer_state=s["qos"])
        _, pp, pos = actor_update(s["pp"], norm, s["qp"], alpha, tr, key_actor, optimizer_state=s["pos"])
        tq = jax.tree.map(lambda x, y: x * (1 - tau) + y * tau, s["tq"], qp)
        return dict(pp=pp, pos=pos, qp=qp, qos=qos, tq=tq, la=la, laos=laos)

    return sgd_step, state


def _brax_step(batch_size: int, per_call: int = 1):
    update, state = _brax_sgd_step(batch_size)
    return _stepper(update, state, jax.random.PRNGKey(2), per_call)


def bench_sac(batches=(256, 4096), seconds: float = 6.0, repeats: int = 7,
              matmul_dtypes=("float32", "bfloat16"), updates_per_call=(1, 5)) -> list[dict]:
    """[{impl, batch, matmul_dtype, updates_per_call, updates_per_s}] for our SAC (once per matmul
    dtype) and, when importable, brax's (float32), on the same sizes, each timed with one update
    per jitted call and with a scan of several, all of one batch size in alternating windows
    (updates_per_s counts updates, not calls). When brax ran, our float32 row carries
    `ratio_vs_brax` and a mixed-precision row `ratio_vs_brax_float32`, against brax's row of the
    same protocol (the ratio of the medians), and beside each `..._windows`: [min, median, max] of
    the ratio within each round of windows (ours and brax's of the same protocol, timed one after
    the other but for our other dtype between them), the spread the host's noise gives it."""
    out = []
    for b in batches:
        steps = {}
        for n in updates_per_call:
            steps.update({(f"gtsjax/{d}", n): _ours_step(b, d, n) for d in matmul_dtypes})
            try:  # (brax's import chatter goes to stderr: `_brax_sgd_step`)
                steps[("brax", n)] = _brax_step(b, n)
            except ImportError:
                pass
        windows = interleaved_windows(steps, seconds, repeats)
        rates = {k: statistics.median(v) * k[1] for k, v in windows.items()}
        for n in updates_per_call:
            brax = rates.get(("brax", n))
            for d in matmul_dtypes:
                r = rates[(f"gtsjax/{d}", n)]
                out.append({"impl": "gtsjax", "batch": b, "matmul_dtype": d, "updates_per_call": n,
                            "updates_per_s": round(r, 2)})
                if brax is not None:
                    key = "ratio_vs_brax" if d == "float32" else "ratio_vs_brax_float32"
                    out[-1][key] = round(r / brax, 3)
                    out[-1][key + "_windows"] = window_ratios(windows[(f"gtsjax/{d}", n)], windows[("brax", n)])
            if brax is not None:
                out.append({"impl": "brax", "batch": b, "matmul_dtype": "float32", "updates_per_call": n,
                            "updates_per_s": round(brax, 2)})
    return out


def _median_ms(fn, carry, n: int, repeats: int, per: int = 1) -> float:
    """Median over `repeats` timed runs of `n` calls `carry = fn(carry)` of ms per call / `per`
    (10 calls of warm-up first)."""
    for _ in range(10):
        carry = fn(carry)
    jax.block_until_ready(carry)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            carry = fn(carry)
        jax.block_until_ready(carry)
        times.append((time.perf_counter() - t0) / (n * per) * 1e3)
    return statistics.median(times)


def _insert_scan(batch: replay.Transition, length: int):
    """A jitted function (buffer donated) running `length` adds in one `lax.scan`, as the training
    chunk runs them: step i writes `batch`'s rows plus i (fresh rows, so no add can be hoisted)."""
    def body(state, i):
        rows = jax.tree.map(lambda x: x if x.dtype == jnp.bool_ else x + i.astype(x.dtype), batch)
        return replay.add(state, rows), None

    return jax.jit(lambda state: jax.lax.scan(body, state, jnp.arange(length))[0], donate_argnums=0)


def full_buffer(capacity: int, rows: int, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> replay.ReplayState:
    """A buffer presented as full whose next add of `rows` rows wraps at its end (the insert benchmarks' start)."""
    s = replay.init(capacity, obs_dim, act_dim)
    return s.replace(size=jnp.int32(capacity), insert_pos=jnp.int32(capacity - rows // 2))


def bench_replay_insert(capacity: int = 1_000_000, rows: int = 80, obs_dim: int = OBS_DIM,
                        act_dim: int = ACT_DIM, n: int = 2000, repeats: int = 5,
                        scan_length: int = 1000) -> dict:
    """Medians, in ms, of `rows` rows added to a full `capacity` buffer (wrapping at its end):
    - `ms_per_insert`: one `add` per jitted call, the buffer donated (`replay.add_jit`);
    - `ms_per_insert_in_scan`: per add within one jitted `lax.scan` of `scan_length` adds, how the
      training chunk runs them (no call per add; making each step's fresh rows is included);
    - `ms_per_call_floor`: a donated jitted call with the same arguments that only advances
      `insert_pos`: what such a call costs on this host without writing any row.
    """
    b = _random_batch(jax.random.key(0), rows)
    if obs_dim != OBS_DIM or act_dim != ACT_DIM:
        b = replay.Transition(jnp.zeros((rows, obs_dim)), jnp.zeros((rows, act_dim)), b.reward,
                              jnp.zeros((rows, obs_dim)), b.terminated, b.truncated)

    full = lambda: full_buffer(capacity, rows, obs_dim, act_dim)
    # keep_unused: the batch is passed as the insert passes it, though this call does not read it
    bump = jax.jit(lambda s, _: s.replace(insert_pos=(s.insert_pos + rows) % capacity), donate_argnums=0,
                   keep_unused=True)
    scan = _insert_scan(b, scan_length)
    out = {"ms_per_insert": _median_ms(lambda s: replay.add_jit(s, b), full(), n, repeats)}
    out["ms_per_insert_in_scan"] = _median_ms(scan, full(), max(1, n // scan_length), repeats, per=scan_length)
    out["ms_per_call_floor"] = _median_ms(lambda s: bump(s, b), full(), n, repeats)
    return out


def main() -> None:
    print(f"devices: {jax.devices()}")
    s = jax.eval_shape(lambda: replay.init(1_000_000, OBS_DIM, ACT_DIM))
    nbytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(s))
    print(f"replay buffer 1e6 x {OBS_DIM}: {nbytes:,} bytes")
    ins = bench_replay_insert()
    print(f"replay insert 80 rows into full 1e6 buffer: {ins['ms_per_insert']:.4f} ms per call, "
          f"{ins['ms_per_insert_in_scan']:.4f} ms in a scan, a call without the insert "
          f"{ins['ms_per_call_floor']:.4f} ms")
    for r in bench_sac():
        print(f"{r['impl']:>7} {r['matmul_dtype']:>8}  batch {r['batch']:>5}  {r['updates_per_call']} per call  "
              f"{r['updates_per_s']:8.1f} updates/s")


if __name__ == "__main__":
    main()
