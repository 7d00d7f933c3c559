"""The on-disk layout of a run and of an expert, and their I/O (no trainer needed).

A run directory (``--logdir``)::

    config.json      the resolved Config (every default filled in) + what was resolved at run time
    metrics.jsonl    one line per seed per evaluation
    queries.jsonl    GoAL: the goals of the queried episodes
    checkpoints/N/   orbax: the whole carry ("carry") and host counters ("host") after chunk N
    best/s<S>-c<N>/  policy snapshots of seed S's best evaluations (loadable experts)
    tb/              TensorBoard scalars

An expert directory (``goaljax/experts/<task>/``, ``best/...``, ``expert export --out``)::

    manifest.json    how it was trained, its architecture, sizes and measured success
    params/          orbax: {"actor", "o_mean", "o_std", "g_mean", "g_std"}

``goaljax.train`` writes runs, ``goaljax.expert`` reads and exports them; both use this
module and neither imports the other's internals.
"""

from __future__ import annotations

import json
import os
import shutil

import jax
import numpy as np

CONFIG = "config.json"
METRICS = "metrics.jsonl"
QUERIES = "queries.jsonl"  # goals of the queried episodes (python -m goaljax.plot --coverage)
CKPT = "checkpoints"
BEST = "best"  # policy snapshots of each seed's best evaluations (see snapshot_if_best)
MANIFEST = "manifest.json"
PARAMS = "params"
SAVING = (".tmp", ".old")  # suffixes of save()'s in-between folders (left behind if a save is killed)
POLICY_KEYS = ("actor", "o_mean", "o_std", "g_mean", "g_std")


def latest_checkpoint(d: str):
    ck = os.path.join(d, CKPT)
    if not os.path.isdir(ck):
        return None
    steps = [int(n) for n in os.listdir(ck) if n.isdigit()]
    return max(steps) if steps else None


def read_config(d: str) -> dict:
    """The raw config.json of run ``d`` (ValueError/KeyError/TypeError if corrupt)."""
    return json.load(open(os.path.join(d, CONFIG)))


def checkpoint_manager(d: str, keep: int | None = None, create: bool = False):
    """The run's orbax CheckpointManager over ``d/checkpoints`` (items "carry" and "host")."""
    import orbax.checkpoint as ocp

    return ocp.CheckpointManager(os.path.abspath(os.path.join(d, CKPT)),
                                 options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=create))


def save_checkpoint(mngr, step: int, carry, host: dict) -> None:
    import orbax.checkpoint as ocp

    mngr.save(step, args=ocp.args.Composite(carry=ocp.args.StandardSave(carry), host=ocp.args.JsonSave(host)))
    mngr.wait_until_finished()


def restore_checkpoint(mngr, step: int, abstract_carry):
    """(carry, host) of checkpoint ``step``, shaped like ``abstract_carry``.

    A checkpoint whose carry holds more than ``abstract_carry`` (a DDPG+Demo run saved
    when its carry still had GoAL's unused imitator, priorities and budget) is read in
    part: the fields the trainer has, exactly as saved."""
    import orbax.checkpoint as ocp

    try:
        r = mngr.restore(step, args=ocp.args.Composite(carry=ocp.args.StandardRestore(abstract_carry),
                                                       host=ocp.args.JsonRestore()))
    except ValueError as e:
        if "tree structures do not match" not in str(e):
            raise
        return _restore_part(mngr.directory, step, abstract_carry)
    return r["carry"], r["host"]


def _part_reader(ckpt_dir):
    """A manager over ``ckpt_dir`` that can read a part of a checkpoint's carry."""
    import orbax.checkpoint as ocp

    return ocp.CheckpointManager(os.path.abspath(str(ckpt_dir)), item_handlers={
        "carry": ocp.PyTreeCheckpointHandler(), "host": ocp.JsonCheckpointHandler()})


