"""``python -m goaljax.plot D1 [D2 ...] -o curves.png``: eval success vs env steps,
mean ± SD over the seeds of each run directory, one line per run. ``--column NAME``
plots another column of ``metrics.jsonl`` instead, e.g. ``eval_pos_met`` (how often a
hand manipulation episode ends within the position threshold) or ``eval_distance``
(seeds or runs that do not log it, such as a run from before it was logged, are left out,
each run with a line saying so).

``--coverage``: instead, a heatmap per run of the goals GoAL queried (``queries.jsonl``,
first two goal coordinates, all seeds pooled): the paper's Fig. 6 on point2d.

``--queries``: instead, per run, the queries spent over training per seed (the paper's
Fig. 4), and the mean confidence C of the queried vs the scored-but-not-queried failed
episodes per evaluation (from ``metrics.jsonl``), with the threshold in force.

``--summary T``: instead, a markdown table per run: env steps at which each seed's eval
success first reached T, the same for the mean over seeds, its ratio to the FIRST run
given (the baseline), final success and queries used per seed."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import defaultdict


def run_name(d: str) -> str:
    """A run folder's name in tables, legends and titles: its last path component."""
    return os.path.basename(os.path.normpath(d))


def load(d: str, column: str = "success_rate", skip_missing: bool = False):
    """[(env_steps, [``column`` of each seed]), ...] sorted by steps (``skip_missing``: of
    the rows that log it; see ``load_records``)."""
    by_step = defaultdict(list)
    for rows in load_records(d, column, skip_missing).values():
        for step, y, _ in rows:
            by_step[step].append(y)
    return sorted(by_step.items())


def load_records(d: str, column: str = "success_rate", skip_missing: bool = False):
    """{seed: [(env_steps, success, queries_used or None), ...]} sorted by steps; success is
    ``column`` (success_rate, or success_unseen of a --goal_split run). A row without
    ``column`` is an error, or with ``skip_missing`` left out (a seed none of whose rows has
    it is then absent: a run reused from before the column was logged)."""
    path = os.path.join(d, "metrics.jsonl")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{d}: no metrics.jsonl (not a goaljax run directory)")
    out = defaultdict(dict)
    for line in open(path):
        if line.strip():
            r = json.loads(line)
            if column not in r:
                if skip_missing:
                    continue
                raise ValueError(f"{d}: its metrics.jsonl has no {column!r} (columns: {', '.join(sorted(r))})")
            out[r["seed"]][r["env_steps"]] = (r[column], r.get("queries_used"))
    return {k: [(s, *v[s]) for s in sorted(v)] for k, v in sorted(out.items())}


def reached(y: float, t: float) -> bool:
    """Success rate ``y`` >= ``t``, with 1e-6 slack: rates are float32 k/n (45/50 is 0.89999998)."""
    return y >= t - 1e-6


def first_reach(rows, t: float):
    """First env_steps whose success has reached t, or None."""
    return next((s for s, y, *_ in rows if reached(y, t)), None)


def summary(runs, t: float) -> str:
    recs = {d: load_records(d) for d in runs}
    lines = [f"| run | seeds | env steps to {t:g}, per seed | mean over seeds reaches {t:g} at | vs {run_name(runs[0])} "
             "| last eval (env steps): success per seed | queries used |", "|---|---|---|---|---|---|---|"]
    base = None
    for i, (d, by_seed) in enumerate(recs.items()):
        rates = [{s: y for s, y, _ in r} for r in by_seed.values()]  # per seed: env_steps -> success
        steps = sorted(set.intersection(*(set(r) for r in rates)))
        mean = [(s, sum(r[s] for r in rates) / len(rates)) for s in steps]
        m = first_reach(mean, t)
        base = m if i == 0 else base
        last = steps[-1] if steps else None
        fmt = lambda v: f"{v:,}" if v is not None else f"not by {last:,}"
        per = " / ".join(fmt(first_reach(r, t)) for r in by_seed.values())
        ratio = f"{m / base:.2f}" if (m is not None and base) else "—"
        fin = " / ".join(f"{r[last]:.2f}" for r in rates) if last else "—"
        q = [r[-1][2] for r in by_seed.values()]
        qs = " / ".join(str(x) for x in q) if all(x is not None for x in q) else "—"
        lines.append(f"| {run_name(d)} | {len(by_seed)} | {per} | {fmt(m)} | {ratio} "
                     f"| ({last:,}) {fin} | {qs} |")
    return "\n".join(lines)


def load_queries(d: str):
    path = os.path.join(d, "queries.jsonl")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{d}: no queries.jsonl (not a --algo goal run directory)")
    return [json.loads(line)["goal"][:2] for line in open(path) if line.strip()]


