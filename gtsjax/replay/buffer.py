"""Device-resident FIFO ring buffer of transitions, as pure functions over a pytree.

Layout (C = capacity, B = rows per `add`):
  obs:        (C, obs_dim)  `obs_dtype` (float32 by default)
  action:     (C, act_dim)  float32, in policy units ([-1, 1] per component)
  reward:     (C,)          float32
  next_obs:   (C, obs_dim)  `obs_dtype`
  terminated: (C,)          bool  - the MDP ended; do not bootstrap
  truncated:  (C,)          bool  - the episode was cut (time limit); still bootstrap from next_obs
  insert_pos: ()            int32 - next row to write
  size:       ()            int32 - rows written so far, saturates at C

Memory at C = 1e6, obs_dim = 96, act_dim = 2 with float32 observations:
  2 * 1e6 * 96 * 4 (obs, next_obs) + 1e6 * 2 * 4 (action) + 1e6 * 4 (reward) + 2 * 1e6 (flags)
  = 782,000,008 bytes, under the 0.8e9-byte budget. `next_obs` is stored explicitly (not derived
  from the next row) because rows from many parallel cars and auto-resets interleave; storing
  observations in bfloat16 (`obs_dtype=jnp.bfloat16`) halves them to 398 MB when more room is needed.

`add` writes B rows at (insert_pos + arange(B)) % C with one scatter per field: O(B) work. Wrap it in a
`jax.jit(..., donate_argnums=0)` (see `add_jit`) so XLA updates the buffer in place instead of copying.
The random key is an argument of `sample`, never part of the state.

n-step returns (`sample_nstep`): when every `add` writes the same number S of rows (one row per
car per world step, in car order, as the trainer does), the row of the same car k steps later is
k * S rows further on (mod C), so an n-step target needs no extra storage: it sums the rewards of
rows i, i + S, ..., stopping at the first row that ends an episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """A batch of transitions. Leading axis B on every field (no axis for a single transition).

    obs (B, obs_dim), action (B, act_dim), reward (B,), next_obs (B, obs_dim),
    terminated (B,) bool, truncated (B,) bool.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    discount: jax.Array | None = None
    """(B,) float32 or None: the factor on the bootstrapped value in the critic target. None: the
    learner's gamma (a one-step transition); `sample_nstep` sets gamma^m for m summed rewards."""


def bootstrap_discount(batch: Transition, gamma: float):
    """The factor on the bootstrapped value: `batch.discount` (B,) where set, else gamma."""
    return gamma if batch.discount is None else batch.discount


def check_learner_batch(batch: Transition, obs_dim: int, act_dim: int, who: str) -> None:
    """Raise ValueError naming the first field of `batch` that is not (B, obs_dim), (B, act_dim) or (B,).

    A learner's targets broadcast: a (B, 1) reward or discount would silently make (B, B) targets.
    """
    if batch.obs.ndim != 2 or batch.obs.shape[1] != obs_dim:
        raise ValueError(f"{who}: batch.obs must be (B, {obs_dim}), got {tuple(batch.obs.shape)}")
    b = batch.obs.shape[0]
    for name, shape in [("action", (b, act_dim)), ("reward", (b,)), ("next_obs", (b, obs_dim)),
                        ("terminated", (b,)), ("truncated", (b,))] + ([("discount", (b,))] if batch.discount is not None else []):
        if tuple(getattr(batch, name).shape) != shape:
            raise ValueError(f"{who}: batch.{name} must be {shape}, got {tuple(getattr(batch, name).shape)}")


