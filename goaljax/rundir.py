"""The on-disk layout of a run and of an expert, and their I/O (no trainer needed).

A run directory (``--logdir``)::

    config.json      the resolved Config (every default filled in) + what was resolved at run time
    metrics.jsonl    one line per seed per evaluation
    queries.jsonl    GoAL: the goals of the queried episodes
    checkpoints/N/   orbax: the whole carry ("carry") and host counters ("host") after chunk N
    best/s<S>-c<N>/  policy snapshots of seed S's best evaluations (loadable experts)
    tb/              TensorBoard scalars
    run.lock         held (flock) by the process that runs or resumes the run; holds its PID
    checkpoints.set_aside/N/   checkpoints a resume passed over (unreadable, or newer than --resume_step)

An expert directory (``goaljax/experts/<task>/``, ``best/...``, ``expert export --out``)::

    manifest.json    how it was trained, its architecture, sizes and measured success
    params/          orbax: {"actor", "o_mean", "o_std", "g_mean", "g_std"}

``goaljax.train`` writes runs, ``goaljax.expert`` reads and exports them; both use this
module and neither imports the other's internals.
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import os
import shutil
import sys
from contextlib import contextmanager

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
LOCK = "run.lock"
SET_ASIDE = CKPT + ".set_aside"
ORBAX_TMP = ".orbax-checkpoint-tmp"  # orbax writes checkpoint N into N.orbax-checkpoint-tmp*, then renames it


# ----- one process per run directory --------------------------------------------------------
class LogdirLocked(RuntimeError):
    pass


def _flock_nb(fd: int) -> bool:
    """An exclusive flock on ``fd`` if no one else holds one: True if taken, False if held."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError as e:
        if e.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            return False
        raise


def _open_locked(path: str):
    """Open (creating) ``path`` and take its flock: (fd, None), or (None, the PID the file
    names) when another process holds it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        taken = _flock_nb(fd)
    except OSError:
        os.close(fd)
        raise
    if taken:
        return fd, None
    holder = _read_pid(fd)
    os.close(fd)
    return None, holder


class RunLock:
    """An exclusive ``flock`` on ``d/run.lock`` for the life of a run or resume.

    The kernel drops the lock when its holder exits, however it exits, so a lock left by a
    dead process is free to take; the file still names that PID (a clean exit empties
    it), and ``stale`` reports it. A second process finds the lock held and raises
    ``LogdirLocked`` naming the holder's PID, having written nothing."""

    def __init__(self, d: str):
        self.path = os.path.join(d, LOCK)
        self.stale = None  # PID of a holder that died without releasing (None: none)
        self._fd = None

    def acquire(self) -> "RunLock":
        fd, holder = _open_locked(self.path)
        if fd is None:
            raise LogdirLocked(f"{os.path.dirname(self.path)} is in use by another run "
                               f"(PID {holder if holder is not None else 'unknown'}, {self.path}); "
                               "wait for it to end or pass another --logdir")
        old = _read_pid(fd)
        self.stale = old if old is not None and old != os.getpid() else None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)  # a clean exit: no PID left for the next holder to report
            except OSError:
                pass
            os.close(self._fd)  # closing drops the flock
            self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def lock_holder(d: str):
    """Whether another process holds ``d``'s run lock: its PID (or -1 if it wrote none),
    else None. Only looks: takes the lock for an instant without writing to the file, so
    a dead holder's PID is left for the next run's note."""
    path = os.path.join(d, LOCK)
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        if not _flock_nb(fd):
            pid = _read_pid(fd)
            return -1 if pid is None else pid
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


