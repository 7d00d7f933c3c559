"""Does the MPC hand demonstrator meet more goals when demos it met before are among its samples?

The planner (``goaljax.mpc``) refines a plan that starts at rest, a few random samples
at a time, and stops short of goals that need the object carried far (the demo files'
README). A demo it met toward another goal is a whole carrying motion. Here, for goal i
of a demo file (the recorder's goal ``fold_in(PRNGKey(seed), i)`` and samples
``default_rng([seed, i])``), the ``--library`` met demos of OTHER goals nearest in the
motion asked are rolled out beside the random samples at every env step: each one's
actions over the planned window (steps t .. t+k of that demo) replace one random sample
(the nominal stays sample 0). Nearest: goal offset from the object's start (in units of
the 1 cm threshold) plus the angle between the rotations from start to goal (in units
of 0.1 rad). The library is the file's met demos, leaving goal i's own out. With
``--library 0`` the planner is the recorder's, so the demo is the file's, bit for bit.

Each goal's outcome is a line of ``--out`` (JSONL; a rerun skips the goals done), and the
summary compares them with the file's own outcomes on the same goals (exact McNemar).

    python -m experiments.hand_mpc_library experiments/results/hand_mpc_demos/hand_block_knots4.npz \\
        --task hand_block --goals 0:40 --library 4 --out experiments/results/hand_mpc_library/block_L4.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from goaljax import demofile, mpc


def quat_mul(a, b):
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


def motion(ag0, g):
    """What a goal asks of an episode: (offset from the object's start (n, 3), the rotation
    from the start's orientation to the goal's as a unit quaternion (n, 4))."""
    conj = ag0[..., 3:] * np.asarray([1.0, -1.0, -1.0, -1.0])
    return g[..., :3] - ag0[..., :3], quat_mul(g[..., 3:], conj)


def nearest(ag0, g, lib_ag0, lib_g, n: int, pos_unit: float = 0.01, rot_unit: float = 0.1):
    """Indices of the ``n`` library demos whose asked motion is nearest this one's."""
    off, rot = motion(ag0[None], g[None])
    l_off, l_rot = motion(lib_ag0, lib_g)
    d = np.linalg.norm(l_off - off, axis=-1) / pos_unit
    w = np.abs(np.sum(l_rot * rot, -1)).clip(0.0, 1.0)  # q and -q: one rotation
    d = d + 2.0 * np.arccos(w) / rot_unit
    return np.argsort(d, kind="stable")[:n]


class LibraryPlanner(mpc.Planner):
    """The planner with fixed candidates: the chosen demos' actions over each planned window."""

    library = None  # (L, H, nu) actions of the chosen demos, set per goal

    def candidates(self, t_env: int, k: int):
        if self.library is None or not len(self.library):
            return None
        return self.library[:, t_env : t_env + k].astype(np.float64)


def parse_goals(spec: str, n: int) -> range:
    a, _, b = spec.partition(":")
    lo, hi = int(a or 0), int(b) if b else n
    if not 0 <= lo < hi <= n:
        raise SystemExit(f"error: --goals {spec}: the file holds goals 0:{n}")
    return range(lo, hi)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.hand_mpc_library", description=__doc__.split("\n")[0])
    p.add_argument("demos", help="a goaljax.mpc demo file (its planner, goals and met demos)")
    p.add_argument("--task", required=True, choices=mpc.TASKS)
    p.add_argument("--goals", default="0:40", help="the file's goals to plan again, LO:HI")
    p.add_argument("--library", type=int, default=4, help="met demos of other goals rolled out beside the samples")
    p.add_argument("--out", required=True, help="JSONL, one line per goal (continued on a rerun)")
    a = p.parse_args(argv)
    import jax

    from experiments.hand_mpc_limits import mcnemar
    from goaljax.envs import make

    if not 0 <= a.library < 32:
        raise SystemExit("error: --library must be 0 to 31 (each replaces one of the 32 samples)")
    env = make(a.task, "native", model="reference", num_threads=1)
    arrays, meta = demofile.load(a.demos, env)
    if meta.get("by") != "mpc":
        raise SystemExit(f"error: {a.demos} was not recorded by goaljax.mpc")
    goals = parse_goals(a.goals, arrays["ok"].shape[0])
    ok_file = arrays["ok"] > 0.5
    ag0, g, u = arrays["ag"][:, 0].astype(np.float64), arrays["g"].astype(np.float64), arrays["u"]
    planner = LibraryPlanner(env, mpc.recorded(meta["planner"]), meta["seed"])
    replay = mpc.replayer(env)
    reset = jax.jit(env.reset)
    base = jax.random.PRNGKey(meta["seed"])
    done = {}
    if os.path.exists(a.out):
        done = {r["goal"]: r for r in map(json.loads, open(a.out)) if r["library"] == a.library}
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    for i in goals:
        if i in done:
            continue
        s0 = reset(jax.random.fold_in(base, i))
        if not np.allclose(np.asarray(s0.desired_goal), g[i], atol=1e-6):
            raise SystemExit(f"error: goal {i} of {a.demos} is not fold_in(PRNGKey({meta['seed']}), {i})'s")
        others = np.flatnonzero(ok_file & (np.arange(len(ok_file)) != i))
        pick = others[nearest(ag0[i], g[i], ag0[others], g[others], a.library)] if a.library else others[:0]
        planner.library = u[pick]
        ep, secs, _ = mpc.demo_from(planner, replay, s0, np.random.default_rng([meta["seed"], i]))
        r = {"goal": i, "library": a.library, "ok": bool(ep["ok"] > 0.5), "file_ok": bool(ok_file[i]),
             "seconds": round(secs, 1), "from": [int(x) for x in pick]}
        with open(a.out, "a") as f:
            f.write(json.dumps(r) + "\n")
        done[i] = r
        print(f"goal {i}: {secs:.1f} s, {'met' if r['ok'] else 'missed'} (file: {'met' if r['file_ok'] else 'missed'})",
              flush=True)
    rows = [done[i] for i in goals if i in done]
    both = sum(r["ok"] and r["file_ok"] for r in rows)
    only_new = sum(r["ok"] and not r["file_ok"] for r in rows)
    only_file = sum(r["file_ok"] and not r["ok"] for r in rows)
    print(f"{len(rows)} goals: met {sum(r['ok'] for r in rows)} with {a.library} library demos, "
          f"{sum(r['file_ok'] for r in rows)} in the file; both {both}, only with the library {only_new}, "
          f"only in the file {only_file}; exact McNemar p = {mcnemar(only_new, only_file):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