def _restore_part(ckpt_dir, step: int, abstract_carry):
    import orbax.checkpoint as ocp

    m = _part_reader(ckpt_dir)
    dev = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    args = jax.tree.map(lambda _: ocp.ArrayRestoreArgs(sharding=dev), abstract_carry)
    try:
        r = m.restore(step, args=ocp.args.Composite(
            carry=ocp.args.PyTreeRestore(item=abstract_carry, restore_args=args, partial_restore=True),
            host=ocp.args.JsonRestore()))
    finally:
        m.close()
    return r["carry"], r["host"]


def checkpoint_steps(d: str) -> list[int]:
    mngr = checkpoint_manager(d)
    try:
        return sorted(mngr.all_steps())
    finally:
        mngr.close()


def restore_policy(d: str, step: int) -> tuple[dict, dict]:
    """Only the policy leaves of run ``d``'s checkpoint ``step`` (seed-batched host
    arrays, the ``POLICY_KEYS`` tree) and its host counters: the shapes come from the
    checkpoint's own metadata, so no trainer is built and the replay buffer is not read.
    A GoAL or DDPG+Demo carry wraps the DDPG one under ``base``."""
    import orbax.checkpoint as ocp

    mngr = _part_reader(os.path.join(d, CKPT))
    try:
        tree = mngr.item_metadata(step)["carry"].tree
        wrapped = "base" in tree
        base = tree["base"] if wrapped else tree
        want = {"params": {"actor": base["params"]["actor"]},
                "o_norm": {k: base["o_norm"][k] for k in ("mean", "std")},
                "g_norm": {k: base["g_norm"][k] for k in ("mean", "std")}}
        want = {"base": want} if wrapped else want
        is_meta = lambda x: hasattr(x, "shape") and hasattr(x, "dtype")
        item = jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), want, is_leaf=is_meta)
        args = jax.tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), item)
        r = mngr.restore(step, args=ocp.args.Composite(
            carry=ocp.args.PyTreeRestore(item=item, restore_args=args, partial_restore=True),
            host=ocp.args.JsonRestore()))
    finally:
        mngr.close()
    got = r["carry"]["base"] if wrapped else r["carry"]
    return ({"actor": got["params"]["actor"], "o_mean": got["o_norm"]["mean"], "o_std": got["o_norm"]["std"],
             "g_mean": got["g_norm"]["mean"], "g_std": got["g_norm"]["std"]}, r["host"])


def policy_params(carry) -> dict:
    """What an expert needs from a DDPG carry, or the GoAL / DDPG+Demo carry around one
    (one seed's, or seed-batched), as host arrays."""
    base = carry.base if hasattr(carry, "base") else carry  # GoAL wraps the DDPG carry
    return jax.tree.map(np.asarray, {"actor": base.params.actor, "o_mean": base.o_norm.mean,
                                     "o_std": base.o_norm.std, "g_mean": base.g_norm.mean,
                                     "g_std": base.g_norm.std})


# ----- expert directories ---------------------------------------------------------------
def read_params(path: str) -> dict:
    """The parameter tree saved by ``save`` (as host arrays)."""
    import orbax.checkpoint as ocp

    with ocp.StandardCheckpointer() as ck:
        return jax.tree.map(np.asarray, ck.restore(os.path.abspath(path)))


def save(out: str, params, manifest: dict) -> None:
    """Write an expert directory atomically (into ``out.tmp``, then renamed over ``out``)."""
    import orbax.checkpoint as ocp

    out = os.path.abspath(out)
    tmp = out + SAVING[0]
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(tmp)
    with ocp.StandardCheckpointer() as ck:
        ck.save(os.path.join(tmp, PARAMS), params)
        ck.wait_until_finished()
    with open(os.path.join(tmp, MANIFEST), "w") as f:
        json.dump(manifest, f, indent=2)
    if os.path.exists(out):
        old = out + SAVING[1]
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old)
    else:
        os.replace(tmp, out)