class Claim:
    """A sweep worker's exclusive, non-blocking ``flock`` on ``path`` while it runs one
    program: ``take()`` is False if another worker holds it. Like ``RunLock``, the kernel
    drops it when the holder exits, however it exits."""

    def __init__(self, path: str):
        self.path = path
        self._fd = None

    def take(self) -> bool:
        os.makedirs(os.path.dirname(self.path), exist_ok=True)
        fd, _ = _open_locked(self.path)
        if fd is None:
            return False
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return True

    def holder(self):
        """The PID the claim file names (the worker holding it, while it is held)."""
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            return None
        try:
            return _read_pid(fd)
        finally:
            os.close(fd)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _read_pid(fd: int):
    try:
        txt = os.pread(fd, 32, 0).decode().strip()
        return int(txt) if txt else None
    except (OSError, ValueError):
        return None


def checkpoint_folders(d: str) -> list[int]:
    """The steps of the checkpoint folders in ``d/checkpoints`` (from the listing: no orbax)."""
    ck = os.path.join(d, CKPT)
    return sorted(int(n) for n in (os.listdir(ck) if os.path.isdir(ck) else []) if n.isdigit())


def latest_checkpoint(d: str):
    steps = checkpoint_folders(d)
    return steps[-1] if steps else None


def read_json(path: str):
    with open(path) as f:
        return json.load(f)


def read_lines(path: str) -> list[str]:
    """The non-empty lines of a text file (none if it does not exist)."""
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [ln for ln in f if ln.strip()]


def read_config(d: str) -> dict:
    """The raw config.json of run ``d`` (ValueError/KeyError/TypeError if corrupt)."""
    return read_json(os.path.join(d, CONFIG))


def checkpoint_manager(d: str, keep: int | None = None, create: bool = False, clean: bool | None = None):
    """The run's orbax CheckpointManager over ``d/checkpoints`` (items "carry" and "host").
    With ``clean`` (default: ``create``; the run's own, under its lock) it also removes what
    a killed save left."""
    import orbax.checkpoint as ocp

    if create if clean is None else clean:
        remove_partial_checkpoints(d)
    return ocp.CheckpointManager(os.path.abspath(os.path.join(d, CKPT)),
                                 options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=create))


def remove_partial_checkpoints(d: str) -> list[str]:
    """Delete the temporary folders of checkpoint saves that did not finish; their names."""
    ck = os.path.join(d, CKPT)
    gone = [n for n in (os.listdir(ck) if os.path.isdir(ck) else []) if ORBAX_TMP in n]
    for n in gone:
        shutil.rmtree(os.path.join(ck, n), ignore_errors=True)
    return gone


class WriteError(RuntimeError):
    """Something of a run could not be written (disk full, permission, I/O); ``str()`` is
    the one line to show."""


class CheckpointWriteError(WriteError):
    pass


def error_line(ex: BaseException, limit: int = 160) -> str:
    """``Type: first line of the message`` (orbax, tensorstore and XLA errors run to pages)."""
    return f"{type(ex).__name__}: {(str(ex).strip().splitlines() or [''])[0][:limit]}"


def last_good(d: str) -> str:
    """Where run ``d`` can go on from after a failure, in words."""
    good = latest_checkpoint(d)
    return (f"the last good checkpoint is {good}: continue with python -m goaljax.train --resume {d}"
            if good is not None else "no checkpoint of this run was written")


def write_failure(what: str, ex: BaseException, d: str) -> WriteError:
    """The one-line error for a failed write of ``what`` in run ``d``."""
    return WriteError(f"{what} could not be written: {_root_cause(ex)} ({mib(free_bytes(d))} free); "
                      f"{last_good(d)}")


@contextmanager
def quiet_orbax():
    """orbax logs each failure of its background threads as an ERROR traceback before the
    error reaches the caller: muted while we save or restore, and reported in one line."""
    lg = logging.getLogger("absl")
    level = lg.level
    lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        lg.setLevel(level)


@contextmanager
def quiet_closed_loops():
    """After a failed orbax write, tensorstore's I/O threads still call back into the event
    loop orbax ran the write on and has closed: each callback's RuntimeError("Event loop is
    closed") reaches ``sys.unraisablehook`` as a traceback, long after the failure itself
    was reported. Those, and only those, are dropped while this is active."""
    prev = sys.unraisablehook

    def hook(u):
        if isinstance(u.exc_value, RuntimeError) and str(u.exc_value) == "Event loop is closed":
            return
        prev(u)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = prev


