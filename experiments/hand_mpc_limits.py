"""Where a hand demonstrator's demos fail: success by how far the goal is from the start.

HandManipulate goals (Block, Egg: position and full rotation) put the target up to
4 cm along x, 6 cm along -y and 6 cm above the object's start (the reference's
``target_position_range``; ``envs/hand.py``). This reads a demo file (``goaljax.demofile``
format, e.g. one written by ``python -m goaljax.mpc``) and prints, for quartiles of the
goal's offset from the object's start position (its norm and each axis) and of the
rotation angle to the goal at the start, how many demos met the goal (with the 95 %
Wilson interval), how often each threshold was met at the final step, the median final
errors (from the env's own ``goal_distances``), and the mean signed final position
error, so that a planner that stops short along an axis shows as an error of the
opposite sign to that axis's offset; then, for the goals highest above the start and
farthest along -y, how far the object got along that direction at any step.

    python -m experiments.hand_mpc_limits experiments/results/hand_mpc_demos/hand_block.npz --task hand_block

With ``--compare FILE ...`` it instead prints one row per file on the goals the files
share (the first ``--first`` demos; files recorded with one seed have the same goals):
which were met, how often each threshold was, the median final errors. That is how a
planner setting probed on 20 goals is read against the committed file's demos.
"""

from __future__ import annotations

import argparse
import math

import jax.numpy as jnp
import numpy as np

from goaljax import demofile
from goaljax.envs import make
from goaljax.envs.hand import ROTATION_THRESHOLD
from goaljax.mpc import wilson


def breakdown(env, ag: np.ndarray, g: np.ndarray) -> dict:
    """Per demo: goal offset from the start (m), start and final errors, met flags."""
    d_pos, d_rot = (np.asarray(x) for x in env.goal_distances(jnp.asarray(ag[:, -1]), jnp.asarray(g)))
    _, rot0 = (np.asarray(x) for x in env.goal_distances(jnp.asarray(ag[:, 0]), jnp.asarray(g)))
    pos_met, rot_met = d_pos < env.distance_threshold, d_rot < ROTATION_THRESHOLD
    return {"offset": g[:, :3] - ag[:, 0, :3], "rot0": rot0, "d_pos": d_pos, "d_rot": d_rot,
            "err": ag[:, -1, :3] - g[:, :3], "pos_met": pos_met, "rot_met": rot_met, "ok": pos_met & rot_met}


def rows(b: dict, name: str, key: np.ndarray, unit: str, scale: float) -> list[str]:
    """One markdown row per quartile of ``key``."""
    edges = np.quantile(key, [0, 0.25, 0.5, 0.75, 1])
    out = []
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        m = (key >= lo) & ((key < hi) if i < 3 else (key <= hi))
        k, n = int(b["ok"][m].sum()), int(m.sum())
        w = wilson(k, n)
        err = 100 * b["err"][m].mean(0)
        out.append(f"| {name} | {scale * lo:+.1f} to {scale * hi:+.1f} {unit} | {n} | {k / n:.2f} "
                   f"({w[0]:.2f}-{w[1]:.2f}) | {b['pos_met'][m].mean():.2f} | {b['rot_met'][m].mean():.2f} | "
                   f"{100 * np.median(b['d_pos'][m]):.2f} | {np.median(b['d_rot'][m]):.3f} | "
                   f"{err[0]:+.1f} / {err[1]:+.1f} / {err[2]:+.1f} |")
    return out


def reach(ag: np.ndarray, g: np.ndarray) -> list[str]:
    """How far along +z and -y the object got at any step, against the goal's offset, for
    the quarter of goals highest above the start and the quarter farthest along -y."""
    out = []
    for name, axis, sign in (("highest quarter (z)", 2, 1.0), ("farthest quarter (-y)", 1, -1.0)):
        want = sign * (g[:, axis] - ag[:, 0, axis])  # how far the goal is along the direction
        got = sign * (ag[:, :, axis] - ag[:, :1, axis])  # (N, H+1) how far the object is
        m = want >= np.quantile(want, 0.75)
        most = got[m].max(1)
        out.append(f"| {name} | {int(m.sum())} | {100 * np.median(want[m]):.1f} | {100 * np.median(most):.1f} "
                   f"({100 * np.quantile(most, 0.9):.1f}) | {100 * np.median(got[m][:, -1]):.1f} | "
                   f"{np.mean(most > want[m] - 0.01):.2f} |")
    return out


