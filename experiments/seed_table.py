"""Per-seed numbers of GoAL runs, one markdown row per cell, read from their files.

For each cell (a run folder, or the ``<cell>__seed=K`` folders a ``split_seeds`` sweep
writes, grouped back into their cell; a sweep's unfinished runs only with ``--partial``):
final success, the mean of the last three evaluations, the mean of all of them (the area
under the learning curve over its length, the evaluations being evenly spaced: where a
seed's take-off moves a little, its final level moves much and this little), success at
``--at`` env steps, env steps to each ``--to`` threshold, queries used and the env steps
of the last one, the demos that missed their goal, and how much more uncertain the queried
failures were than those scored and passed over (the median, over the evaluations whose
chunk queried, of ``conf_queried / conf_not_queried``). Values per seed are joined by
" / " in seed order, then the mean ± SD (population SD, as the sweep's tables) where every
seed has one. ``--column success_unseen`` reads the held-out goals' success of a
``--goal_split`` run in place of ``success_rate``. ``--lifted Z`` adds the share of each
seed's queried goals whose height is above Z (fetch_pick_place lifts half of its goals off
the table, whose goals lie at z = 0.42489: ``--lifted 0.435``). ``--mean_of NAME...``
adds each logged metric's mean over a seed's evaluation rows (``q_filter_pass``: the
share of minibatch rows the Q-filter kept, over the run). ``--against FLAG=VALUE``
adds, for each cell, its final success, mean of the last three and mean over the run minus
those of the cell that differs from it only in FLAG being VALUE, seed by seed (a seed
keeps its initial networks and env stream across a sweep's cells, so the paired
differences leave out how hard each seed's draw is), then their mean ± SD and on how many
seeds the cell is the higher.

    python -m experiments.seed_table experiments/results/sweeps/paced_fetch_push --at 304000 --to 0.5 0.8
    python -m experiments.seed_table experiments/results/sweeps/table1_relabel_window_fetch_push --against relabel_window=0.5
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import statistics
import sys

from goaljax import rundir
from goaljax.plot import first_reach, load_records, run_name
from goaljax.sweep import DONE, mean_sd


def seed_runs(paths: list[str], partial: bool = False) -> dict:
    """{cell name: [(seed, run folder)]}: a sweep folder's finished cells (split seeds
    grouped; with ``partial`` the running ones too) or run folders."""
    cells: dict = {}
    for p in paths:
        sweep = os.path.isdir(os.path.join(p, "cells"))
        runs = sorted(glob.glob(os.path.join(p, "cells", "*"))) if sweep else [p]
        for r in runs:
            if not os.path.isfile(os.path.join(r, "metrics.jsonl")):
                continue
            if sweep and not partial and not os.path.isfile(os.path.join(r, DONE)):
                continue
            name = run_name(r)
            m = re.fullmatch(r"(.*)__seed=(\d+)", name)
            cell, seed = (m.group(1), int(m.group(2))) if m else (name, None)
            if m and os.path.isdir(os.path.join(os.path.dirname(r), cell)):
                continue  # merged into its cell's folder already: read it there
            cells.setdefault(cell, []).append((seed, r))
    return cells


def queries(run: str) -> dict:
    """{seed: [query rows]} of a run (empty without queries.jsonl: not a GoAL run)."""
    out: dict = {}
    for line in rundir.read_lines(os.path.join(run, "queries.jsonl")):
        q = json.loads(line)
        out.setdefault(q["seed"], []).append(q)
    return out


def c_ratios(run: str) -> dict:
    """{seed: [conf_queried / conf_not_queried of each evaluation whose chunk queried]}: how
    much more uncertain the queried failures were than the scored ones passed over."""
    out: dict = {}
    for line in rundir.read_lines(os.path.join(run, "metrics.jsonl")):
        r = json.loads(line)
        q, n = r.get("conf_queried"), r.get("conf_not_queried")
        if r.get("queries_chunk") and q is not None and n:
            out.setdefault(r["seed"], []).append(q / n)
    return out


def metric_means(run: str, names) -> dict:
    """{seed: {name: mean of the metric over the seed's rows that log it, or None where
    none does}} of a run, its rows read as ``load_records`` reads the success."""
    out: dict = {}
    for n in names:
        for seed, rows in load_records(run, n, skip_missing=True).items():
            got = [v for _, v, _ in rows if v is not None]
            out.setdefault(seed, {})[n] = sum(got) / len(got) if got else None
    return out


def seed_stats(rows, qs, at: int | None, tos: list[float], ratios=(), lifted: float | None = None,
               means=None) -> dict:
    """One seed's numbers from its [(env_steps, success, queries_used)], query rows and C
    ratios; ``lifted``: also the share of its queried goals above that height; ``means``:
    its ``metric_means``."""
    ys = [y for _, y, _ in rows]
    at_y = next((y for s, y, _ in rows if s >= at), None) if at is not None else None
    return {"final": ys[-1], "last3": sum(ys[-3:]) / len(ys[-3:]), "mean": sum(ys) / len(ys), "at": at_y,
            "to": [first_reach(rows, t) for t in tos], "queries": len(qs),
            "last_query": max((q["env_steps"] for q in qs), default=None),
            "missed": sum(1 for q in qs if q.get("demo_success") is False), "env_steps": rows[-1][0],
            "c_ratio": statistics.median(ratios) if ratios else None,
            "lifted": (sum(q["goal"][2] > lifted for q in qs) / len(qs)) if lifted is not None and qs else None,
            "means": dict(means or {})}


def cell_stats(runs, at, tos, lifted=None, column="success_rate", mean_of=()) -> list[tuple]:
    """[(seed, stats)] of a cell, in seed order; success is ``column`` of its rows."""
    out = []
    for _, r in runs:
        qs, cr = queries(r), c_ratios(r)
        ms = metric_means(r, mean_of)
        for seed, rows in load_records(r, column).items():
            if rows:
                out.append((seed, seed_stats(rows, qs.get(seed, []), at, tos, cr.get(seed, ()), lifted,
                                             ms.get(seed))))
    return sorted(out, key=lambda x: x[0])


def cell_order(name: str) -> list:
    """Sort key of a cell name whose numbers compare as numbers (query_budget=5 before 10)."""
    parts = re.split(r"(\d+(?:\.\d+)?(?:e-?\d+)?)", name)  # text, number, text, ...: alike at each index
    return [float(t) if i % 2 else t for i, t in enumerate(parts)]


def joined(vals, fmt) -> str:
    s = " / ".join("—" if v is None else fmt(v) for v in vals)
    got = [v for v in vals if v is not None]
    if len(got) == len(vals) > 1:
        mean, sd = mean_sd(got)
        s += f" ({fmt(mean)} ± {fmt(sd)})"
    return s


def sets(part: str, flag: str) -> bool:
    """A cell name's ``__``-separated part is ``flag=value``."""
    return "=" in part and part.split("=", 1)[0] == flag