# ----- policy snapshots of the best evaluations -------------------------------------------
# Policies are not monotone in training (an evaluation can drop 0.05 between checkpoints),
# and the full checkpoints, replay buffers included, are kept only for the last few chunks.
# So after each evaluation a seed's policy (actor + normalizers, what an expert needs) is
# saved to LOGDIR/best/s<seed>-c<chunk> when it ranks among that seed's keep_best best
# evaluations (ties go to the later one); extras are pruned when a checkpoint is written.
# A resume drops the snapshots taken after its checkpoint, so what is kept equals an
# uninterrupted run's.
def snapshot_name(seed: int, chunk: int) -> str:
    return f"s{seed}-c{chunk}"


def snapshots(d: str) -> dict:
    """seed -> [(eval success, chunk)] of the snapshots in run dir ``d``."""
    out: dict = {}
    root = os.path.join(d, BEST)
    for n in sorted(os.listdir(root)) if os.path.isdir(root) else []:
        path = os.path.join(root, n, MANIFEST)
        if not n.endswith(SAVING) and os.path.isfile(path):  # not a save killed midway
            info = json.load(open(path))
            out.setdefault(int(info["seed"]), []).append((float(info["eval_success"]), int(info["chunk"])))
    return out


def _ranks_in(kept: list, success: float, chunk: int, k: int) -> bool:
    """Would (success, chunk) rank among the ``k`` best of ``kept`` plus itself?"""
    return k > 0 and sum(1 for v in kept if v > (success, chunk)) < k


def snapshot_if_best(d: str, carry, seeds, success, chunk: int, env_steps: int, wall: float, k: int,
                     eval_episodes: int, meta: dict) -> None:
    """``meta`` (expert.policy_meta): the snapshot is a loadable expert (``--expert PATH``)."""
    have = snapshots(d)
    params = policy_params(carry)  # (seeds, ...) leaves; not the replay buffer
    for i, s in enumerate(seeds):
        v = float(success[i])
        if _ranks_in(have.get(s, []), v, chunk, k):
            info = {**meta, "seed": s, "chunk": chunk, "env_steps": env_steps, "eval_success": v,
                    "eval_episodes": eval_episodes, "wall_s": round(wall, 3)}
            save(os.path.join(d, BEST, snapshot_name(s, chunk)), jax.tree.map(lambda x: x[i], params), info)


def prune_snapshots(d: str, k: int, after_chunk: int | None = None) -> None:
    """Keep each seed's ``k`` best snapshots; with ``after_chunk``, drop the later ones first
    (and any leftover of a save that was killed)."""
    root = os.path.join(d, BEST)
    if not os.path.isdir(root):
        return
    for n in os.listdir(root):
        if n.endswith(SAVING):
            shutil.rmtree(os.path.join(root, n), ignore_errors=True)
    for s, have in snapshots(d).items():
        keep = sorted((v for v in have if after_chunk is None or v[1] <= after_chunk), reverse=True)[:k]
        for _, c in set(have) - set(keep):
            shutil.rmtree(os.path.join(root, snapshot_name(s, c)))


# ----- metrics files ------------------------------------------------------------------------
def success_history(path: str, seeds) -> dict:
    """seed -> evaluation successes so far, from a metrics.jsonl."""
    hist = {s: [] for s in seeds}
    if os.path.exists(path):
        for ln in open(path):
            if ln.strip():
                row = json.loads(ln)
                if row["seed"] in hist:
                    hist[row["seed"]].append(row["success_rate"])
    return hist


def truncate_metrics(path: str, chunk: int) -> None:
    """Drop lines written after the checkpoint we resume from (they will be recomputed)."""
    if not os.path.exists(path):
        return
    keep = [ln for ln in open(path) if ln.strip() and json.loads(ln).get("chunk", 0) <= chunk]
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.writelines(keep)
    os.replace(tmp, path)