@struct.dataclass
class ReplayState:
    """Ring-buffer storage plus write index and fill level (see the module docstring for shapes)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    insert_pos: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return self.reward.shape[0]


def init(capacity: int, obs_dim: int, act_dim: int, obs_dtype=jnp.float32) -> ReplayState:
    """An empty buffer of `capacity` rows (all zeros, insert_pos = size = 0)."""
    if capacity <= 0 or obs_dim <= 0 or act_dim <= 0:
        raise ValueError(f"replay.init: capacity, obs_dim, act_dim must be > 0, got {capacity}, {obs_dim}, {act_dim}")
    if capacity >= 2**31 - 2**20:
        raise ValueError(f"replay.init: capacity {capacity} does not fit int32 indices")
    return ReplayState(
        obs=jnp.zeros((capacity, obs_dim), obs_dtype),
        action=jnp.zeros((capacity, act_dim), jnp.float32),
        reward=jnp.zeros((capacity,), jnp.float32),
        next_obs=jnp.zeros((capacity, obs_dim), obs_dtype),
        terminated=jnp.zeros((capacity,), jnp.bool_),
        truncated=jnp.zeros((capacity,), jnp.bool_),
        insert_pos=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def _check_batch(state: ReplayState, batch: Transition) -> int:
    if batch.discount is not None:
        # The buffer stores one-step rows; a discount given here would be dropped without a word.
        raise ValueError("replay.add: batch.discount must be None (the buffer stores one-step transitions; "
                         "sample_nstep computes each n-step row's discount)")
    b = batch.reward.shape[0] if batch.reward.ndim == 1 else None
    if b is None:
        raise ValueError(f"replay.add: batch.reward must have shape (B,), got {batch.reward.shape}")
    want = {
        "obs": (b,) + state.obs.shape[1:],
        "action": (b,) + state.action.shape[1:],
        "reward": (b,),
        "next_obs": (b,) + state.next_obs.shape[1:],
        "terminated": (b,),
        "truncated": (b,),
    }
    for name, shape in want.items():
        got = getattr(batch, name).shape
        if tuple(got) != shape:
            raise ValueError(f"replay.add: batch.{name} has shape {tuple(got)}, expected {shape}")
    if b > state.capacity:
        raise ValueError(f"replay.add: batch of {b} rows exceeds capacity {state.capacity}")
    return b


def add(state: ReplayState, batch: Transition) -> ReplayState:
    """Write the B rows of `batch` at (insert_pos + arange(B)) % C, overwriting the oldest rows."""
    b = _check_batch(state, batch)
    c = state.capacity
    idx = (state.insert_pos + jnp.arange(b, dtype=jnp.int32)) % c

    def put(buf, x):
        return buf.at[idx].set(x.astype(buf.dtype), unique_indices=True, mode="promise_in_bounds")

    return state.replace(
        obs=put(state.obs, batch.obs),
        action=put(state.action, batch.action),
        reward=put(state.reward, batch.reward),
        next_obs=put(state.next_obs, batch.next_obs),
        terminated=put(state.terminated, batch.terminated),
        truncated=put(state.truncated, batch.truncated),
        insert_pos=((state.insert_pos + b) % c).astype(jnp.int32),
        size=jnp.minimum(state.size + b, c).astype(jnp.int32),
    )


#: `add` jitted with the buffer donated: updates in place, O(B). Do not reuse the argument afterwards.
add_jit = jax.jit(add, donate_argnums=0)


def sample(key: jax.Array, state: ReplayState, batch_size: int) -> Transition:
    """`batch_size` rows drawn uniformly with replacement from the `size` written rows.

    Observations come back as float32. With an empty buffer every index is 0 (a zero row): check
    `can_sample` first.
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1), dtype=jnp.int32)
    take = lambda buf: jnp.take(buf, idx, axis=0, mode="clip")
    return Transition(
        obs=take(state.obs).astype(jnp.float32),
        action=take(state.action),
        reward=take(state.reward),
        next_obs=take(state.next_obs).astype(jnp.float32),
        terminated=take(state.terminated),
        truncated=take(state.truncated),
    )


def sample_nstep(key: jax.Array, state: ReplayState, batch_size: int, n: int, stride: int,
                 gamma: float) -> Transition:
    """`batch_size` n-step transitions whose first rows are drawn uniformly from the written rows
    that have n - 1 successors (rows i + k * stride, k < n, all written after row i).

    stride: rows per `add` (S above; the trainer's n_sims * n_egos). Each sample's
      reward     = sum_{k<m} gamma^k r_{i+kS}, m = n or the steps up to and including the first
                   row that is terminated or truncated,
      next_obs, terminated, truncated = those of row i + (m-1) S,
      discount   = gamma^m,
    so that the critic target r + discount * (1 - terminated) * V(next_obs) bootstraps through a
    truncation and not through a termination, as the one-step one does. The soft value's entropy
    bonus is only that of the bootstrapped state (the intermediate steps' are not summed; their
    actions came from older policies). n = 1 gives `sample`'s fields with discount = gamma (drawn
    over all written rows, but with another index stream than `sample`).
    """
    if n < 1 or stride < 1:
        raise ValueError(f"replay.sample_nstep: n and stride must be >= 1, got {n}, {stride}")
    c = state.capacity
    if (n - 1) * stride >= c:
        raise ValueError(f"replay.sample_nstep: (n - 1) * stride = {(n - 1) * stride} rows of look-ahead "
                         f"do not fit capacity {c}")
    valid = jnp.maximum(state.size - (n - 1) * stride, 1)
    oldest = (state.insert_pos - state.size) % c  # 0 until the buffer is full, then insert_pos
    first = (oldest + jax.random.randint(key, (batch_size,), 0, valid, dtype=jnp.int32)) % c
    rows = (first[None] + stride * jnp.arange(n, dtype=jnp.int32)[:, None]) % c  # (n, B)
    take = lambda buf, idx: jnp.take(buf, idx, axis=0, mode="clip")
    r, term, trunc = take(state.reward, rows), take(state.terminated, rows), take(state.truncated, rows)
    done = term | trunc
    # Row k counts if no earlier row ended the episode.
    alive = jnp.cumprod(jnp.concatenate([jnp.ones((1, batch_size), bool), ~done[:-1]]), axis=0).astype(bool)
    powers = jnp.asarray(gamma, jnp.float32) ** jnp.arange(n, dtype=jnp.float32)
    ret = jnp.sum(jnp.where(alive, powers[:, None] * r, 0.0), axis=0)
    m = jnp.sum(alive, axis=0).astype(jnp.int32)  # rewards summed, 1..n
    last = jnp.take_along_axis(rows, (m - 1)[None], axis=0)[0]
    return Transition(
        obs=take(state.obs, first).astype(jnp.float32),
        action=take(state.action, first),
        reward=ret,
        next_obs=take(state.next_obs, last).astype(jnp.float32),
        terminated=take(state.terminated, last),
        truncated=take(state.truncated, last),
        discount=jnp.asarray(gamma, jnp.float32) ** m.astype(jnp.float32),
    )


def is_full(state: ReplayState) -> jax.Array:
    """True once every row has been written at least once."""
    return state.size >= state.capacity


def can_sample(state: ReplayState, min_size: int) -> jax.Array:
    """True once at least `min_size` rows (e.g. the paper's 4e4 start steps) are stored."""
    return state.size >= min_size


def nbytes(state: ReplayState) -> int:
    """Total bytes of the buffer's arrays."""
    return int(sum(x.nbytes for x in jax.tree.leaves(state)))
