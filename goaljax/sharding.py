"""Seeds sharded over local devices: ``--devices N``.

A run's seeds are one ``vmap`` (axis ``SEED_AXIS``) of the trainer's pure functions. With
N > 1 devices that vmap runs inside ``jax.shard_map`` over a one-axis mesh, so each device
holds ``num_seeds / N`` seeds' whole carry (parameters, replay buffer, env states) and
runs them with no communication: the seeds share nothing, so there is no gradient
all-reduce. On the native backend each shard's ``pure_callback`` steps only its own
simulations (XLA calls it once per device, with that device's rows). With N = 1 the
program is exactly the unsharded one.

Per seed, a sharded run computes the same function as an unsharded one; XLA compiles it
for a different batch of seeds per device, and its float results may differ in the last
bits, as they already do between ``--num_seeds 4`` and ``--num_seeds 1`` of the same seed
(measured in docs/training.md, tested to rounding).
"""

from __future__ import annotations

from typing import Callable

import jax
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from goaljax.config import ConfigError
from goaljax.trainer import SEED_AXIS

MESH_AXIS = "seeds"  # the mesh axis the seed axis is split over


def device_count(spec: str, num_seeds: int) -> int:
    """The number of devices ``--devices spec`` names, checked against the local devices
    and ``num_seeds`` (``ConfigError`` in one line otherwise)."""
    local = jax.local_devices()
    if spec == "all":
        n = len(local)
    else:
        try:
            n = int(spec)
        except ValueError:
            n = 0
        if n < 1:
            raise ConfigError(f"--devices must be a positive integer or all, got {spec!r}")
    if n > len(local):
        hint = (f"; on CPU, XLA_FLAGS=--xla_force_host_platform_device_count={n} splits the host into {n}"
                if local[0].platform == "cpu" else "")
        raise ConfigError(f"--devices {spec}: only {len(local)} local {local[0].platform} device"
                          f"{'s' if len(local) > 1 else ''} here{hint}")
    if num_seeds % n:
        raise ConfigError(f"--devices {n} needs --num_seeds divisible by {n}, got {num_seeds}: each device runs "
                          "whole seeds (splitting one seed's envs over devices is not supported)")
    return n


def mesh(n: int) -> jax.sharding.Mesh:
    return jax.make_mesh((n,), (MESH_AXIS,), devices=jax.local_devices()[:n])


def seed_parallel(f: Callable, n: int) -> Callable:
    """``jit(vmap(f))`` over a leading seed axis, that axis sharded over ``n`` devices."""
    v = jax.vmap(f, axis_name=SEED_AXIS)
    if n == 1:
        return jax.jit(v)
    # check_vma off: the trainer's pure_callbacks and RNG carry no varying-axis annotations
    return jax.jit(jax.shard_map(v, mesh=mesh(n), in_specs=P(MESH_AXIS), out_specs=P(MESH_AXIS),
                                 check_vma=False))


def place(tree, n: int):
    """``tree`` (leading seed axis on every leaf) laid out over ``n`` devices."""
    if n == 1:
        return tree
    return jax.device_put(tree, NamedSharding(mesh(n), P(MESH_AXIS)))


def abstract(tree, n: int):
    """Shapes of ``tree`` with the sharding a restored checkpoint should take."""
    if n == 1:
        return tree
    s = NamedSharding(mesh(n), P(MESH_AXIS))
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), tree)