def mcnemar(b: int, c: int) -> float:
    """Two-sided exact McNemar p of b vs c discordant pairs (a binomial test at 1/2)."""
    m = b + c
    if m == 0:
        return 1.0
    tail = sum(math.comb(m, i) for i in range(min(b, c) + 1)) / 2**m
    return min(1.0, 2 * tail)


def compare(env, files: list[str], first: int) -> None:
    """One summary row per demo file on their first ``first`` goals (the same goals in each)."""
    loaded = []
    for f in files:
        try:
            arrays, _ = demofile.load(f, env)
        except demofile.DemoFileError as e:
            raise SystemExit(f"error: {e}")
        loaded.append((f, np.asarray(arrays["ag"], np.float64), np.asarray(arrays["g"], np.float64)))
    n = min(len(g) for _, _, g in loaded)
    n = min(n, first) if first else n
    g0 = loaded[0][2][:n]
    for f, _, g in loaded[1:]:
        if not np.array_equal(g[:n], g0):
            raise SystemExit(f"error: {f} plans other goals than {files[0]} in its first {n} demos (another seed?)")
    print(f"the first {n} goals of {len(files)} files\n")
    print("| file | goals met | which | position met | rotation met | median d_pos (cm) | median d_rot (rad) |")
    print("|---|---|---|---|---|---|---|")
    oks = []
    for f, ag, g in loaded:
        b = breakdown(env, ag[:n], g[:n])
        oks.append(b["ok"])
        which = ", ".join(str(i) for i in np.flatnonzero(b["ok"])) if n <= 40 else f"({n} goals: not listed)"
        print(f"| {f} | {int(b['ok'].sum())} | {which or '-'} | {int(b['pos_met'].sum())} | {int(b['rot_met'].sum())} "
              f"| {100 * np.median(b['d_pos']):.2f} | {np.median(b['d_rot']):.3f} |")
    if len(oks) == 2:
        first, second = int((oks[0] & ~oks[1]).sum()), int((oks[1] & ~oks[0]).sum())
        print(f"\nmet by both {int((oks[0] & oks[1]).sum())}, only by the first {first}, only by the second "
              f"{second}; exact McNemar test, two-sided p = {mcnemar(first, second):.3f}")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("file", help="a demo file (.npz) with ag (N, H+1, 7) and g (N, 7)")
    p.add_argument("--task", required=True, choices=["hand_block", "hand_egg", "hand_pen"])
    p.add_argument("--compare", nargs="+", default=None, metavar="FILE",
                   help="more demo files of the task: one summary row per file on the goals they share")
    p.add_argument("--first", type=int, default=0, help="with --compare: only the first N goals (0: all they share)")
    a = p.parse_args(argv)
    env = make(a.task, physics="native", num_threads=1)
    if a.compare:
        return compare(env, [a.file] + a.compare, a.first)
    try:
        arrays, _ = demofile.load(a.file, env)
    except demofile.DemoFileError as e:
        raise SystemExit(f"error: {e}")
    ag, g = np.asarray(arrays["ag"], np.float64), np.asarray(arrays["g"], np.float64)
    b = breakdown(env, ag, g)
    k, n = int(b["ok"].sum()), len(g)
    w = wilson(k, n)
    print(f"{a.file}: {n} demos, {k} met ({k / n:.3f}, 95 % {w[0]:.2f}-{w[1]:.2f})\n")
    print("| goal | quartile | demos | success (95 %) | position met | rotation met | median d_pos (cm) "
          "| median d_rot (rad) | mean final error x / y / z (cm) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for line in (rows(b, "offset norm", np.linalg.norm(b["offset"], axis=1), "cm", 100)
                 + rows(b, "offset x", b["offset"][:, 0], "cm", 100)
                 + rows(b, "offset y", b["offset"][:, 1], "cm", 100)
                 + rows(b, "offset z", b["offset"][:, 2], "cm", 100)
                 + rows(b, "rotation at start", b["rot0"], "rad", 1)):
        print(line)
    print("\nHow far the object got (cm from its start, along the goal's direction):\n")
    print("| goals | demos | goal offset, median | furthest reached at any step, median (90th pct) | at the end, "
          "median | within 1 cm of the goal's offset at some step |")
    print("|---|---|---|---|---|---|")
    for line in reach(ag, g):
        print(line)
    err = 100 * b["err"]
    print(f"\nall demos: mean final error x / y / z {err[:, 0].mean():+.2f} / {err[:, 1].mean():+.2f} / "
          f"{err[:, 2].mean():+.2f} cm; correlation of each axis's final error with its offset "
          + " / ".join(f"{np.corrcoef(err[:, i], b['offset'][:, i])[0, 1]:+.2f}" for i in range(3)))


if __name__ == "__main__":
    main()