def _root_cause(ex: BaseException) -> str:
    """Why a write failed, in words: the OS error where one is in the chain, else the message."""
    seen, e = set(), ex
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno:
            return os.strerror(e.errno).lower()
        e = e.__cause__ or e.__context__
    msg = str(ex)
    for code, words in ((errno.ENOSPC, "No space left on device"), (errno.EACCES, "Permission denied"),
                        (errno.EDQUOT, "Disk quota exceeded"), (errno.EROFS, "Read-only file system")):
        if words in msg or f"os_error_code='{code}'" in msg:
            return os.strerror(code).lower()
    return error_line(ex)


def mib(n: float) -> str:
    return f"{n / 2**20:,.1f} MiB"


def free_bytes(d: str) -> int:
    return shutil.disk_usage(d).free


def dir_bytes(path: str) -> int:
    return sum(os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(path) for f in fs
               if not os.path.islink(os.path.join(r, f)))


def save_checkpoint(mngr, step: int, carry, host: dict) -> None:
    """Write checkpoint ``step`` and wait for it. A failed write (no space, permission, I/O)
    raises ``CheckpointWriteError`` with the reason, the space it needs and has, and the
    last good checkpoint, after removing the partial folder."""
    import orbax.checkpoint as ocp

    d = os.path.dirname(str(mngr.directory))
    try:
        with quiet_orbax():
            mngr.save(step, args=ocp.args.Composite(carry=ocp.args.StandardSave(carry),
                                                    host=ocp.args.JsonSave(host)))
            mngr.wait_until_finished()
    except Exception as ex:  # noqa: BLE001 - orbax wraps OS errors in ValueError/RuntimeError
        remove_partial_checkpoints(d)
        shutil.rmtree(os.path.join(d, CKPT, str(step)), ignore_errors=True)
        good = latest_checkpoint(d)  # the failed step's folder is gone: an older one, or none
        size = (f"the last good one takes {mib(dir_bytes(os.path.join(d, CKPT, str(good))))} on disk, "
                if good is not None else "")
        raise CheckpointWriteError(
            f"checkpoint {step} could not be written to {os.path.join(d, CKPT)}: {_root_cause(ex)} "
            f"({size}up to {mib(tree_bytes(carry))} as the replay buffer fills; {mib(free_bytes(d))} free); "
            f"the partial folder was removed; {last_good(d)}") from None