def _save(fig, out: str, suptitle=None) -> int:
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(out)
    return 0


def queries(runs, out: str, title) -> int:
    try:
        spent = {d: load_records(d) for d in runs}
        rows = {d: [json.loads(ln) for ln in open(os.path.join(d, "metrics.jsonl")) if ln.strip()] for d in runs}
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(runs), figsize=(4.5 * len(runs), 6.5), squeeze=False)
    for j, d in enumerate(runs):
        name = run_name(d)
        ax = axes[0, j]
        for seed, recs in spent[d].items():
            ax.step([0] + [s for s, *_ in recs], [0] + [q or 0 for *_, q in recs], where="post", label=f"seed {seed}")
        ax.set_title(f"{name}: queries used", fontsize=9)
        ax.set_xlabel("env steps per seed")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax = axes[1, j]
        for key, label in (("conf_queried", "C queried"), ("conf_not_queried", "C not queried"),
                           ("query_threshold", "threshold")):
            pts = sorted((r["env_steps"], r[key]) for r in rows[d] if r.get(key) is not None)
            if pts:
                by = defaultdict(list)
                for s, v in pts:
                    by[s].append(v)
                xs = sorted(by)
                ax.plot(xs, [sum(by[s]) / len(by[s]) for s in xs], label=label, ls="--" if key == "query_threshold" else "-")
        ax.set_title(f"{name}: mean C of scored failed episodes", fontsize=9)
        ax.set_xlabel("env steps per seed")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _save(fig, out, title)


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
        ax.set_title(f"{run_name(d)}\n{len(g)} queries, {covered:.0%} of cells", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    return _save(fig, out, title)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m goaljax.plot", description=__doc__)
    p.add_argument("runs", nargs="+", help="run directories (each with metrics.jsonl)")
    p.add_argument("-o", "--out", default="curves.png")
    p.add_argument("--title", default=None)
    p.add_argument("--column", default="success_rate",
                   help="the metrics.jsonl column to plot (e.g. eval_pos_met, eval_rot_met, eval_distance)")
    p.add_argument("--labels", nargs="+", default=None, metavar="LABEL",
                   help="the curves' legend, one per run (default: each run folder's name)")
    p.add_argument("--coverage", action="store_true", help="heatmap of queried goals (GoAL runs)")
    p.add_argument("--queries", action="store_true", help="queries over training and C of queried vs not (GoAL runs)")
    p.add_argument("--summary", type=float, default=None, metavar="T",
                   help="print a steps-to-T table (first run = baseline) instead of plotting")
    p.add_argument("--bins", type=int, default=10)
    p.add_argument("--extent", type=float, nargs=4, default=[-1, 1, -1, 1], metavar=("X0", "X1", "Y0", "Y1"))
    a = p.parse_args(argv)
    if a.labels is not None and len(a.labels) != len(a.runs):
        print(f"error: --labels gives {len(a.labels)} label(s) for {len(a.runs)} run(s): one per run", file=sys.stderr)
        return 2
    if a.coverage:
        return coverage(a.runs, a.out, a.title, a.bins, a.extent)
    if a.queries:
        return queries(a.runs, a.out, a.title)
    if a.summary is not None:
        if not 0.0 <= a.summary <= 1.0:
            print(f"error: --summary must be a success rate in [0, 1], got {a.summary}", file=sys.stderr)
            return 2
        try:
            print(summary(a.runs, a.summary))
        except (FileNotFoundError, ValueError, KeyError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        return 0
    names = dict(zip(a.runs, a.labels or [run_name(d) for d in a.runs]))
    try:  # a run (or seed) that does not log the column is left out, with a line saying so
        data = {d: load(d, a.column, skip_missing=True) for d in a.runs}
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for d in [d for d, rows in data.items() if not rows]:
        print(f"plot: {d} logs no {a.column!r}: left out of {a.out}", file=sys.stderr)
        del data[d]
    if not data:
        print(f"error: no run given logs {a.column!r} in its metrics.jsonl", file=sys.stderr)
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
        ax.plot(x, m, label=f"{names[d]} ({n} seed{'s' * (n > 1)})")
        ax.fill_between(x, m - sd, m + sd, alpha=0.2)
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel("eval success rate" if a.column == "success_rate" else a.column)
    if a.column in ("success_rate", "success_unseen", "eval_pos_met", "eval_rot_met"):
        ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    if a.title:
        ax.set_title(a.title)
    return _save(fig, a.out)


if __name__ == "__main__":
    sys.exit(main())
