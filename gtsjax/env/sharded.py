"""Data-parallel worlds: one Env's groups split over devices with JAX's own sharding.

Groups never interact (no contact, no lidar across groups), so a world of G groups on n devices
is n independent worlds of G / n groups, each stepped by its device (`jax.shard_map` over a 1-d
mesh with the axis "groups"; no collective inside a step). On a CPU,
`gtsjax.devices.request_cpu_devices(n)` makes the backend n devices, whose programs run side by
side on the cores (figures in docs/benchmarks.md).

Same reset/step API and shapes as `Env`. State and outputs are sharded
along their first (group) axis, parameters replicated. Randomness: with one device the sharded
env is the plain env, bit for bit; with n > 1 shard i draws its starts, resets and driver noise
from `fold_in(key, i)`, so a run is reproducible for a fixed device count but not across counts.
Shard i then equals a plain env of its groups with those keys: bit for bit where the wall contact
uses the near projection (`Env.wall_search` 0), to float32 rounding where it searches (XLA may
fuse the sharded program's arithmetic differently; docs/architecture.md).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.sharding import Mesh, PartitionSpec as P

from gtsjax.env.world import Env, EnvParams

AXIS = "groups"


@dataclasses.dataclass(frozen=True)
class ShardedEnv:
    """`env`'s n_groups split evenly over `mesh`'s devices (build with `ShardedEnv.create`)."""

    env: Env
    mesh: Mesh

    @classmethod
    def create(cls, env: Env, devices=None) -> "ShardedEnv":
        """Shard over `devices` (default: all of `jax.devices()`); n_groups must divide evenly."""
        devices = list(jax.devices() if devices is None else devices)
        if not devices:
            raise ValueError("ShardedEnv: no devices given")
        if env.n_groups % len(devices):
            raise ValueError(f"ShardedEnv: n_groups={env.n_groups} (n_sims x n_egos) must be a multiple "
                             f"of the number of devices, {len(devices)}")
        return cls(env=env, mesh=Mesh(devices, (AXIS,)))

    @property
    def n_devices(self) -> int:
        return self.mesh.devices.size

    @property
    def local(self) -> Env:
        """The Env each device steps: n_groups / n_devices groups."""
        return dataclasses.replace(self.env, n_sims=1, n_egos=self.env.n_groups // self.n_devices)

    # The plain Env's static attributes, for code written against Env.
    n_sims = property(lambda self: self.env.n_sims)
    n_egos = property(lambda self: self.env.n_egos)
    substeps = property(lambda self: self.env.substeps)
    lidar_window = property(lambda self: self.env.lidar_window)
    wall_window = property(lambda self: self.env.wall_window)
    point_spacing = property(lambda self: self.env.point_spacing)
    wall_search = property(lambda self: self.env.wall_search)
    driver = property(lambda self: self.env.driver)
    n_groups = property(lambda self: self.env.n_groups)
    n_cars = property(lambda self: self.env.n_cars)
    n_opponents = property(lambda self: self.env.n_opponents)
    observation_size = property(lambda self: self.env.observation_size)
    action_size = property(lambda self: self.env.action_size)

    def default_params(self, *args, **kw) -> EnvParams:
        return self.env.default_params(*args, **kw)

    def _key(self, key):
        return key if self.n_devices == 1 else jax.random.fold_in(key, jax.lax.axis_index(AXIS))

    # check_vma=False: the bodies call Env's code, which mixes per-shard values (state, folded keys)
    # with replicated ones (params) in ways the varying-axes checker would ask to annotate.
    def reset(self, key, params: EnvParams):
        """Fresh starts for every group. Returns (state, obs (G, 96)), sharded."""
        local = self.local
        fn = jax.shard_map(lambda k, p: local.reset(self._key(k), p), mesh=self.mesh,
                           in_specs=(P(), P()), out_specs=P(AXIS), check_vma=False)
        return fn(key, params)

    def step(self, key, state, action, params: EnvParams):
        """`Env.step` on every device's groups; `info["n_nonfinite_actions"]` over all groups."""
        local = self.local
        action = jnp.asarray(action, jnp.float32).reshape(self.n_groups, 2)  # as Env.step takes it

        def one(k, st, a, p):
            st, obs, rew, term, trunc, info = local.step(self._key(k), st, a, p)
            del info["n_nonfinite_actions"]  # counted below on the whole batch
            return st, obs, rew, term, trunc, info

        fn = jax.shard_map(one, mesh=self.mesh, in_specs=(P(), P(AXIS), P(AXIS), P()),
                           out_specs=P(AXIS), check_vma=False)
        st, obs, rew, term, trunc, info = fn(key, state, action, params)
        # Outside the shard_map, so a caller that does not read it pays no collective.
        n_bad = jnp.sum(~jnp.isfinite(action))
        return st, obs, rew, term, trunc, dict(info, n_nonfinite_actions=n_bad)