def tree_bytes(tree) -> int:
    """Bytes of a pytree's arrays (concrete or jax.ShapeDtypeStruct)."""
    return int(sum(np.prod(x.shape, dtype=np.int64) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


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


def restore_newest_readable(mngr, steps, abstract_carry, agree=bool):
    """Try checkpoints ``steps`` newest first: (step, carry, host, [(step, why) unreadable]).
    ``agree(failed) -> bool``: whether any process failed on that step (several processes
    read their own shards, and must all move on to the same older one)."""
    bad = []
    for step in sorted(steps, reverse=True):
        why = None
        try:
            with quiet_orbax():
                carry, host = restore_checkpoint(mngr, step, abstract_carry)
        except Exception as ex:  # noqa: BLE001 - any orbax/IO failure: try the next older one
            why = error_line(ex)
        if not agree(why is not None):
            return step, carry, host, bad
        bad.append((step, why or "unreadable on another process"))
    return None, None, None, bad


def set_aside(d: str, steps) -> str:
    """Move checkpoints ``steps`` out of the manager's way (a resume from an older one
    would write them again) into ``d/checkpoints.set_aside/``, nothing deleted; the folder."""
    out = os.path.join(d, SET_ASIDE)
    os.makedirs(out, exist_ok=True)
    for s_ in steps:
        dst, k = os.path.join(out, str(s_)), 1
        while os.path.exists(dst):
            dst, k = os.path.join(out, f"{s_}-{k}"), k + 1
        os.replace(os.path.join(d, CKPT, str(s_)), dst)
    return out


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


def ddpg_part(carry):
    """The DDPG carry itself, or the one a GoAL / DDPG+Demo carry wraps as ``base``."""
    return carry.base if hasattr(carry, "base") else carry


def policy_tree(carry) -> dict:
    """What an expert needs from a DDPG carry, or the GoAL / DDPG+Demo carry around one
    (one seed's, or seed-batched), as they are (device arrays)."""
    base = ddpg_part(carry)
    return {"actor": base.params.actor, "o_mean": base.o_norm.mean, "o_std": base.o_norm.std,
            "g_mean": base.g_norm.mean, "g_std": base.g_norm.std}


def policy_params(carry) -> dict:
    """``policy_tree`` as host arrays."""
    return jax.tree.map(np.asarray, policy_tree(carry))


# ----- expert directories ---------------------------------------------------------------
class SaveError(OSError):
    """An expert directory could not be written (``out`` is left as it was)."""

    def __init__(self, out: str, cause: BaseException):
        super().__init__(f"{out}: {_root_cause(cause)}")
        self.out, self.cause = out, cause


def this_process_only():
    """orbax options for a save or read that this process does alone (host arrays), with no
    barrier with the other processes of a multi-process run."""
    import orbax.checkpoint as ocp

    me = jax.process_index()
    return ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})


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
    try:
        os.makedirs(tmp)
        with quiet_orbax(), ocp.StandardCheckpointer(multiprocessing_options=this_process_only()) as ck:
            ck.save(os.path.join(tmp, PARAMS), params)
            ck.wait_until_finished()
        with open(os.path.join(tmp, MANIFEST), "w") as f:
            json.dump(manifest, f, indent=2)
    except Exception as ex:  # noqa: BLE001 - orbax wraps OS errors; nothing of out is touched yet
        shutil.rmtree(tmp, ignore_errors=True)
        raise SaveError(out, ex) from None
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
            info = read_json(path)
            out.setdefault(int(info["seed"]), []).append((float(info["eval_success"]), int(info["chunk"])))
    return out


def _ranks_in(kept: list, success: float, chunk: int, k: int) -> bool:
    """Would (success, chunk) rank among the ``k`` best of ``kept`` plus itself?"""
    return k > 0 and sum(1 for v in kept if v > (success, chunk)) < k


def snapshot_if_best(d: str, params, seeds, success, chunk: int, env_steps: int, wall: float, k: int,
                     eval_episodes: int, meta: dict) -> None:
    """``params``: ``policy_params`` of the seed-batched carry (not the replay buffer);
    ``meta`` (expert.policy_meta): the snapshot is a loadable expert (``--expert PATH``)."""
    have = snapshots(d)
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
    for ln in read_lines(path):
        row = json.loads(ln)
        if row["seed"] in hist:
            hist[row["seed"]].append(row["success_rate"])
    return hist


def _chunk_of(line: str) -> float:
    """A metrics line's chunk; a line cut short by an interrupted write counts as after every one."""
    try:
        return json.loads(line).get("chunk", 0)
    except ValueError:
        return float("inf")


def write_atomic(path: str, text: str) -> None:
    """Write a text file whole or not at all (into ``path.tmp-PID``, then renamed over it:
    two processes writing the same file each rename a whole one)."""
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def write_json(path: str, obj, indent: int = 1) -> None:
    write_atomic(path, json.dumps(obj, indent=indent))


def write_jsonl(path: str, rows) -> None:
    write_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))


def truncate_metrics(path: str, chunk: int) -> None:
    """Drop lines written after the checkpoint we resume from (they will be recomputed)."""
    if not os.path.exists(path):
        return
    write_atomic(path, "".join(ln for ln in read_lines(path) if _chunk_of(ln) <= chunk))
