"""Device-resident FIFO ring buffer of transitions, as pure functions over a pytree.

A transition is one row of W = 2 * obs_dim + act_dim + 3 float32 numbers:

    [ obs (obs_dim) | next_obs (obs_dim) | action (act_dim) | reward | terminated | truncated ]

with the flags as 1.0 / 0.0. `terminated`: the MDP ended, do not bootstrap; `truncated`: the
episode was cut (time limit), still bootstrap from next_obs. `Transition` holds B such rows in ONE
array and shows the fields as views (`batch.obs`, `batch.reward`, ...); `Transition.make` packs
them. The buffer is one block of rows plus a counter vector:

  rows:     (C, W) float32 - row r is one transition (C = capacity)
  counters: (2,)   int32   - [insert_pos (next row to write), size (rows written, saturates at C)]

So a jitted `add` takes three arrays, not fourteen: on CPU a call's fixed cost grows with its
array count (docs/benchmarks.md, session 18), and one scatter writes a whole row.

Memory at C = 1e6, obs_dim = 96, act_dim = 2: 1e6 * 197 * 4 + 8 = 788,000,008 bytes, under the
0.8e9-byte budget. `next_obs` is stored explicitly (not derived from the next row) because rows
from many parallel cars and auto-resets interleave. `obs_dtype=jnp.bfloat16` halves the
observations when more room is needed (404,000,008 bytes at 1e6): rows are then raw 32-bit words
(uint32), obs and next_obs as bfloat16 pairs (an odd obs_dim padded by one) and the rest as the
float32 bits, so that no floating-point operation ever touches a packed word.

`add` writes B rows at (insert_pos + arange(B)) % C with one scatter: O(B) work. Wrap it in a
`jax.jit(..., donate_argnums=0)` (see `add_jit`) so XLA updates the buffer in place instead of
copying it. The random key is an argument of `sample`, never part of the state.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

_FLAGS = 3  # reward, terminated, truncated: the last three columns


@struct.dataclass
class Transition:
    """B transitions as rows of one float32 array (layout in the module docstring).

    data: (B, 2 * obs_dim + act_dim + 3) float32 (any leading shape, () for one transition).
    Views: obs (B, obs_dim), next_obs (B, obs_dim), action (B, act_dim), reward (B,),
    terminated (B,) bool, truncated (B,) bool.
    """

    data: jax.Array
    obs_dim: int = struct.field(pytree_node=False)

    @classmethod
    def make(cls, obs, action, reward, next_obs, terminated, truncated) -> "Transition":
        """Pack the fields (leading shape L = reward's shape) into rows; ValueError names a field
        whose shape does not fit."""
        reward = jnp.asarray(reward, jnp.float32)
        lead = reward.shape
        obs, action = jnp.asarray(obs, jnp.float32), jnp.asarray(action, jnp.float32)
        for name, x, tail in [("obs", obs, "(obs_dim,)"), ("action", action, "(act_dim,)")]:
            if x.ndim != len(lead) + 1 or x.shape[:-1] != lead:
                raise ValueError(f"Transition.make: {name} has shape {x.shape}, expected {lead} + {tail} "
                                 "(reward's shape sets the leading axes)")
        for name, x, want in [("next_obs", next_obs, obs.shape), ("terminated", terminated, lead),
                              ("truncated", truncated, lead)]:
            if tuple(jnp.shape(x)) != want:
                raise ValueError(f"Transition.make: {name} has shape {tuple(jnp.shape(x))}, expected {want}")
        flag = lambda x: jnp.asarray(x).astype(jnp.float32)[..., None]
        data = jnp.concatenate([obs, jnp.asarray(next_obs, jnp.float32), action, reward[..., None],
                                flag(terminated), flag(truncated)], axis=-1)
        return cls(data, obs.shape[-1])

    @property
    def act_dim(self) -> int:
        return self.data.shape[-1] - 2 * self.obs_dim - _FLAGS

    @property
    def obs(self) -> jax.Array:
        return self.data[..., : self.obs_dim]

    @property
    def next_obs(self) -> jax.Array:
        return self.data[..., self.obs_dim : 2 * self.obs_dim]

    @property
    def action(self) -> jax.Array:
        return self.data[..., 2 * self.obs_dim : -_FLAGS]

    @property
    def reward(self) -> jax.Array:
        return self.data[..., -3]

    @property
    def terminated(self) -> jax.Array:
        return self.data[..., -2] > 0.5

    @property
    def truncated(self) -> jax.Array:
        return self.data[..., -1] > 0.5


def _replace_fields(self: Transition, **changes) -> Transition:
    """A copy with some fields changed, by name: `batch.replace(reward=r)`, as for any dataclass
    (`data` / `obs_dim` replace the packed form itself)."""
    if set(changes) <= {"data", "obs_dim"}:
        return dataclasses.replace(self, **changes)
    fields = ("obs", "action", "reward", "next_obs", "terminated", "truncated")
    unknown = set(changes) - set(fields)
    if unknown:
        raise TypeError(f"Transition.replace: unknown field(s) {sorted(unknown)}; fields are {list(fields)}")
    return Transition.make(**{f: changes[f] if f in changes else getattr(self, f) for f in fields})


Transition.replace = _replace_fields  # after the decorator, which installs its own `replace`


@struct.dataclass
class ReplayState:
    """Ring-buffer rows plus [insert_pos, size] (see the module docstring for the layout)."""

    rows: jax.Array
    counters: jax.Array
    obs_dim: int = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)
    obs_dtype: str = struct.field(pytree_node=False, default="float32")

    @property
    def capacity(self) -> int:
        return self.rows.shape[0]

    @property
    def insert_pos(self) -> jax.Array:
        """() int32: the next row to write."""
        return self.counters[0]

    @property
    def size(self) -> jax.Array:
        """() int32: rows written so far, saturating at the capacity."""
        return self.counters[1]

    def with_counters(self, insert_pos, size) -> "ReplayState":
        """The same rows with these counters (e.g. to present a buffer as full in a benchmark)."""
        return self.replace(counters=jnp.stack([jnp.asarray(insert_pos), jnp.asarray(size)]).astype(jnp.int32))


_OBS_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def _obs_words(obs_dim: int, obs_dtype: str) -> int:
    return obs_dim if obs_dtype == "float32" else (obs_dim + 1) // 2


def init(capacity: int, obs_dim: int, act_dim: int, obs_dtype=jnp.float32) -> ReplayState:
    """An empty buffer of `capacity` rows (all zeros, insert_pos = size = 0)."""
    if capacity <= 0 or obs_dim <= 0 or act_dim <= 0:
        raise ValueError(f"replay.init: capacity, obs_dim, act_dim must be > 0, got {capacity}, {obs_dim}, {act_dim}")
    if capacity >= 2**31 - 2**20:
        raise ValueError(f"replay.init: capacity {capacity} does not fit int32 indices")
    name = jnp.dtype(obs_dtype).name
    if name not in _OBS_DTYPES:
        raise ValueError(f"replay.init: obs_dtype must be float32 or bfloat16, got {name}")
    width = 2 * _obs_words(obs_dim, name) + act_dim + _FLAGS
    store = jnp.float32 if name == "float32" else jnp.uint32
    return ReplayState(rows=jnp.zeros((capacity, width), store), counters=jnp.zeros((2,), jnp.int32),
                       obs_dim=obs_dim, act_dim=act_dim, obs_dtype=name)


def _encode(state: ReplayState, data: jax.Array) -> jax.Array:
    """Transition rows (B, W) float32 -> stored rows (B, W_s) of the buffer's dtype."""
    if state.obs_dtype == "float32":
        return data
    od, b = state.obs_dim, data.shape[0]
    obs = data[:, : 2 * od].reshape(b, 2, od).astype(jnp.bfloat16)
    obs = jnp.pad(obs, ((0, 0), (0, 0), (0, od % 2))).reshape(b, 2, -1, 2)
    words = jax.lax.bitcast_convert_type(obs, jnp.uint32).reshape(b, -1)
    rest = jax.lax.bitcast_convert_type(data[:, 2 * od :], jnp.uint32)
    return jnp.concatenate([words, rest], axis=-1)


def _decode(state: ReplayState, stored: jax.Array) -> jax.Array:
    """Stored rows (B, W_s) -> transition rows (B, W) float32 (observations widened from bfloat16)."""
    if state.obs_dtype == "float32":
        return stored
    od, b = state.obs_dim, stored.shape[0]
    ow = _obs_words(od, state.obs_dtype)
    obs = jax.lax.bitcast_convert_type(stored[:, : 2 * ow].reshape(b, 2, ow), jnp.bfloat16)
    obs = obs.reshape(b, 2, 2 * ow)[:, :, :od].astype(jnp.float32).reshape(b, 2 * od)
    rest = jax.lax.bitcast_convert_type(stored[:, 2 * ow :], jnp.float32)
    return jnp.concatenate([obs, rest], axis=-1)


def _check_batch(state: ReplayState, batch: Transition) -> int:
    if not isinstance(batch, Transition):
        raise TypeError(f"replay.add: batch must be a Transition (Transition.make(...)), got {type(batch).__name__}")
    if batch.data.ndim != 2:
        raise ValueError(f"replay.add: batch.data must have shape (B, W), got {batch.data.shape}")
    b = batch.data.shape[0]
    for name, got, want in [("obs", batch.obs_dim, state.obs_dim), ("action", batch.act_dim, state.act_dim)]:
        if got != want:
            raise ValueError(f"replay.add: batch.{name} has shape {(b, got)}, expected {(b, want)}")
    if b > state.capacity:
        raise ValueError(f"replay.add: batch of {b} rows exceeds capacity {state.capacity}")
    return b


def add(state: ReplayState, batch: Transition) -> ReplayState:
    """Write the B rows of `batch` at (insert_pos + arange(B)) % C, overwriting the oldest rows."""
    b = _check_batch(state, batch)
    c = state.capacity
    idx = (state.insert_pos + jnp.arange(b, dtype=jnp.int32)) % c
    rows = state.rows.at[idx].set(_encode(state, batch.data.astype(jnp.float32)), unique_indices=True,
                                  mode="promise_in_bounds")
    return state.with_counters((state.insert_pos + b) % c, jnp.minimum(state.size + b, c)).replace(rows=rows)


#: `add` jitted with the buffer donated: updates in place, O(B). Do not reuse the argument afterwards.
add_jit = jax.jit(add, donate_argnums=0)


def sample(key: jax.Array, state: ReplayState, batch_size: int) -> Transition:
    """`batch_size` rows drawn uniformly with replacement from the `size` written rows.

    Observations come back as float32. With an empty buffer every index is 0 (a zero row): check
    `can_sample` first.
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1), dtype=jnp.int32)
    return Transition(_decode(state, jnp.take(state.rows, idx, axis=0, mode="clip")), state.obs_dim)


def contents(state: ReplayState) -> Transition:
    """All C rows, written or not, as transitions (row r of the ring at index r): for inspection
    and tests; a copy of the whole buffer."""
    return Transition(_decode(state, state.rows), state.obs_dim)


def is_full(state: ReplayState) -> jax.Array:
    """True once every row has been written at least once."""
    return state.size >= state.capacity


def can_sample(state: ReplayState, min_size: int) -> jax.Array:
    """True once at least `min_size` rows (e.g. the paper's 4e4 start steps) are stored."""
    return state.size >= min_size


def nbytes(state: ReplayState) -> int:
    """Total bytes of the buffer's arrays."""
    return int(sum(x.nbytes for x in jax.tree.leaves(state)))


@struct.dataclass
class ReplayStateV1:
    """The buffer's layout before session 18 (one array per field), as checkpoints of that time
    hold it: obs / next_obs (C, obs_dim) `obs_dtype`, action (C, act_dim), reward (C,),
    terminated / truncated (C,) bool, insert_pos / size () int32. Read only, to convert."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    insert_pos: jax.Array
    size: jax.Array


def v1_template(state: ReplayState) -> ReplayStateV1:
    """Shapes and dtypes of the V1 layout of a buffer like `state` (a `checkpoint.restore` template)."""
    c, od, ad = state.capacity, state.obs_dim, state.act_dim
    s = lambda shape, dtype: jax.ShapeDtypeStruct(shape, dtype)
    obs = s((c, od), _OBS_DTYPES[state.obs_dtype])
    return ReplayStateV1(obs, s((c, ad), jnp.float32), s((c,), jnp.float32), obs, s((c,), jnp.bool_),
                         s((c,), jnp.bool_), s((), jnp.int32), s((), jnp.int32))


def from_v1(old: ReplayStateV1, like: ReplayState) -> ReplayState:
    """The same rows and counters in today's layout (`like` gives capacity, dims and obs_dtype)."""
    new = add(like.with_counters(0, 0), Transition.make(old.obs, old.action, old.reward, old.next_obs,
                                                        old.terminated, old.truncated))
    return new.with_counters(old.insert_pos, old.size)
