"""``python -m goaljax.train``: run the compiled trainer in chunks, log, evaluate, checkpoint.

Each chunk is ``eval_every`` iterations plus an evaluation, all in one jitted call of
``vmap(trainer.chunk)`` over seeds. Between chunks the host writes ``metrics.jsonl``
(one line per seed per evaluation), TensorBoard scalars and, every
``checkpoint_every`` chunks, an orbax checkpoint of the whole carry (atomic: orbax
writes to a temporary directory and renames it). ``--resume DIR`` restores the last
checkpoint and continues; the metrics equal those of an uninterrupted run. Each seed's
policy at its ``keep_best`` best evaluations is kept in ``best/`` (see snapshot_if_best),
for ``python -m goaljax.expert export --step best``.
``--stop_success X`` ends a run early, with a checkpoint, once every seed has evaluated
at >= X in each of its last ``--stop_evals`` evaluations; ``--time_limit S`` ends this
sitting, with a checkpoint, after the first chunk that ends past S seconds.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import sys
import time

from goaljax import rundir
from goaljax.hostq import finite as _finite, fresh_line  # noqa: F401 - fresh_line: goaljax.teach's too
from goaljax.algos import build_trainer, needs_demonstrator
from goaljax.config import Config, ConfigError, grid_members, stop_threshold, update_ratio, validate
from goaljax.rundir import BEST, CKPT, CONFIG, METRICS, QUERIES


class RunError(RuntimeError):
    pass


# ----- argument handling, all before anything is compiled --------------------------------
# What a resume may change (when to stop, what to keep), and what each sitting sets for
# itself (where and how long it runs), never inherited from the run's config.json.
RESUMABLE = ("total_env_steps", "stop_success", "stop_evals", "keep_best", "keep_checkpoints",
             "max_physics_fault_rate")
PER_SITTING = ("resume", "time_limit", "resume_step", "devices", "coordinator", "num_processes", "process_id",
               "coordinator_timeout")


def check_resume_flags(d: str, cfg: Config, saved: Config, given: set) -> None:
    """A flag given with --resume that would change the run's recorded settings is an
    error, not silently dropped; one that repeats them (a rerun script's) is fine."""
    from goaljax.cli import SECTIONS

    for k in sorted(given):
        name = k[3:] if k.startswith("no-") else k  # --no-FLAG of a boolean
        if name in RESUMABLE + PER_SITTING:
            continue
        if name == "logdir":
            if os.path.abspath(cfg.run.logdir) != os.path.abspath(d):
                raise ConfigError(f"--resume {d} writes to {d}; drop --logdir {cfg.run.logdir}")
            continue
        for section, _ in SECTIONS:
            part, old = getattr(cfg, section), getattr(saved, section)
            if hasattr(part, name) and getattr(part, name) != getattr(old, name):
                raise ConfigError(f"--resume {d}: --{name} {getattr(part, name)} differs from the run's "
                                  f"{getattr(old, name)} ({CONFIG}); a "
                                  f"resume may change only --{', --'.join(RESUMABLE)} and --time_limit")


def resolve(argv=None) -> Config:
    from goaljax.cli import parse

    cfg, given = parse(argv)
    r = cfg.run
    if r.resume is not None:
        d = r.resume
        path = os.path.join(d, CONFIG)
        if not os.path.isfile(path):
            raise ConfigError(f"--resume {d}: no {CONFIG} there (not a goaljax run directory)")
        try:
            saved = Config.from_dict(rundir.read_config(d))
        except (ValueError, TypeError, KeyError) as e:
            raise ConfigError(f"--resume {d}: {CONFIG} is unreadable or corrupt ({type(e).__name__})")
        if rundir.latest_checkpoint(d) is None:
            raise ConfigError(f"--resume {d}: no checkpoint in {os.path.join(d, CKPT)}")
        have = rundir.checkpoint_folders(d)
        if r.resume_step is not None and r.resume_step not in have:
            raise ConfigError(f"--resume_step {r.resume_step}: no such checkpoint in {os.path.join(d, CKPT)} "
                              f"(have: {', '.join(map(str, have))})")
        check_resume_flags(d, cfg, saved, given)
        run = dataclasses.replace(saved.run, resume=d, logdir=d,
                                  **{k: getattr(r, k) for k in PER_SITTING if k != "resume"})  # per sitting
        for k in RESUMABLE:
            if k in given:
                run = dataclasses.replace(run, **{k: getattr(r, k)})
        cfg = dataclasses.replace(saved, run=run)
    cfg = validate(cfg)  # every default resolved: config.json records the values the run uses
    r = cfg.run
    if r.coordinator is not None or r.devices != "1":
        from goaljax import sharding

        if r.coordinator is not None:  # before any other JAX call
            sharding.initialize(r.coordinator, r.num_processes, r.process_id, r.coordinator_timeout)
        sharding.device_count(r.devices, r.num_seeds * len(grid_members(cfg)))  # ConfigError: too many, uneven
    if cfg.goal.demos is not None:  # its shapes against the task's env, before any compile
        from goaljax import demofile
        from goaljax.envs import make

        try:
            demofile.load(cfg.goal.demos, make(cfg.env.task, cfg.env.physics, model=cfg.env.model))
        except demofile.DemoFileError as e:
            raise ConfigError(str(e))
    if cfg.goal.expert == "mpc" and needs_demonstrator(cfg.run.algo):
        if cfg.run.algo != "goal":
            raise ConfigError(f"--expert mpc answers GoAL's queries between chunks; for --algo {cfg.run.algo} "
                              "record its demos first (python -m goaljax.mpc --task TASK --goals N --out FILE) "
                              "and pass --demos FILE")
        if cfg.run.coordinator is not None:
            raise ConfigError("--expert mpc plans on the process that writes the logs: drop --coordinator")
    if needs_demonstrator(cfg.run.algo) and (cfg.goal.demos is None or cfg.run.algo == "goal"):
        from goaljax import expert

        try:  # reads the expert's files only: a missing one fails here, before any compile
            expert.resolve(cfg.env.task, cfg.goal.expert)
        except expert.ExpertError as e:
            raise ConfigError(f"--algo {cfg.run.algo} needs a demonstrator: {e}")
    if cfg.run.logdir is None:
        cfg = dataclasses.replace(cfg, run=dataclasses.replace(
            cfg.run, logdir=os.path.join("runs", f"{cfg.env.task}-{cfg.run.algo}-{cfg.run.seed}")))
    return cfg


def open_logdir(cfg: Config) -> "rundir.RunLock":
    """Create the log dir and take its lock (``rundir.LogdirLocked`` if another process
    holds it); then, under the lock, refuse a fresh run over an existing one."""
    d = cfg.run.logdir
    if cfg.run.process_id != 0:  # process 0 of a --coordinator run holds the lock and writes the logs
        os.makedirs(d, exist_ok=True)
        return rundir.RunLock(d)  # not acquired: releasing it does nothing
    try:
        os.makedirs(d, exist_ok=True)
        lock = rundir.RunLock(d).acquire()
    except OSError as e:
        raise ConfigError(f"--logdir {d} is not writable ({e.strerror})")
    try:
        if cfg.run.resume is None and os.path.exists(os.path.join(d, METRICS)):
            raise ConfigError(f"--logdir {d} already holds a run; pass --resume {d} or another --logdir")
        probe = os.path.join(d, ".write_probe")
        try:
            with open(probe, "w") as f:
                f.write("ok")
            os.remove(probe)
        except OSError as e:
            raise ConfigError(f"--logdir {d} is not writable ({e.strerror})")
    except BaseException:
        lock.release()
        raise
    return lock


def held(history: dict, thr: float, k: int) -> bool:
    """Every seed's last ``k`` evaluation successes have all reached thr (``history``: seed -> list)."""
    from goaljax.plot import reached

    return bool(history) and all(len(v) >= k and reached(min(v[-k:]), thr) for v in history.values())


# ----- the run ---------------------------------------------------------------------------
class Progress:
    def __init__(self, total: int, num_seeds: int):
        self.total, self.num_seeds, self.t0 = total, num_seeds, time.time()
        self.tty = sys.stderr.isatty()

    def __call__(self, steps: int, start_steps: int, success: float, done: bool = False):
        el = time.time() - self.t0
        rate = (steps - start_steps) * self.num_seeds / max(el, 1e-9)
        eta = (self.total - steps) * self.num_seeds / max(rate, 1e-9)
        width = 30
        fill = int(width * steps / self.total)
        line = (f"[{'#' * fill}{'.' * (width - fill)}] {steps:,}/{self.total:,} env steps/seed  "
                f"{rate:,.0f} steps/s (all seeds)  success {success:.3f}  ETA {eta / 60:.1f} min")
        end = "\n" if (done or not self.tty) else ""
        print(("\r" if self.tty else "") + line, end=end, file=sys.stderr, flush=True)


class _Open:
    """What a run holds open (the checkpoint manager, TensorBoard), closed on every path so
    no orbax thread outlives it and no traceback appears at exit."""

    def __init__(self):
        self.mngr = self.tb = None

    def close(self):
        if self.tb is not None:
            try:
                self.tb.close()
            except OSError:  # a full disk: the events file is the least of it
                pass
            self.tb = None
        if self.mngr is not None:
            try:
                with rundir.quiet_orbax():
                    self.mngr.close()
            except Exception:  # noqa: BLE001 - a failed save has been reported already
                pass
            self.mngr = None


def run(cfg: Config, hook=None) -> int:
    """Train ``cfg``; ``hook`` (goaljax.teach's): the trainer's GoAL queries are answered
    outside the graph, ``hook.start(trainer, env, carry, seeds, env_steps_per_iteration)
    -> carry`` once the carry is ready and ``hook.after_chunk(carry, metrics, chunk,
    env_steps) -> carry`` after each chunk's logs (before its checkpoint); ``hook.prog``
    is the command that resumes the run. Without one, ``--expert mpc`` brings its own
    (``query_hook``)."""
    hook = hook if hook is not None else query_hook(cfg)
    res = _Open()
    with rundir.quiet_closed_loops():
        try:
            return _run(cfg, res, hook)
        finally:
            res.close()


def package_versions() -> dict:
    """The versions a run's numbers depend on (recorded in config.json: a rerun on other
    versions is another experiment, not the same bits)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("jax", "jaxlib", "mujoco", "numpy", "flax", "optax"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:  # pragma: no cover - all are dependencies
            out[name] = None
    return out


def source_version() -> dict:
    """goaljax's own version: the package's, and, in a git checkout, the commit and whether
    tracked files of goaljax/ or envs/ differ from it (two runs with the same flags on other
    commits can differ: a change to the trainer moves its random streams)."""
    import subprocess

    from goaljax import __version__, envs

    here = os.path.dirname(os.path.abspath(__file__))
    code = sorted({here, os.path.dirname(os.path.abspath(envs.__file__))})  # envs/ is its own folder

    def git(*args):
        try:
            out = subprocess.run(["git", "-C", here, *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit, top = git("rev-parse", "HEAD"), git("rev-parse", "--show-toplevel")
    status = None
    if commit and top:
        top = os.path.realpath(top)  # an envs/ installed from elsewhere is not this commit's
        inside = [p for p in code if os.path.commonpath([top, os.path.realpath(p)]) == top]
        status = git("status", "--porcelain", "--untracked-files=no", "--", *inside)
    return {"goaljax": __version__, "goaljax_commit": commit,
            "goaljax_modified": None if status is None else bool(status)}


# what preload leaves out: the brax adapter, which only brax users load (it imports brax, ~3 s),
# and the MJX backend, imported by the first run that picks MJX (mujoco.mjx prints warnings
# when imported on a machine without warp)
NOT_PRELOADED = ("goaljax.envs.brax_adapter", "goaljax.envs.physics.mjx_backend")
_SOURCE: dict = {}  # the source version preload fixed for the runs of this process


def preload() -> dict:
    """Import every code module of goaljax now, and fix the source version the runs of
    this process record in their config.json. A process that runs many programs
    (``goaljax.sweep``) then runs one version of the code from its start to its end:
    without it, a module first imported after an edit would be the edited one beside the
    others as they were (a mix that can fail, or silently compute something neither
    version does), and runs would record a commit made after the code they ran. Returns
    the version (``source_version``)."""
    import importlib
    import pkgutil

    import goaljax
    from goaljax import envs

    for pkg in (goaljax, envs):
        for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if not m.name.startswith("goaljax.experts") and m.name not in NOT_PRELOADED:
                importlib.import_module(m.name)
    _SOURCE.clear()
    _SOURCE.update(source_version())
    return dict(_SOURCE)


CPU_ISA = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_bf16", "amx_tile", "asimd", "sve")


def machine() -> dict:
    """The host CPU: XLA compiles for its vector units, so the same program on another CPU
    (AVX-512 or not, say) can sum in another order and give other bits."""
    import platform

    model, flags = None, set()
    try:
        for line in open("/proc/cpuinfo"):  # Linux; elsewhere the platform's names only
            key, _, val = (x.strip() for x in line.partition(":"))
            if key == "model name" and model is None:
                model = val
            elif key in ("flags", "Features") and not flags:
                flags = set(val.split())
    except OSError:
        pass
    # XLA sizes its thread pool by the CPUs this process may use (taskset, cgroups): a run
    # pinned to one core splits its sums otherwise than on two, and ends in other bits
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": model or platform.processor() or platform.machine(),
            "cpu_isa": [f for f in CPU_ISA if f in flags], "cpu_count": os.cpu_count(),
            "cpu_usable": usable}


def _run(cfg: Config, res: _Open, hook=None) -> int:
    import jax
    import numpy as np

    from goaljax.envs import make
    from goaljax.expert import policy_meta
    from goaljax.interrupt import StopRequests, exit_code
    from goaljax import sharding
    from goaljax.trainer import EVAL_ERRORS, PHYSICS_FAULTS

    e, r = cfg.env, cfg.run
    primary = r.process_id == 0  # of a --coordinator run: the one that writes the logs and speaks
    say = (lambda *a: print(*a, file=sys.stderr, flush=True)) if primary else (lambda *a: None)
    env = make(e.task, e.physics, model=e.model, num_threads=e.num_threads)
    members = [(vals, s) for vals in grid_members(cfg) for s in range(r.seed, r.seed + r.num_seeds)]
    tr = build_trainer(grid_build_config(cfg, members), env, host_queries=hook is not None)
    goal_algo = needs_demonstrator(r.algo)
    per_iter = e.num_envs * env.episode_length
    n_chunks = math.ceil(math.ceil(r.total_env_steps / per_iter) / r.eval_every)
    total = n_chunks * r.eval_every * per_iter
    ratio = update_ratio(cfg, env.episode_length)
    # the vmapped members: the seeds, or with --grid every (values, seed); rows are labeled by
    # seed, or with --grid by member index (grid_seed and the values in the row)
    seeds = [s for _, s in members] if r.grid is None else list(range(len(members)))
    labels = [{} if r.grid is None else {"grid_seed": s, "grid": vals} for vals, s in members]
    n_dev = sharding.device_count(r.devices, len(members))
    keys = sharding.place(jax.numpy.stack([jax.random.PRNGKey(s) for _, s in members]), n_dev)
    args = (keys,) if r.grid is None else (keys, sharding.place(grid_knobs(cfg, members, env.episode_length), n_dev))

    d = r.logdir
    thr = stop_threshold(r)
    meta = {"task": e.task, "physics": env.physics, "model": env.model, **package_versions(),
            **(_SOURCE or source_version()), **machine(), "update_ratio": ratio}
    snap_meta = {**meta, **policy_meta(cfg, env)}
    res.mngr = rundir.checkpoint_manager(d, keep=r.keep_checkpoints, create=True, clean=primary)
    sharding.barrier("goaljax-checkpoints-open")
    init = sharding.seed_parallel(tr.init, n_dev)  # vmap over seeds, sharded over n_dev devices
    chunk = sharding.seed_parallel(tr.chunk, n_dev)
    abstract = sharding.abstract(jax.eval_shape(init, *args), n_dev)  # tracing only: nothing compiles
    start_chunk, wall0 = 0, 0.0
    if r.resume is not None:
        have = sorted(res.mngr.all_steps())
        tried = [r.resume_step] if r.resume_step is not None else have
        step, carry, host, bad = rundir.restore_newest_readable(res.mngr, tried, abstract, sharding.agree)
        if step is None:  # a bad checkpoint fails here, before anything compiles
            why = "; ".join(f"checkpoint {s} is unreadable ({w})" for s, w in bad)
            if r.resume_step is not None and len(have) > 1:
                why += f"; pick another with --resume_step (have: {', '.join(map(str, have))})"
            say(f"error: --resume {d}: {why}")
            return 2
        for s, why in bad:
            say(f"warning: --resume {d}: checkpoint {s} is unreadable ({why})")
        start_chunk, wall0 = int(host["chunk"]), float(host["wall_s"])
        at = f"{start_chunk * r.eval_every * per_iter:,} env steps/seed"
        if start_chunk >= n_chunks:
            say(f"{d}: already at {at}; pass a larger --total_env_steps to continue")
            return 0
        newer = [s for s in have if s > step]
        if newer:  # they would be written again: moved aside, not deleted
            res.mngr.close()
            where = rundir.set_aside(d, newer) if primary else None
            sharding.barrier("goaljax-set-aside")
            res.mngr = rundir.checkpoint_manager(d, keep=r.keep_checkpoints, create=True, clean=primary)
            say(f"resuming from checkpoint {step}, not {newer[-1]}: the metrics after chunk {step} are "
                  f"recomputed; checkpoint{'s' if len(newer) > 1 else ''} {', '.join(map(str, newer))} moved to "
                  f"{where}")
        if primary:
            rundir.truncate_metrics(os.path.join(d, METRICS), start_chunk)
            rundir.truncate_metrics(os.path.join(d, QUERIES), start_chunk)
            rundir.prune_snapshots(d, r.keep_best, after_chunk=start_chunk)
        sharding.barrier("goaljax-resume-files")
        history = rundir.success_history(os.path.join(d, METRICS), seeds)  # for --stop_success
        if thr is not None and held(history, thr, r.stop_evals):
            say(f"{d}: already met --stop_success {thr} (every seed, last {r.stop_evals} evaluations) at "
                  f"{at}; pass a higher value or --stop_success off to continue")
            return 0
        say(f"resumed {d} at chunk {start_chunk} ({at})")
    else:
        carry, history = init(*args), {s: [] for s in seeds}
    if hook is not None:
        carry = hook.start(tr, env, carry, seeds, per_iter)
    # said once the run is sure to start (a bad resume stays a one-line error)
    rr = ratio["recipe"]
    say(f"updates: {cfg.ddpg.n_batches} of batch {cfg.ddpg.batch_size} per iteration of {e.num_envs} envs x "
          f"{env.episode_length} steps = {ratio['updates_per_1000_env_steps']:g} updates per 1,000 env steps, "
          f"{ratio['samples_per_env_step']:g} sampled transitions per env step (the {e.task} recipe: "
          f"{rr['updates_per_1000_env_steps']:g}, {rr['samples_per_env_step']:g})")
    if n_dev > 1:
        procs = f" of {jax.process_count()} processes" if sharding.multi_process() else ""
        say(f"seeds {seeds[0]}-{seeds[-1]} sharded over {n_dev} {jax.devices()[0].platform} devices{procs} "
            f"({len(seeds) // n_dev} per device)")
    if total != r.total_env_steps and r.resume is None:
        say(f"training {total:,} env steps per seed: --total_env_steps {r.total_env_steps:,} rounded up to "
              f"whole chunks of {r.eval_every} iterations x {e.num_envs} envs x {env.episode_length} steps "
              f"({r.eval_every * per_iter:,} env steps per evaluation)")
    msg = disk_space_warning(d, rundir.free_bytes(d), rundir.tree_bytes(abstract),
                             rundir.tree_bytes(rundir.ddpg_part(abstract).buffer), r.keep_checkpoints)
    if msg:
        say(msg)
    if primary:
        rundir.write_json(os.path.join(d, CONFIG), {**cfg.to_dict(), "resolved": meta}, indent=2)
        try:
            from tensorboardX import SummaryWriter

            res.tb = SummaryWriter(os.path.join(d, "tb"))
        except ImportError:  # pragma: no cover - tensorboardX is a dependency
            pass
    progress = Progress(total, len(seeds))
    start_steps = start_chunk * r.eval_every * per_iter
    faults_said = False
    prog = getattr(hook, "prog", "python -m goaljax.train")  # what resumes this run
    resume_cmd = f"{prog} --resume {d}"
    def now_msg(signum):
        last = rundir.latest_checkpoint(d)
        return (f"The last checkpoint is {last}; continue with {resume_cmd}" if last is not None
                else "No checkpoint was written: nothing to resume")

    t0 = time.time()
    with StopRequests(now_msg) as signals:
        try:
            for ci in range(start_chunk, n_chunks):
                carry, m = chunk(carry)
                m = sharding.to_host(m)  # every seed's metrics, on every process
                wall = wall0 + time.time() - t0
                losses = np.stack([m["critic_loss"], m["actor_loss"]])
                if not np.isfinite(losses).all():
                    say(f"error: non-finite loss in chunk {ci} (iterations {ci * r.eval_every}-"
                          f"{(ci + 1) * r.eval_every - 1}); stopping, the last good checkpoint is kept in "
                          f"{os.path.join(d, CKPT)}")
                    return 1
                steps = (ci + 1) * r.eval_every * per_iter
                faults = m[PHYSICS_FAULTS].sum(-1)  # (seeds,) episodes of this chunk with a physics fault
                with open(os.path.join(d, METRICS), "a") if primary else open(os.devnull, "w") as f:
                    for i, s in enumerate(seeds):
                        row = {"seed": s, "env_steps": steps, "success_rate": float(m["eval_success"][i]),
                               "queries_used": int(m["queries_used"][i]) if goal_algo else 0,
                               "wall_s": round(wall, 3), "chunk": ci + 1,
                               "iteration": (ci + 1) * r.eval_every,
                               "train_success": float(m["train_success"][i].mean()),
                               "critic_loss": float(m["critic_loss"][i].mean()),
                               "actor_loss": float(m["actor_loss"][i].mean()),
                               PHYSICS_FAULTS: int(faults[i]), **labels[i]}
                        for k in EVAL_ERRORS:  # where the evaluation's episodes end
                            if k in m:
                                row[k] = float(m[k][i])
                        if "eval_success_unseen" in m:  # --goal_split: the held-out half's goals
                            row["success_unseen"] = float(m["eval_success_unseen"][i])
                        if goal_algo:
                            row.update(goal_metrics(m, i))
                        f.write(json.dumps(row) + "\n")
                        if res.tb is not None:
                            for k, v in row.items():
                                if k not in ("seed", "env_steps", "chunk", "iteration", "grid") and v is not None:
                                    res.tb.add_scalar(f"seed{s}/{k}", v, steps)
                if hook is not None:  # a person's answers enter the carry before it is saved
                    carry = hook.after_chunk(carry, m, ci, steps)
                elif r.algo == "goal" and primary:
                    _write_queries(os.path.join(d, QUERIES), m, seeds, ci, r.eval_every, per_iter)
                episodes = len(seeds) * r.eval_every * e.num_envs
                rate = float(faults.sum()) / episodes
                if rate > r.max_physics_fault_rate:
                    say(f"{fresh_line()}error: {fault_text(ci + 1, faults, episodes, d)}; above "
                          f"--max_physics_fault_rate {r.max_physics_fault_rate:g}: stopping rather than training on "
                          f"restarted simulations; the last good checkpoint, {rundir.latest_checkpoint(d)}, is kept "
                          f"(--resume {d} --max_physics_fault_rate X goes on)")
                    return 1
                if faults.sum() and not faults_said:  # said once; every chunk's count is in the metrics
                    faults_said = True
                    say(f"{fresh_line()}warning: {fault_text(ci + 1, faults, episodes, d)}")
                for i, s in enumerate(seeds):
                    history[s].append(float(m["eval_success"][i]))
                if r.keep_best:
                    pol = sharding.to_host(rundir.policy_tree(carry))  # actor + normalizers only (a gather)
                    if primary:
                        rundir.snapshot_if_best(d, pol, seeds, m["eval_success"], ci + 1, steps, wall, r.keep_best,
                                                r.eval_episodes, snap_meta)
                stop = thr is not None and held(history, thr, r.stop_evals)
                # decided together: a signal or the clock of any one process stops them all at this chunk
                out_of_time = sharding.agree(r.time_limit is not None and time.time() - t0 >= r.time_limit)
                signum = sharding.agree_max(signals.signum or 0)
                halt = stop or out_of_time or signum > 0
                if (ci + 1) % r.checkpoint_every == 0 or ci + 1 == n_chunks or halt:
                    rundir.save_checkpoint(res.mngr, ci + 1, carry, {"chunk": ci + 1, "wall_s": wall})
                    if primary:
                        rundir.prune_snapshots(d, r.keep_best)
                if primary:
                    progress(steps, start_steps, float(m["eval_success"].mean()), done=ci + 1 == n_chunks or halt)
                if signum:
                    say(f"stopped by {signal.Signals(signum).name} at {steps:,} env steps/seed; checkpoint "
                        f"{ci + 1} written; continue with {resume_cmd}")
                    return exit_code(signum)
                if stop:
                    say(f"stopped at {steps:,} env steps/seed: every seed's success >= {thr} in its last "
                          f"{r.stop_evals} evaluations (--stop_success); checkpoint {ci + 1} written")
                    break
                if out_of_time and ci + 1 < n_chunks:
                    say(f"stopped at {steps:,} env steps/seed after {time.time() - t0:,.0f} s (--time_limit "
                          f"{r.time_limit:g}); checkpoint {ci + 1} written; continue with {resume_cmd}")
                    break
        except rundir.WriteError as ex:  # disk full, permission, I/O: one line, the last good checkpoint named
            say(f"{fresh_line()}error: {ex}")
            return 1
        except rundir.SaveError as ex:
            say(f"{fresh_line()}error: {rundir.write_failure(f'policy snapshot {ex.out}', ex.cause, d)}")
            return 1
        except OSError as ex:  # appending metrics.jsonl / queries.jsonl
            say(f"{fresh_line()}error: {rundir.write_failure(f'the metrics of {d}', ex, d)}")
            return 1
    res.close()
    say(summary(d, seeds, time.time() - t0, n_chunks, prog))
    return 0


DEMO_NOISE = ("demo_noise_prob", "demo_noise_std")


def grid_build_config(cfg: Config, members) -> Config:
    """The config the trainer is built from, for the batched ``members`` ([(values, seed)]):
    with demo noise in the grid the demonstrator is built clean and each member's noise is
    added from its knobs (demos.demo_rollout); a query budget or relabel window in the grid
    builds the shapes for the grid's largest value (each member masked to its own)."""
    vals = [v for v, _ in members]
    goal = {}
    if any(k in DEMO_NOISE for k in vals[0]):
        goal["demo_noise_prob"] = 0.0
    if "query_budget" in vals[0]:
        goal["query_budget"] = int(max(v["query_budget"] for v in vals))
    if "relabel_window" in vals[0]:
        goal["relabel_window"] = max(v["relabel_window"] for v in vals)
    return dataclasses.replace(cfg, goal=dataclasses.replace(cfg.goal, **goal)) if goal else cfg


def grid_knobs(cfg: Config, members, horizon: int) -> dict:
    """Per-member values of the ``--grid`` settings, (members,) float32 each (demo noise: both
    its probability and its std, the one not in the grid at its configured value). What the
    graph derives from them on the host, as an unbatched run derives its constants: the
    relabel window in steps (``window_steps``) and the paced rule's queries per iteration
    (``query_rate``)."""
    import jax.numpy as jnp
    import numpy as np

    from goaljax.demos import window_steps
    from goaljax.goal import paced_rate

    names = list(members[0][0])
    if any(k in DEMO_NOISE for k in names):
        names += [k for k in DEMO_NOISE if k not in names]
    value = lambda vals, k: vals[k] if k in vals else float(getattr(cfg.goal, k))
    per = {k: [value(v, k) for v, _ in members] for k in names}
    if "relabel_window" in per:
        per["window_steps"] = [window_steps(x, horizon) for x in per.pop("relabel_window")]
    if "query_budget" in per:
        g = cfg.goal
        per["query_rate"] = [paced_rate(int(b), cfg.env.num_envs, horizon, g.query_spread) if g.query_spread else 0.0
                             for b in per["query_budget"]]
    return {k: jnp.asarray(np.asarray(v, np.float32)) for k, v in per.items()}


def fault_text(chunk: int, faults, episodes: int, d: str) -> str:
    return (f"physics faults in chunk {chunk}: {int(faults.sum())} of the {episodes:,} collected episodes "
            f"({faults.sum() / episodes:.1%}) had a step MuJoCo reset to qpos0 (bad qpos/qvel/qacc) or that "
            f"went non-finite (per seed: {', '.join(str(int(x)) for x in faults)}; physics_faults in "
            f"{os.path.join(d, METRICS)})")


def disk_space_warning(d: str, free: int, size: int, buffer: int, keep: int):
    """One line when ``free`` bytes hold fewer than keep + 1 checkpoints of up to ``size``
    bytes each (the carry's; the replay buffer, ``buffer`` bytes, dominates it); else None."""
    if free >= (keep + 1) * size:
        return None
    return (f"warning: {rundir.mib(free)} free under {d} holds fewer than --keep_checkpoints {keep} + 1 checkpoints "
            f"of up to {rundir.mib(size)} each (the replay buffer is {rundir.mib(buffer)} of it); a checkpoint "
            "that does not fit stops the run")


def summary(d: str, seeds, sitting_s: float, n_chunks: int, prog: str = "python -m goaljax.train") -> str:
    """What a run left and where, printed when it ends (read back from its files)."""
    hist = {s: [] for s in seeds}
    last_steps, ckpt = 0, rundir.latest_checkpoint(d)
    for ln in rundir.read_lines(os.path.join(d, METRICS)):
        row = json.loads(ln)
        if row["seed"] in hist:
            hist[row["seed"]].append((row["success_rate"], row["env_steps"]))
            last_steps = max(last_steps, row["env_steps"])
    lines = [f"run {d}: {last_steps:,} env steps per seed, {sitting_s:,.0f} s in this sitting"]
    for s, h in hist.items():
        if h:
            best = max(h)
            lines.append(f"  seed {s}: final success {h[-1][0]:.3f}, best {best[0]:.3f} at {best[1]:,} env steps")
    lines.append(f"  metrics {os.path.join(d, METRICS)}, TensorBoard {os.path.join(d, 'tb')}, "
                 f"checkpoint {ckpt} of {n_chunks} in {os.path.join(d, CKPT)}, best policies {os.path.join(d, BEST)}")
    lines.append(f"  curves: python -m goaljax.plot {d} -o {os.path.join(d, 'curves.png')}")
    if ckpt is not None and ckpt < n_chunks:
        lines.append(f"  continue: {prog} --resume {d}")
    return "\n".join(lines)


def _ratio(num, den):
    den = float(den)
    return float(num) / den if den > 0 else None


# per-iteration metrics of the algorithms with demonstrations, logged as their chunk means where present
DEMO_METRICS = ("imitation_loss", "q_filter_pass",
                "disc_loss", "grad_penalty", "d_expert", "d_agent", "gail_reward",  # goalgail
                "td_loss", "nstep_loss", "demo_share")  # dqfd


def goal_metrics(m, i) -> dict:
    """Per-seed metrics of one chunk of an algorithm with demonstrations (GoAL's sums over
    its iterations turned into means)."""
    import numpy as np

    out = {k: float(np.mean(m[k][i])) for k in DEMO_METRICS if k in m}
    if "queries" in m:  # GoAL: the imitator and the queries
        out.update({
            "imitator_loss": _ratio(np.sum(m["imitator_loss_sum"][i]), np.sum(m["imitator_steps"][i])),
            "imitator_owed": int(m["imitator_owed"][i][-1]),  # steps still owed at the chunk's end
            "lambda2": float(m["lambda2"][i][-1])})
        out.update({
            "queries_chunk": int(np.sum(m["queries"][i])),
            "conf_queried": _ratio(np.sum(m["conf_queried_sum"][i]), np.sum(m["conf_queried_n"][i])),
            "conf_not_queried": _ratio(np.sum(m["conf_other_sum"][i]), np.sum(m["conf_other_n"][i])),
            # answered outside the graph (teach, --expert mpc): after this row, in queries.jsonl
            "demo_success": (None if "query_physics" in m
                             else _ratio(np.sum(m["demo_success_sum"][i]), np.sum(m["queries"][i]))),
            "query_threshold": _finite(m["query_threshold"][i][-1]),  # in force at the chunk's last iteration
            "conf_omega": _finite(np.nanmean(m["conf_omega"][i])) if np.any(np.isfinite(m["conf_omega"][i])) else None,
            "quantile_crossing": float(np.mean(m["quantile_crossing"][i]))})
    return out


def _write_queries(path, m, seeds, ci, every, per_iter) -> None:
    """One line per query: when, its goal, its C (None: before the first demo, C = inf),
    the threshold in force (None: none or infinite) and whether the demo succeeded."""
    import numpy as np

    from goaljax.hostq import new_queries

    ok = np.asarray(m["query_ok"])
    with open(path, "a") as f:
        for (i, k, j), q in new_queries(m, seeds, ci, every, per_iter):
            f.write(json.dumps({"seed": q["seed"], "chunk": q["chunk"], "iteration": q["iteration"],
                                "env_steps": q["env_steps"], "goal": [round(float(x), 5) for x in q["goal"]],
                                "c": q["c"], "threshold": q["threshold"],
                                "demo_success": bool(ok[i, k, j] > 0.5)}) + "\n")


def query_hook(cfg: Config):
    """The hook that answers GoAL's queries outside the graph, if ``--expert`` names one
    (mpc: goaljax.mpc's planner), else None."""
    if cfg.run.algo != "goal" or cfg.goal.expert != "mpc":
        return None
    from goaljax.mpc import MPCError, QueryPlanner, run_planner

    # training waits while a query is planned: its rollouts may take the CPUs (the same bits);
    # a resumed run plans with the settings it began with (LOGDIR/mpc.json)
    try:
        planner = run_planner(cfg.run.logdir, threads=max(1, min(os.cpu_count() or 1, 8)),
                              say=lambda s: print(s, file=sys.stderr, flush=True))
    except MPCError as e:
        raise SystemExit(f"error: {e}")
    return QueryPlanner(planner, cfg.run.logdir)


def main(argv=None) -> int:
    try:
        cfg = resolve(argv)
        lock = open_logdir(cfg)
    except (ConfigError, rundir.LogdirLocked) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        if lock.stale is not None:
            print(f"note: took over the lock of {cfg.run.logdir} from PID {lock.stale}, which ended without "
                  "releasing it", file=sys.stderr)
        return run(cfg)
    except KeyboardInterrupt:  # before the loop's own handling is installed (while compiling, restoring)
        last = rundir.latest_checkpoint(cfg.run.logdir)
        print(f"{fresh_line()}interrupted before training began; "
              + (f"the last checkpoint is {last}: python -m goaljax.train --resume {cfg.run.logdir}"
                 if last is not None else "no checkpoint was written"), file=sys.stderr)
        return 130
    finally:
        lock.release()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
