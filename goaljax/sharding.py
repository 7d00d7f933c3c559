"""Seeds sharded over devices: ``--devices N``, and over processes: ``--coordinator``.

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

Several processes (``--coordinator HOST:PORT --num_processes P --process_id I``, JAX's
distributed runtime) make one program over every process's devices: each process steps
and stores its own devices' seeds; the per-chunk metrics and the policies for snapshots
are gathered to every process (small), and process 0 alone writes the logs; every process
writes its shards of each checkpoint (orbax, multi-process); stop decisions (a signal,
--time_limit) are agreed among the processes so all stop at the same chunk.
"""

from __future__ import annotations

from typing import Callable

import jax
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from goaljax import rundir
from goaljax.config import ConfigError
from goaljax.trainer import SEED_AXIS

MESH_AXIS = "seeds"  # the mesh axis the seed axis is split over


def initialize(coordinator: str, num_processes: int, process_id: int, timeout: float) -> None:
    """Join the run's processes (before any other JAX call); ``ConfigError`` in one line
    when the coordinator cannot be reached in ``timeout`` seconds."""
    import os
    import sys
    import threading

    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU processes: gathers over TCP
    why = (f"process 0 (the coordinator) waited {timeout:g} s and not all {num_processes} processes joined"
           if process_id == 0 else
           f"process {process_id} of {num_processes} could not join the coordinator within {timeout:g} s")

    def give_up():  # JAX's client aborts the process with a C++ stack dump when its own deadline passes
        print(f"error: --coordinator {coordinator}: {why} (--coordinator_timeout); start every process with the "
              "same flags and its own --process_id", file=sys.stderr, flush=True)
        os._exit(2)

    watchdog = threading.Timer(timeout, give_up)
    watchdog.daemon = True
    watchdog.start()
    try:
        jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id,
                                   initialization_timeout=int(timeout) + 30)
    except Exception as e:  # noqa: BLE001 - XlaRuntimeError / RuntimeError with a long gRPC text
        raise ConfigError(f"--coordinator {coordinator}: process {process_id} of {num_processes} could not join "
                          f"({rundir.error_line(e)})") from None
    finally:
        watchdog.cancel()


def multi_process() -> bool:
    return jax.process_count() > 1


def is_primary() -> bool:
    """The process that writes a run's logs (every process when there is one)."""
    return jax.process_index() == 0


def to_host(tree):
    """``tree``'s arrays as NumPy, every seed, on every process (a gather across processes)."""
    if not multi_process():
        return jax.tree.map(np.asarray, tree)
    from jax.experimental import multihost_utils

    return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def agree_max(x: int) -> int:
    """The largest of the processes' ``x`` (an int), on every process."""
    if not multi_process():
        return int(x)
    from jax.experimental import multihost_utils

    return int(np.asarray(multihost_utils.process_allgather(np.asarray([x], np.int32))).max())


def agree(flag: bool) -> bool:
    """True on every process when it is True on any (a stop every process takes together)."""
    return agree_max(int(bool(flag))) > 0


def barrier(name: str) -> None:
    if multi_process():
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def device_count(spec: str, num_seeds: int) -> int:
    """The number of devices ``--devices spec`` names, checked against the devices and
    ``num_seeds`` (``ConfigError`` in one line otherwise). With several processes the
    seeds span every process's devices: ``all``, or their count."""
    if multi_process():
        n = jax.device_count()
        if spec not in ("all", str(n)):
            raise ConfigError(f"--devices {spec}: a run over {jax.process_count()} processes uses all of their "
                              f"{n} devices; pass --devices all")
        if num_seeds % n:
            raise ConfigError(f"--devices all ({n} over {jax.process_count()} processes) needs --num_seeds "
                              f"divisible by {n}, got {num_seeds}")
        return n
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
    devs = jax.devices() if multi_process() else jax.local_devices()[:n]
    return jax.make_mesh((n,), (MESH_AXIS,), devices=devs)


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
    if multi_process():  # every process holds the same host values; each places its devices' rows
        tree = jax.tree.map(np.asarray, tree)
    return jax.device_put(tree, NamedSharding(mesh(n), P(MESH_AXIS)))


def abstract(tree, n: int):
    """Shapes of ``tree`` with the sharding a restored checkpoint should take."""
    if n == 1:
        return tree
    s = NamedSharding(mesh(n), P(MESH_AXIS))
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), tree)