def reference(cell: str, against: str) -> str | None:
    """The name of the cell that differs from ``cell`` only in FLAG=VALUE (``against``);
    None when ``cell`` does not set FLAG."""
    flag = against.split("=", 1)[0]
    parts = cell.split("__")
    hit = [i for i, p in enumerate(parts) if sets(p, flag)]
    if not hit:
        return None
    parts[hit[0]] = against
    return "__".join(parts)


def same_value(a: str, b: str) -> bool:
    """Two spellings of a flag's value are the same value (3 and 3.0; off and off)."""
    try:
        return float(a) == float(b)
    except ValueError:
        return a == b


def paired(st, ref_st, key) -> str:
    """Seed-by-seed ``key`` of a cell minus its reference's, on the seeds both have: the
    differences, their mean ± SD and on how many of them the cell is the higher."""
    ref = {k: s[key] for k, s in ref_st}
    d = [round(s[key] - ref[k], 2) + 0.0 for k, s in st if k in ref]  # + 0.0: no "-0.00"
    if not d:
        return "—"
    out = " / ".join(f"{v:+.2f}" for v in d)
    if len(d) > 1:
        mean, sd = mean_sd(d)
        out += f" ({round(mean, 2) + 0.0:+.2f} ± {sd:.2f})"
    return out + f", higher on {sum(v > 0 for v in d)} of {len(d)}"


PAIRED = (("final", "final"), ("last 3", "last3"), ("run mean", "mean"))  # --against's columns: label, stats key


