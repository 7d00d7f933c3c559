"""``python -m goaljax.plot D1 [D2 ...] -o curves.png``: eval success vs env steps,
mean ± SD over the seeds of each run directory, one line per run.

``--coverage``: instead, a heatmap per run of the goals GoAL queried (``queries.jsonl``,
first two goal coordinates, all seeds pooled): the paper's Fig. 6 on point2d."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import defaultdict


def load(d: str):
    path = os.path.join(d, "metrics.jsonl")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{d}: no metrics.jsonl (not a goaljax run directory)")
    by_step = defaultdict(list)
    for line in open(path):
        if line.strip():
            r = json.loads(line)
            by_step[r["env_steps"]].append(r["success_rate"])
    return sorted(by_step.items())


def load_queries(d: str):
    path = os.path.join(d, "queries.jsonl")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{d}: no queries.jsonl (not a --algo goal run directory)")
    return [json.loads(line)["goal"][:2] for line in open(path) if line.strip()]


def coverage(runs, out: str, title, bins: int, extent) -> int:
    try:
        data = {d: load_queries(d) for d in runs}
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(data), figsize=(4 * len(data), 3.8), squeeze=False)
    for ax, (d, goals) in zip(axes[0], data.items()):
        g = np.asarray(goals, float).reshape(-1, 2)
        h, _, _ = np.histogram2d(g[:, 0], g[:, 1], bins=bins, range=[extent[:2], extent[2:]])
        im = ax.imshow(h.T, origin="lower", extent=extent, cmap="viridis")
        covered = (h > 0).mean()
        ax.set_title(f"{os.path.basename(os.path.normpath(d))}\n{len(g)} queries, {covered:.0%} of cells", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(out)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m goaljax.plot", description=__doc__)
    p.add_argument("runs", nargs="+", help="run directories (each with metrics.jsonl)")
    p.add_argument("-o", "--out", default="curves.png")
    p.add_argument("--title", default=None)
    p.add_argument("--coverage", action="store_true", help="heatmap of queried goals (GoAL runs)")
    p.add_argument("--bins", type=int, default=10)
    p.add_argument("--extent", type=float, nargs=4, default=[-1, 1, -1, 1], metavar=("X0", "X1", "Y0", "Y1"))
    a = p.parse_args(argv)
    if a.coverage:
        return coverage(a.runs, a.out, a.title, a.bins, a.extent)
    try:
        data = {d: load(d) for d in a.runs}
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6, 4))
    for d, rows in data.items():
        x = np.array([s for s, _ in rows])
        ys = [np.asarray(v) for _, v in rows]
        m, sd = np.array([y.mean() for y in ys]), np.array([y.std() for y in ys])
        n = max(len(y) for y in ys)
        ax.plot(x, m, label=f"{os.path.basename(os.path.normpath(d))} ({n} seed{'s' * (n > 1)})")
        ax.fill_between(x, m - sd, m + sd, alpha=0.2)
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel("eval success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    if a.title:
        ax.set_title(a.title)
    fig.tight_layout()
    fig.savefig(a.out, dpi=120)
    print(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