def table(cells: dict, at, tos, lifted=None, column="success_rate", against: str | None = None,
          mean_of=()) -> str:
    pct = lambda v: f"{v:.2f}"
    steps = lambda v: f"{v:,.0f}"
    head = ["cell", "seeds", "final success", "mean of last 3", "mean over the run"] + ([f"at {at:,}"] if at is not None else []) \
        + [f"env steps to {t:g}" for t in tos] + ["queries used", "last query at", "demos missed",
                                                  "C queried / not (median)"] \
        + ([f"queried goals above z = {lifted:g}"] if lifted is not None else []) \
        + [f"{n}, mean over the run" for n in mean_of] \
        + ([f"{label} − at {against}, per seed" for label, _ in PAIRED] if against else [])
    stats = {cell: cell_stats(runs, at, tos, lifted, column, mean_of) for cell, runs in cells.items()}
    for n in mean_of:
        if all(s["means"].get(n) is None for st in stats.values() for _, s in st):
            raise ValueError(f"no evaluation row of these runs logs {n!r}")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for cell, runs in sorted(cells.items(), key=lambda kv: cell_order(kv[0])):
        st = stats[cell]
        if not st:
            continue
        col = lambda f: [f(s) for _, s in st]
        row = [cell, " ".join(str(k) for k, _ in st), joined(col(lambda s: s["final"]), pct),
               joined(col(lambda s: s["last3"]), pct), joined(col(lambda s: s["mean"]), pct)]
        if at is not None:
            row.append(joined(col(lambda s: s["at"]), pct))
        row += [joined(col(lambda s, i=i: s["to"][i]), steps) for i in range(len(tos))]
        row += [" / ".join(str(s["queries"]) for _, s in st),
                " / ".join("—" if s["last_query"] is None else f"{s['last_query']:,}" for _, s in st),
                str(sum(s["missed"] for _, s in st)), joined(col(lambda s: s["c_ratio"]), pct)]
        if lifted is not None:
            row.append(joined(col(lambda s: s["lifted"]), pct))
        row += [joined(col(lambda s, n=n: s["means"].get(n)), lambda v: f"{v:.3f}") for n in mean_of]
        if against:
            ref = reference(cell, against)
            if ref == cell:
                row += ["(the reference)"] * len(PAIRED)
            else:
                row += [paired(st, stats[ref], key) if stats.get(ref) else "—" for _, key in PAIRED]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.seed_table", description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="+", help="sweep folders (with cells/) or run folders")
    ap.add_argument("--at", type=int, default=None, help="also the success at the first evaluation at or after this many env steps")
    ap.add_argument("--to", type=float, nargs="*", default=[0.8], help="success thresholds for the env-steps-to columns")
    ap.add_argument("--partial", action="store_true", help="include a sweep's unfinished runs")
    ap.add_argument("--lifted", type=float, default=None, metavar="Z",
                    help="also the share of queried goals above height Z (pick and place: 0.435)")
    ap.add_argument("--column", default="success_rate",
                    help="the success to read: success_rate, or success_unseen (a --goal_split run's held-out goals)")
    ap.add_argument("--mean_of", nargs="+", default=[], metavar="NAME",
                    help="also each logged metric's mean over the run's evaluation rows (e.g. q_filter_pass)")
    ap.add_argument("--against", default=None, metavar="FLAG=VALUE",
                    help="also each cell minus the cell that differs only in FLAG=VALUE, seed by seed (e.g. relabel_window=0.5)")
    a = ap.parse_args(argv)
    if a.against is not None and not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=[^_\s]\S*", a.against):
        ap.error(f"--against {a.against!r}: expected FLAG=VALUE as in the cell names, e.g. relabel_window=0.5")
    for p in a.paths:
        if not os.path.isdir(p):
            ap.error(f"{p}: not a folder")
    cells = seed_runs(a.paths, a.partial)
    if not cells:
        ap.error("no run folders (with metrics.jsonl) under " + ", ".join(a.paths))
    if a.against is not None:
        flag, value = a.against.split("=", 1)
        seen = sorted({p for c in cells for p in c.split("__") if sets(p, flag)}, key=cell_order)
        same = [p for p in seen if same_value(p.split("=", 1)[1], value)]
        if not same:
            ap.error(f"--against {a.against}: no cell has it; the cells have " + (", ".join(seen) or f"no {flag}"))
        a.against = same[0]  # as the cell names spell it (lambda2=3 -> lambda2=3.0)
    try:
        print(table(cells, a.at, a.to, a.lifted, a.column, a.against, a.mean_of))
    except ValueError as e:  # a run without the column: its folder and the columns it has
        ap.error(str(e))
    return 0


if __name__ == "__main__":
    sys.exit(main())
