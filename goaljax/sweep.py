"""``python -m goaljax.sweep SPEC.toml``: a grid of training runs, one table and one figure.

A spec (TOML) names the task(s), the algorithm, the seeds, the env-step budget, the base
flags, a grid of flags and the metric to tabulate; every cell of the grid (their
Cartesian product, per task) is one ``goaljax.train`` run with all its seeds in one
program, in ``OUT/cells/<cell>/``. The sweep is resumable: a finished cell is skipped
(without reading its checkpoint), an interrupted one resumes from its checkpoint, and a
cell whose settings the spec changed is an error, not a silent rerun. At the end it writes
``OUT/table.md`` (mean ± SD over seeds, the paper's value beside ours where the spec has
it), ``OUT/results.json`` and ``OUT/curves_<task>.png``.

    name = "table3_lambda2"            # default: the spec file's name
    tasks = ["fetch_reach"]            # or task = "fetch_reach"
    algo = "goal"
    seeds = 3                          # seeds 0..2 (first one: seed = N)
    total_env_steps = 40000
    [flags]                            # every cell's flags (as on the command line)
    confidence = "bayesian"
    [grid]                             # one cell per combination
    lambda2 = [0.001, 0.003, 0.006]
    [metric]                           # column = "success_unseen": the held-out goals (goal_split)
    kind = "final_success"             # | "steps_to" (first eval >= threshold)
    threshold = 0.8                    #   | "convergence" (first eval from which every later
                                       #     one is >= threshold x the final success)
                                       #   | "mean_success" (the mean of every evaluation:
                                       #     the area under the curve over its length)
    [paper]                            # optional: "task: flag=value, ..." -> the paper's number
    "fetch_reach: lambda2=0.003" = 0.97

Instead of a grid, explicit cells (per task), each a table of flags that may set ``algo``
(a comparison of methods, such as the paper's Fig. 3):

    [[cells]]
    algo = "her"
    [[cells]]
    algo = "goal"
    confidence = "quantile"

and ``[metric] also = ["final_success"]`` adds columns of other metrics to the table;
``[metric] figures = ["eval_d_pos"]`` draws further ``metrics.jsonl`` columns, each as
``OUT/curves_<task>_<column>.png`` (a task where every success is zero, such as the hand's,
is better read by its position error).

Grid values of settings that are numbers inside the compiled graph (``config.BATCHABLE``:
λ2, the Q-filter's η, t_qry, the demo noise ρ and σ, the query budget and GoAL's relabel
window, for the algorithms that read them) are batched: the cells of a row that differ
only in those run as ONE program (``goaljax.train --grid``, every value × every seed
vmapped; it compiles once), in ``OUT/cells/<row>__batched=<flags>/``, and its rows are
then split into each cell's folder, as if the cell had run alone (to float rounding: a
vmap of another size changes the last bits). A budget or window in the grid sizes the
shapes for its largest value and masks each member to its own. Settings that change
code or the env (the confidence, the query rule, the algorithm, the task, ...) run as
separate programs. [[cells]] batch the same way: cells that set the same flags to the
same values but for such numbers (the paper's Table 4: each method at ρ = 0.05, 0.1, 0.2)
are one program. ``batch = false`` runs every cell alone.

``split_seeds = true`` runs each seed of a cell as its own program, in
``OUT/cells/<cell>__seed=<k>/`` (the first seed of every cell, then the second, ...), and merges their rows into the cell's folder once all are
done (as if they had run in one program, to float rounding); until then the table shows
the seeds finished so far (``--table_only`` tabulates them without running anything). Each program is then short
enough to finish in one sitting: a long sweep makes progress that outlives its
checkpoints (a checkpoint holds the replay buffer, ~100 MB per seed; metrics are kept).
``--programs N`` trains at most N programs in the process and then stops, so a worker
can be fitted to the time left (the same command later goes on); ``--time_limit S``
starts only the programs that the pace seen (``estimate_minutes``) says end within S
seconds (``--untimed_minutes M`` is the pace assumed while none has been timed);
``--status`` says how many programs are done, running and left, and how long the
trained ones took. ``kill -USR1`` a worker to let it finish the program it runs and
start no other; SIGINT/SIGTERM stop the running program at its next checkpoint and the
sweep with it (between programs: before the next; ``SweepSignals``).
``--only flag=value[,flag=value...]`` (repeatable: any of them) runs only the cells whose
flags have those values (``task=`` names a task), so that the cells one choice still
open does not touch can run first; the table still has every cell.

Several workers can share one sweep: run the same command in two shells on one host
(``flock`` across machines depends on the file system). Each worker takes the programs
in the same order and skips one another worker holds (an ``flock`` claim in
``OUT/.claims/``, dropped by the kernel however its holder ends) or whose folder a
``goaljax.train`` run holds; just before running a program it reads its folder again,
so a program finished meanwhile is not run twice. Each worker writes the table of what
was finished when it ends.

A finished run made outside the sweep can stand in for a cell:

    [reuse]                            # cell key -> run folder (relative to the working directory)
    "fetch_push: algo=her" = "experiments/results/fetch_push_her"

It is reused only if its settings equal the ones the cell's command resolves to (where and
how long it ran, its seeds, checkpointing and stop rules aside; see ``reuse_check``) and
each seed the cell needs was evaluated to the cell's env steps; its rows up to there are
copied into the cell's folder (``reused_from`` in its config and DONE file, the settings
the run is too old to record listed as ``assumed``), and the table names it. With
``split_seeds``, the seeds the run has are reused and the others trained (the table
names the reused seeds); there the folder may hold ``{seed}``, one run folder per seed
(another sweep's split seeds: a seed whose folder a run is still writing waits, one
whose folder does not exist yet is trained):

    "fetch_pick_place: query_budget=20" = "experiments/results/sweeps/paced/cells/...__seed={seed}"

Specs that share their settings can say so once: ``extends = "base/fetch_push_goal.toml"``
(relative to the spec's folder) takes every key of that file but ``name``; the spec's own
keys win, its [flags], [metric], [paper] and [reuse] are merged key by key into the
base's, a [grid] or [[cells]] of its own replaces the base's, and a flag its grid or
cells vary leaves the base's [flags]. A base may extend another (a loop is an error).

Anything else is a one-line error before anything runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import itertools
import json
import math
import os
import signal
import sys
import threading
import time
import tomllib
import typing

from goaljax import interrupt, rundir
from goaljax.cli import SECTIONS, field_kind
from goaljax.config import BATCHABLE, WHOLE, ConfigError

KEYS = {"name", "task", "tasks", "algo", "seeds", "seed", "total_env_steps", "flags", "grid", "cells", "metric",
        "paper", "batch", "split_seeds", "reuse", "extends"}
METRICS = ("final_success", "steps_to", "convergence", "mean_success")
SHARES = ("final_success", "mean_success")  # metrics that are success rates (the others env steps)
COLUMNS = ("success_rate", "success_unseen")  # which evaluation: the training goals', or the held-out half's
RESERVED = {"task", "algo", "num_seeds", "seed", "total_env_steps", "logdir", "resume"}  # the spec sets these
DONE = "sweep_done.json"
CLAIMS = ".claims"  # OUT/.claims/<program>.claim: held by the worker running that program
STOPPED = (128 + 2, 128 + 15)  # goaljax.train's exit codes after SIGINT, SIGTERM


class SpecError(ValueError):
    pass


def is_number(v) -> bool:
    """A grid value a batched program can take: a number, or a string of one (``"0.015"``)."""
    if isinstance(v, bool):
        return False
    try:
        float(v)
        return True
    except (TypeError, ValueError):
        return False


def flag_types() -> dict:
    """flag name -> its value type (int, float, str, bool), as the train CLI parses it."""
    return {f.name: field_kind(cls, f) for _, cls in SECTIONS for f in dataclasses.fields(cls)}


def flag_args(name: str, value, types: dict) -> list[str]:
    """``--name value`` (``--name`` / ``--no-name`` for booleans), type-checked."""
    if name not in types:
        raise SpecError(f"unknown flag {name!r} (python -m goaljax.train --help lists them)")
    if name in RESERVED:
        raise SpecError(f"{name!r} is set by the spec's own keys (task/tasks, algo, seeds, seed, total_env_steps)")
    t = types[name]
    ok = {bool: lambda v: isinstance(v, bool),
          int: lambda v: isinstance(v, int) and not isinstance(v, bool),
          float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
          str: lambda v: isinstance(v, (str, int, float)) and not isinstance(v, bool)}[t]
    if not ok(value):
        raise SpecError(f"{name} = {value!r}: expected {t.__name__}")
    if t is bool:
        return [f"--{name}" if value else f"--no-{name}"]
    return [f"--{name}", str(value)]


@dataclasses.dataclass(frozen=True)
class Cell:
    task: str
    values: tuple  # ((flag, value), ...) in the grid's order

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.values) or "base"

    @property
    def key(self) -> str:
        """The paper table's key: ``task: flag=value, ...``."""
        return f"{self.task}: {self.label}"

    @property
    def folder(self) -> str:
        safe = lambda s: "".join(c if c.isalnum() or c in "._=-" else "_" for c in str(s))
        return "__".join([self.task] + [f"{k}={safe(v)}" for k, v in self.values])


@dataclasses.dataclass(frozen=True)
class Spec:
    name: str
    tasks: tuple
    algo: typing.Optional[str]
    seeds: int
    seed: int
    total_env_steps: int
    flags: dict
    grid: dict
    metric: str
    threshold: float
    paper: dict
    column: str = "success_rate"
    explicit: tuple = ()  # [[cells]]: ((flag, value), ...) per cell, instead of the grid
    also: tuple = ()  # further metric kinds tabulated beside ``metric``
    figures: tuple = ()  # further metrics.jsonl columns drawn, one curves file each
    batch: bool = True  # run the cells of a row that differ only in BATCHABLE flags as one program
    split_seeds: bool = False  # run each seed of a cell as its own program (then merged into the cell)
    reuse: dict = dataclasses.field(default_factory=dict)  # cell key -> a finished run folder standing in for it

    def batched_flags(self) -> list[str]:
        """The flags of config.BATCHABLE that the spec's cells (a grid's or [[cells]]') set to
        more than one number: those one program may run side by side (none when ``batch`` is
        off or seeds are split). Which of them a cell batches depends on its algorithm
        (``batched_values``)."""
        if not self.batch or self.split_seeds:
            return []
        nums: dict = {}
        for c in self.cells():
            for k, v in c.values:
                if k in BATCHABLE and is_number(v):
                    nums.setdefault(k, set()).add(float(v))
        return [k for k, vs in nums.items() if len(vs) > 1]

    def batched_values(self, cell: Cell) -> dict:
        """The cell's values a batched program takes side by side (as floats, the way its
        metrics rows name them); a value such as ``off``, or a flag its algorithm does not
        read in the graph, is not one of them."""
        bf = self.batched_flags()
        algo = dict(cell.values).get("algo", self.algo) or "goal"
        return {k: float(v) for k, v in cell.values if k in bf and is_number(v) and algo in BATCHABLE[k]}

    def common(self, cell: Cell) -> Cell:
        """The cell without its batched values: what the cells of its program share."""
        b = self.batched_values(cell)
        return Cell(cell.task, tuple((k, v) for k, v in cell.values if k not in b))

    def groups(self) -> list[tuple[str, list[Cell]]]:
        """(folder, cells) per program: a row's cells that differ only in batched values (the
        same flags batched in each) share one."""
        rows: dict = {}
        for c in self.cells():
            rows.setdefault((self.common(c), tuple(self.batched_values(c))), []).append(c)
        out = []
        for (common, names), cells in rows.items():
            if len(cells) == 1 or not names:
                out.extend((c.folder, [c]) for c in cells)
            else:
                out.append((common.folder + "__batched=" + "+".join(names), cells))
        return out

    def group_argv(self, cells: list[Cell], logdir: str) -> list[str]:
        """One program for ``cells``: their common flags, and --grid with their batched values."""
        if len(cells) == 1:
            return self.argv(cells[0], logdir)
        members = [self.batched_values(c) for c in cells]
        grid = ";".join(f"{k}={','.join(str(v) for v in dict.fromkeys(m[k] for m in members))}" for k in members[0])
        return self.argv(self.common(cells[0]), logdir) + ["--grid", grid]

    def cells(self) -> list[Cell]:
        if self.explicit:
            return [Cell(t, c) for t in self.tasks for c in self.explicit]
        names = list(self.grid)
        combos = itertools.product(*(self.grid[k] for k in names)) if names else [()]
        return [Cell(t, tuple(zip(names, c))) for t in self.tasks for c in combos]

    def argv(self, cell: Cell, logdir: str, seed: typing.Optional[int] = None) -> list[str]:
        """The cell's ``goaljax.train`` command; ``seed``: of that seed alone (split_seeds)."""
        types = flag_types()
        values = dict(cell.values)
        algo = values.pop("algo", self.algo)
        n, first = (self.seeds, self.seed) if seed is None else (1, seed)
        a = ["--task", cell.task, "--num_seeds", str(n), "--seed", str(first),
             "--total_env_steps", str(self.total_env_steps), "--logdir", logdir]
        if algo:
            a += ["--algo", algo]
        for k, v in {**self.flags, **values}.items():
            a += flag_args(k, v, types)
        return a


MERGED = ("flags", "metric", "paper", "reuse")  # tables a spec merges key by key into its base's


def read_toml(path: str) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise SpecError(f"{path}: no such file")
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML ({e})")


def resolve_extends(path: str, raw: dict, chain: tuple = ()) -> dict:
    """The spec ``raw`` (read from ``path``) with its ``extends`` base (a TOML file, relative to
    the spec's folder; bases may extend bases) folded in: the spec's own keys win; [flags],
    [metric], [paper] and [reuse] merge key by key; a [grid] or [[cells]] of its own replaces
    the base's, and a base flag that the spec's grid or cells vary is dropped from [flags];
    ``name`` is never inherited (it defaults to the spec file's name)."""
    base_name = raw.pop("extends", None)
    if base_name is None:
        return raw
    if not isinstance(base_name, str) or not base_name:
        raise SpecError(f"extends must be a spec file (a string), got {base_name!r}")
    base_path = os.path.normpath(os.path.join(os.path.dirname(path), base_name))
    chain = chain + (os.path.normpath(path),)
    if base_path in chain:
        raise SpecError("extends loops: " + " -> ".join(os.path.basename(p) for p in chain + (base_path,)))
    base = resolve_extends(base_path, read_toml(base_path), chain)
    base.pop("name", None)
    if "grid" in raw or "cells" in raw:
        base.pop("grid", None)
        base.pop("cells", None)
    varied = set(raw.get("grid", {})) | {k for c in raw.get("cells", []) if isinstance(c, dict) for k in c}
    merged = {**base, **raw}
    for k in MERGED:
        if isinstance(base.get(k), dict) and isinstance(raw.get(k, {}), dict):
            merged[k] = {**base[k], **raw.get(k, {})}
    if isinstance(merged.get("flags"), dict):
        merged["flags"] = {k: v for k, v in merged["flags"].items() if k not in varied or k in raw.get("flags", {})}
    if ("task" in raw or "tasks" in raw) and ("task" in base or "tasks" in base):  # the spec's own task(s) win
        for k in ("task", "tasks"):
            if k not in raw:
                merged.pop(k, None)
    return merged


def load_spec(path: str) -> Spec:
    raw = resolve_extends(path, read_toml(path))
    unknown = sorted(set(raw) - KEYS)
    if unknown:
        raise SpecError(f"unknown key {unknown[0]!r} (valid: {', '.join(sorted(KEYS))})")
    if ("task" in raw) == ("tasks" in raw):
        raise SpecError("give task = \"...\" or tasks = [...], one of them")
    tasks = [raw["task"]] if "task" in raw else raw["tasks"]
    if not isinstance(tasks, list) or not tasks or not all(isinstance(t, str) for t in tasks):
        raise SpecError(f"tasks must be a non-empty list of task names, got {tasks!r}")
    for k in ("seeds", "total_env_steps"):
        if not isinstance(raw.get(k), int) or isinstance(raw.get(k), bool) or raw[k] < 1:
            raise SpecError(f"{k} must be a positive integer, got {raw.get(k)!r}")
    grid = raw.get("grid", {})
    types = flag_types()
    for k, vs in grid.items():
        if not isinstance(vs, list) or not vs:
            raise SpecError(f"grid.{k} must be a non-empty list of values, got {vs!r}")
        for v in vs:
            flag_args(k, v, types)
    explicit = raw.get("cells", [])
    if explicit and grid:
        raise SpecError("give [grid] or [[cells]], not both")
    if not isinstance(explicit, list) or not all(isinstance(c, dict) and c for c in explicit):
        raise SpecError("cells must be a list of tables of flags ([[cells]] with at least one flag each)")
    for c in explicit:
        for k, v in c.items():
            if k == "algo":
                if not isinstance(v, str):
                    raise SpecError(f"algo = {v!r}: expected str")
            else:
                flag_args(k, v, types)
    flags = raw.get("flags", {})
    for k, v in flags.items():
        flag_args(k, v, types)
        if k in grid or any(k in c for c in explicit):
            raise SpecError(f"{k!r} is both in [flags] and in [grid] or [[cells]]")
    metric = raw.get("metric", {})
    kind = metric.get("kind", "final_success")
    if kind not in METRICS:
        raise SpecError(f"metric.kind {kind!r}: valid are {', '.join(METRICS)}")
    also = metric.get("also", [])
    if not isinstance(also, list) or any(k not in METRICS for k in also):
        raise SpecError(f"metric.also must be a list of metric kinds ({', '.join(METRICS)}), got {also!r}")
    figures = metric.get("figures", [])
    if (not isinstance(figures, list)
            or not all(isinstance(f, str) and f and all(ch.isalnum() or ch == "_" for ch in f) for f in figures)):
        raise SpecError(f"metric.figures must be a list of metrics.jsonl column names (e.g. [\"eval_d_pos\"]), "
                        f"got {figures!r}")
    column = metric.get("column", "success_rate")
    if column not in COLUMNS:
        raise SpecError(f"metric.column {column!r}: valid are {', '.join(COLUMNS)}")
    if column == "success_unseen" and (flags.get("goal_split") != "x" or "goal_split" in grid
                                       or any("goal_split" in c for c in explicit)):
        raise SpecError("metric.column success_unseen needs goal_split = \"x\" in [flags]")
    thr = metric.get("threshold", 0.8 if kind == "steps_to" else 0.95)
    if not isinstance(thr, (int, float)) or not 0 < thr <= 1:
        raise SpecError(f"metric.threshold must be in (0, 1], got {thr!r}")
    spec = Spec(name=raw.get("name", os.path.splitext(os.path.basename(path))[0]), tasks=tuple(tasks),
                algo=raw.get("algo"), seeds=raw["seeds"], seed=raw.get("seed", 0),
                total_env_steps=raw["total_env_steps"], flags=flags, grid=grid, metric=kind, threshold=float(thr),
                paper=raw.get("paper", {}), column=column,
                explicit=tuple(tuple(c.items()) for c in explicit), also=tuple(also), figures=tuple(figures),
                batch=raw.get("batch", True),
                split_seeds=raw.get("split_seeds", False), reuse=raw.get("reuse", {}))
    if not isinstance(spec.reuse, dict):
        raise SpecError(f"reuse must be a table of cell -> run folder, got {spec.reuse!r}")
    for k in ("batch", "split_seeds"):
        if not isinstance(getattr(spec, k), bool):
            raise SpecError(f"{k} must be true or false, got {getattr(spec, k)!r}")
    keys = [c.key for c in spec.cells()]
    if len(set(keys)) < len(keys):
        raise SpecError(f"two cells are the same: {next(k for k in keys if keys.count(k) > 1)}")
    for k in spec.paper:
        if k not in keys:
            raise SpecError(f"paper key {k!r} names no cell (cells: {'; '.join(sorted(keys))})")
    for k, v in spec.reuse.items():
        if k not in keys:
            raise SpecError(f"reuse key {k!r} names no cell (cells: {'; '.join(sorted(keys))})")
        if not isinstance(v, str) or not v:
            raise SpecError(f"reuse.{k!r} must be a run folder (a string), got {v!r}")
        if "{" in v or "}" in v:
            try:
                one = v.format(seed=0)
            except (KeyError, IndexError, ValueError):
                raise SpecError(f"reuse.{k!r}: {v!r} may hold {{seed}} and no other braces")
            if one != v and not spec.split_seeds:
                raise SpecError(f"reuse.{k!r}: a folder per {{seed}} needs split_seeds = true")
    for _, cells in spec.groups():
        if len(cells) > 1 and any(c.key in spec.reuse for c in cells):
            raise SpecError(f"reuse: {next(c.key for c in cells if c.key in spec.reuse)} runs batched with other "
                            "cells; set batch = false to reuse a run for it")
    return spec


# ----- metrics --------------------------------------------------------------------------
def seed_value(rows, kind: str, thr: float):
    """One seed's number from its [(env_steps, success)] (sorted): see the module doc."""
    if not rows:
        return None
    if kind == "final_success":
        return rows[-1][1]
    if kind == "mean_success":  # the evaluations are evenly spaced: the normalized area under the curve
        return sum(y for _, y in rows) / len(rows)
    from goaljax.plot import first_reach, reached

    if kind == "steps_to":
        return first_reach(rows, thr)
    final = sum(y for _, y in rows[-3:]) / len(rows[-3:])  # convergence: the last 3 evaluations' mean
    later_min = [min(y for _, y in rows[i:]) for i in range(len(rows))]
    return next((rows[i][0] for i in range(len(rows)) if reached(later_min[i], thr * final)), None)


def cell_result(d: str, kind: str, thr: float, column: str = "success_rate") -> dict:
    from goaljax import plot

    per_seed = {s: [(st, y) for st, y, _ in rows] for s, rows in plot.load_records(d, column).items()}
    vals = {s: seed_value(r, kind, thr) for s, r in per_seed.items()}
    return with_stats(vals, max((r[-1][0] for r in per_seed.values() if r), default=0))


def mean_sd(vals) -> tuple:
    """Mean and population SD of a non-empty list (the tables' ± SD over seeds)."""
    mean = sum(vals) / len(vals)
    return mean, math.sqrt(sum((v - mean) ** 2 for v in vals) / len(vals))


def with_stats(vals: dict, env_steps: int) -> dict:
    """{seed: value or None} -> the result: mean ± SD over the seeds that reached a value."""
    got = [v for v in vals.values() if v is not None]
    mean, sd = mean_sd(got) if got else (None, None)
    return {"per_seed": vals, "mean": mean, "sd": sd, "n": len(got), "seeds": len(vals), "env_steps": env_steps}


def merge_results(parts: list) -> dict:
    """One cell's result from the results of its seeds' runs (split_seeds, not all done)."""
    return with_stats({s: v for r in parts for s, v in r["per_seed"].items()},
                      max((r["env_steps"] for r in parts), default=0))


def finished_result(spec, out: str, c) -> typing.Optional[dict]:
    """The cell's result over its finished seeds: all of them once the cell is done; with
    split_seeds, before that, the seeds finished so far (``partial``: how many of how
    many); None when nothing of it is finished."""
    def of(dirs):
        r = merge_results([cell_result(d, spec.metric, spec.threshold, spec.column) for d in dirs])
        r["also"] = {k: merge_results([cell_result(d, k, spec.threshold, spec.column) for d in dirs])
                     for k in spec.also}
        if c.key in spec.reuse:
            r["reused_from"] = spec.reuse[c.key]
            r["reused_seeds"] = reused_seeds(spec, c)
        return r

    if cell_done(out, spec, c):
        return of([cell_dir(out, c)])
    if not spec.split_seeds:
        return None
    seeds = range(spec.seed, spec.seed + spec.seeds)
    dirs = [seed_dir(out, c, k) for k in seeds if seed_done(spec, c, seed_dir(out, c, k), k)]
    if not dirs:
        return None
    r = of(dirs)
    r["partial"] = [len(dirs), spec.seeds]
    return r


def fmt(v, kind: str) -> str:
    if v is None:
        return "—"
    return f"{v:.2f}" if kind in SHARES else f"{v:,.0f}"


def metric_name(kind: str, thr: float) -> str:
    return {"final_success": "final success", "steps_to": f"env steps to {thr:g}",
            "convergence": f"convergence point (env steps; ≥ {thr:g} × final from there on)",
            "mean_success": "mean success over the run"}[kind]


def summary(r: dict, kind: str) -> str:
    """``mean ± SD`` of one cell's metric, saying how many seeds reached it when not all did."""
    m = "—" if r["mean"] is None else f"{fmt(r['mean'], kind)} ± {fmt(r['sd'], kind)}"
    return m + (f" ({r['n']}/{r['seeds']} seeds reached it)" if r["n"] < r["seeds"] else "")


def table(spec: Spec, results: dict) -> str:
    what = metric_name(spec.metric, spec.threshold)
    also = [metric_name(k, spec.threshold) for k in spec.also]
    algo = spec.algo or ("per cell" if any(k == "algo" for c in spec.explicit for k, _ in c) else "goal")
    lines = [f"# {spec.name}", "",
             f"{algo}, {spec.seeds} seeds (from {spec.seed}), {spec.total_env_steps:,} env steps per "
             f"seed; {what}{' on the held-out goals (success_unseen)' if spec.column == 'success_unseen' else ''}, "
             "mean ± SD over seeds (`python -m goaljax.sweep`).", "",
             "| " + " | ".join(["task", "cell", what, "per seed"] + also + ["paper"]) + " |",
             "|" + "---|" * (5 + len(also))]
    for c in spec.cells():
        r = results.get(c.key)
        paper = spec.paper.get(c.key, "")
        if r is None:
            lines.append(f"| {c.task} | {c.label} | not run | |" + " |" * len(also) + f" {paper} |")
            continue
        per = " / ".join(fmt(v, spec.metric) for v in r["per_seed"].values())
        if "partial" in r:
            per += f" ({r['partial'][0]} of {r['partial'][1]} seeds so far: {', '.join(map(str, r['per_seed']))})"
        extra = "".join(f" {summary(r['also'][k], k)} |" for k in spec.also)
        lines.append(f"| {c.task} | {c.label} | {summary(r, spec.metric)} | {per} |{extra} {paper} |")
    reused = [(c, results[c.key]["reused_from"]) for c in spec.cells() if "reused_from" in results.get(c.key, {})]
    if reused:
        lines += ["", "Reused finished runs (their settings checked equal to the cell's; their rows up to the "
                  "cell's env steps): " + "; ".join(f"{c.label}{seeds_of(spec, c, results[c.key])} from `{run}`"
                                          for c, run in reused) + "."]
    return "\n".join(lines) + "\n"


def seeds_of(spec: Spec, c: Cell, r: dict) -> str:
    """`` (seeds 0, 1)`` where a cell's reused run gave only some of its seeds; else ``""``."""
    k = r.get("reused_seeds")
    return "" if k is None or len(k) == spec.seeds else f" (seed{'s' if len(k) > 1 else ''} {', '.join(map(str, k))})"


# ----- running ----------------------------------------------------------------------------
@dataclasses.dataclass
class Step:
    """One program of the sweep: its cells (several when batched), run dir, argv and action
    (run | resume | restart | reuse | wait | done)."""

    cells: list
    d: str
    argv: list
    action: str
    seed: typing.Optional[int] = None  # split_seeds: the one seed this program runs
    reuse: typing.Optional[dict] = None  # action "reuse": what reuse_check found

    @property
    def key(self) -> str:
        return self.cells[0].key if len(self.cells) == 1 else "; ".join(c.key for c in self.cells)


def cell_dir(out: str, c: Cell) -> str:
    return os.path.join(out, "cells", c.folder)


def done_as_specified(path: str, spec: Spec, c: Cell, argv: list, seed=None) -> bool:
    """``path`` (a DONE file) records the run the spec reuses for ``c``'s program (``seed``:
    split_seeds' one seed; or none) and either ``argv`` or another command that ran every
    setting ``argv`` resolves to (``settings_differ``): a spec that comes to name a value
    its finished cells ran with, as when a default they ran under has since changed, keeps
    them done; any other change of the command runs the program again. A DONE that records
    ``argv`` itself but whose run's settings are not what ``argv`` resolves to today (a
    default changed since) is a SpecError naming them, so a rerun never passes it off as
    today's."""
    if not os.path.isfile(path):
        return False
    done = rundir.read_json(path)
    if done.get("reused_from") != reused_for(spec, c, seed):
        return False
    d = os.path.dirname(path)
    diffs = settings_differ(d, argv)
    if done.get("argv") != argv:
        return diffs == []
    if diffs:
        more = f" (and {len(diffs) - 3} more)" if len(diffs) > 3 else ""
        raise SpecError(f"{d}: finished under settings its command no longer resolves to ({'; '.join(diffs[:3])}{more}); "
                        f"name them in the spec to keep it, or move the folder away to run it again")
    return True


def settings_differ(d: str, argv: list) -> typing.Optional[list]:
    """The settings of the finished run in ``d`` (its config.json read as
    ``Config.from_dict`` reads it: a setting older than the run, as such runs ran it) that
    differ from what ``argv`` resolves to today, up to those that do not change what a run
    computes (``reuse_ignored``; for DDPG and DDPG+HER the demo and imitator sections,
    which they do not read), as "name = value there, value now"; None if either does not
    read."""
    from goaljax import train
    from goaljax.config import Config, validate

    try:
        old = validate(Config.from_dict(rundir.read_config(d))).to_dict()
        new = train.resolve(argv).to_dict()
    except (ConfigError, OSError, ValueError, TypeError, KeyError, SystemExit):
        return None
    return [f"{k} = {old.get(sec, {}).get(k)!r} there, {v!r} now"
            for sec, k, v in compared_settings(new, reuse_ignored()) if old.get(sec, {}).get(k) != v]


def compared_settings(new: dict, ignored: dict):
    """(section, name, value) of each setting of the resolved config ``new`` (``to_dict``)
    that two runs must share to compute the same: all but ``ignored``'s and those ``new``
    does not read: for DDPG and DDPG+HER the demo and imitator sections; ``query_spread``
    (derived from the run's length) but under the paced rule; ``q_filter_form`` where the
    Q-filter's margin is 0 or off and no grid varies it (the two forms differ only in the
    sign of eta|Q|: DDPG+Demo's and goalGAIL's default eta 0 keeps the same rows)."""
    from goaljax.algos import needs_demonstrator
    from goaljax.config import number_or_off, parse_grid

    skip = () if needs_demonstrator(new["run"]["algo"]) else ("goal", "baselines")
    unread = set()
    g = new.get("goal", {})
    if g.get("query_rule") != "paced":
        unread.add(("goal", "query_spread"))
    gridded = {name for name, _ in parse_grid(new["run"].get("grid"))}
    if not number_or_off(g.get("q_filter_eta"), "q_filter_eta") and "q_filter_eta" not in gridded:
        unread.add(("goal", "q_filter_form"))
    for sec, fields in new.items():
        if sec not in skip:
            for k, v in fields.items():
                if k not in ignored.get(sec, ()) and (sec, k) not in unread:
                    yield sec, k, v


@functools.lru_cache(maxsize=None)
def run_seeds(run: str) -> frozenset:
    """The seeds a run folder has evaluations of (SpecError if it is not a run folder)."""
    if not (os.path.isfile(os.path.join(run, "config.json")) and os.path.isfile(os.path.join(run, "metrics.jsonl"))):
        raise SpecError(f"reuse {run!r}: not a goaljax run folder (needs config.json and metrics.jsonl)")
    return frozenset(json.loads(ln)["seed"] for ln in rundir.read_lines(os.path.join(run, "metrics.jsonl")))


def reused_for(spec: Spec, c: Cell, seed=None):
    """The run that ``c``'s program (``seed``: split_seeds' one seed; None: the whole
    cell, as the spec names it) takes its rows from, or None. With split_seeds a seed the
    run lacks is trained, as is one whose ``{seed}`` folder does not exist (yet)."""
    run = spec.reuse.get(c.key)
    if run is None or seed is None or not spec.split_seeds:
        return run
    one = run.format(seed=seed)
    if one != run:
        if not os.path.isdir(one):
            return None
        if being_written(spec, c, one):  # its program waits (plan_one)
            return one
    return one if seed in run_seeds(one) else None


def being_written(spec: Spec, c: Cell, run: str) -> bool:
    """Whether ``run``, a ``{seed}`` folder of ``c``'s reuse path, is held by a goaljax.train run."""
    return run != spec.reuse[c.key] and rundir.lock_holder(run) is not None


def reused_seeds(spec: Spec, c: Cell) -> list:
    """The cell's seeds whose rows come from its reused run."""
    seeds = range(spec.seed, spec.seed + spec.seeds)
    got = {k: reused_for(spec, c, k if spec.split_seeds else None) for k in seeds}
    return [k for k, run in got.items() if run and not being_written(spec, c, run)]


def cell_done(out: str, spec: Spec, c: Cell) -> bool:
    return done_as_specified(os.path.join(cell_dir(out, c), DONE), spec, c, spec.argv(c, cell_dir(out, c)))


def seed_dir(out: str, c: Cell, seed: int) -> str:
    """split_seeds: the run of one seed of cell ``c`` (merged into the cell's folder once all are done)."""
    return os.path.join(out, "cells", f"{c.folder}__seed={seed}")


def seed_done(spec: Spec, c: Cell, d: str, seed: int) -> bool:
    return done_as_specified(os.path.join(d, DONE), spec, c, spec.argv(c, d, seed), seed)


def programs(spec: Spec, out: str):
    """(folder, cells, argv, seed, done) of every program: one per group of cells, or with
    split_seeds one per cell and seed."""
    if not spec.split_seeds:
        for folder, cells in spec.groups():
            d = os.path.join(out, "cells", folder)
            argv, done = program_state(spec, out, d, cells, None)
            yield d, cells, argv, None, done
        return
    merged = [cell_done(out, spec, c) for c in spec.cells()]  # each cell's seeds merged: all done
    for s in range(spec.seed, spec.seed + spec.seeds):  # seed by seed: every cell has a seed early
        for c, whole in zip(spec.cells(), merged):
            d = seed_dir(out, c, s)
            argv, done = program_state(spec, out, d, [c], s, whole)
            yield d, [c], argv, s, done


def program_state(spec: Spec, out: str, d: str, cells: list, seed, merged: typing.Optional[bool] = None) -> tuple:
    """(argv, done) of the program in folder ``d`` (``seed``: split_seeds' one seed), read
    from disk now (``merged``: whether its cell's seeds are merged as done, if already read)."""
    if seed is None:
        return spec.group_argv(cells, d), all(cell_done(out, spec, c) for c in cells)
    c = cells[0]
    whole = cell_done(out, spec, c) if merged is None else merged
    return spec.argv(c, d, seed), whole or seed_done(spec, c, d, seed)


def merge_seeds(spec: Spec, out: str, c: Cell) -> None:
    """split_seeds: once every seed of ``c`` is done, their rows into the cell's folder, as
    if its seeds had run in one program (its config: the first seed's, num_seeds and seed
    the spec's; ``seed_runs`` naming the folders)."""
    runs = [seed_dir(out, c, s) for s in range(spec.seed, spec.seed + spec.seeds)]
    d = cell_dir(out, c)
    os.makedirs(d, exist_ok=True)
    for name in ("metrics.jsonl", "queries.jsonl"):
        rows = [json.loads(ln) for r in runs for ln in rundir.read_lines(os.path.join(r, name))]
        rundir.write_jsonl(os.path.join(d, name), sorted(rows, key=lambda x: (x.get("chunk", 0), x["seed"])))
    cfg = rundir.read_json(os.path.join(runs[0], "config.json"))
    cfg["run"].update(num_seeds=spec.seeds, seed=spec.seed, logdir=d)
    cfg["seed_runs"] = runs
    rundir.write_json(os.path.join(d, "config.json"), cfg)
    done = {"argv": spec.argv(c, d), "seed_runs": runs}
    if c.key in spec.reuse:
        done["reused_from"] = spec.reuse[c.key]
        done["reused_seeds"] = reused_seeds(spec, c)
    rundir.write_json(os.path.join(d, DONE), done)


def plan(spec: Spec, out: str) -> list[Step]:
    """Every program of ``spec`` with what to do, every argv checked as ``goaljax.train``
    would check it (one line, nothing compiled)."""
    return [plan_one(spec, d, cells, argv, seed, done) for d, cells, argv, seed, done in programs(spec, out)]


def plan_one(spec: Spec, d: str, cells: list, argv: list, seed, done: bool) -> Step:
    """What to do for one program, from what its folder holds now."""
    from goaljax import train

    if done:
        return Step(cells, d, argv, "done", seed)
    run = reused_for(spec, cells[0], seed) if len(cells) == 1 else None
    if run:
        if being_written(spec, cells[0], run):
            return Step(cells, d, argv, "wait", seed)
        seeds = [seed] if seed is not None else list(range(spec.seed, spec.seed + spec.seeds))
        return Step(cells, d, argv, "reuse", seed, reuse_check(spec, cells[0], argv, seeds, run))
    if rundir.latest_checkpoint(d) is not None and os.path.isfile(os.path.join(d, "config.json")):
        action = "resume"
    else:  # nothing resumable there: a program cut short before its first checkpoint starts over
        action = "restart" if os.path.isdir(d) and os.listdir(d) else "run"
    check = (["--resume", d] + [a for a in argv if a != "--logdir" and a != d]) if action == "resume" else argv
    try:
        train.resolve(check)
    except ConfigError as e:
        raise SpecError(f"cell {cells[0].key}: {e}")
    except SystemExit:
        raise SpecError(f"cell {cells[0].key}: python -m goaljax.train rejected {' '.join(argv)}")
    return Step(cells, d, check, action, seed)


def replan(spec: Spec, out: str, s: Step) -> Step:
    """``s`` planned again from disk: another worker may have finished or started it since."""
    argv, done = program_state(spec, out, s.d, s.cells, s.seed)
    return plan_one(spec, s.d, s.cells, argv, s.seed, done)


def claim_path(out: str, d: str) -> str:
    """The claim file of the program in folder ``d`` (beside the cells, not inside them)."""
    return os.path.join(out, CLAIMS, os.path.basename(d) + ".claim")


def split_batched(spec: Spec, out: str, step: Step) -> None:
    """A batched program's rows into each cell's folder, as if the cell had run alone: its
    metrics (seed = the row's grid_seed), its queries, its config (the cell's values, no
    --grid, ``batched_in`` naming the program's folder)."""
    rows = [json.loads(ln) for ln in rundir.read_lines(os.path.join(step.d, "metrics.jsonl"))]
    queries = [json.loads(ln) for ln in rundir.read_lines(os.path.join(step.d, "queries.jsonl"))]
    cfg = rundir.read_json(os.path.join(step.d, "config.json"))
    for c in step.cells:
        want = spec.batched_values(c)
        d = cell_dir(out, c)
        os.makedirs(d, exist_ok=True)
        mine = [r for r in rows if r.get("grid") == want]
        label = {r["seed"]: r["grid_seed"] for r in mine}
        plain = lambda r: {**{k: v for k, v in r.items() if k not in ("grid", "grid_seed")}, "seed": label[r["seed"]]}
        rundir.write_jsonl(os.path.join(d, "metrics.jsonl"), [plain(r) for r in mine])
        rundir.write_jsonl(os.path.join(d, "queries.jsonl"), [plain(q) for q in queries if q["seed"] in label])
        one = json.loads(json.dumps(cfg))
        one["run"].update(grid=None, logdir=d)
        one["goal"].update({k: (str(v) if k == "q_filter_eta" else int(v) if k in WHOLE else v) for k, v in want.items()})
        one["batched_in"] = step.d
        rundir.write_json(os.path.join(d, "config.json"), one)
        rundir.write_json(os.path.join(d, DONE), {"argv": spec.argv(c, d), "batched_in": step.d})


# ----- reusing finished runs -------------------------------------------------------------
def reuse_ignored() -> dict:
    """Per config section, the settings that do not change what a run computes up to an
    evaluation: where and how long it ran, its seeds (each seed's stream is its own),
    checkpointing and stop rules, threads."""
    from goaljax import train

    return {"run": {"logdir", "seed", "num_seeds", "checkpoint_every", *train.RESUMABLE, *train.PER_SITTING},
            "env": {"num_threads"}}


def reuse_check(spec: Spec, c: Cell, argv: list, seeds: list, run: str) -> dict:
    """Whether the finished run ``run`` (``spec.reuse[c.key]``) can stand in for cell ``c``'s
    ``seeds``: every setting of its config.json must equal the one ``argv`` resolves to
    (a setting it does not record, being older than it, is taken as what such runs ran
    with, ``Config.from_dict``'s legacy value or today's default, and listed as assumed;
    for DDPG and DDPG+HER the demo and imitator sections are not compared, as they read
    none of them), and each seed's evaluations must reach the cell's env steps (rounded
    up to whole chunks, as goaljax.train rounds). Settings the cell does not read are not
    compared (``compared_settings``).
    SpecError naming the first differences otherwise; else {"run", "rows_to", "assumed",
    "run_commit"}."""
    from goaljax import train
    from goaljax.config import Config, validate
    from goaljax.envs import resolve_physics, task as task_of

    where = f"reuse {run!r} for {c.key}"
    if not (os.path.isfile(os.path.join(run, "config.json")) and os.path.isfile(os.path.join(run, "metrics.jsonl"))):
        raise SpecError(f"{where}: not a goaljax run folder (needs config.json and metrics.jsonl)")
    try:
        saved = rundir.read_config(run)
        old = validate(Config.from_dict(saved)).to_dict()
    except (ConfigError, ValueError, TypeError, KeyError) as e:
        raise SpecError(f"{where}: its config.json does not read as a goaljax config ({type(e).__name__}: {e})")
    try:
        new = train.resolve(argv).to_dict()
    except ConfigError as e:
        raise SpecError(f"cell {c.key}: {e}")
    diffs, assumed = [], []
    for sec, k, v in compared_settings(new, reuse_ignored()):
        recorded = k in saved.get(sec, {})
        if not recorded:
            assumed.append(f"{sec}.{k}")
        if old[sec][k] != v:  # an unrecorded one compared as what such runs ran with
            diffs.append(f"{k} = {old[sec][k]!r} {'there' if recorded else '(not recorded there: assumed)'}"
                         f", {v!r} in the cell")
    res = saved.get("resolved", {})
    if task_of(c.task).physical and res.get("physics") is not None:
        backend = resolve_physics(new["env"]["physics"])
        model = new["env"]["model"] or ("reference" if backend == "native" else "pruned")
        for k, v in (("physics", backend), ("model", model)):
            if res.get(k) != v:
                diffs.append(f"resolved {k} = {res.get(k)!r} there, {v!r} here")
    if diffs:
        more = f" (and {len(diffs) - 3} more)" if len(diffs) > 3 else ""
        raise SpecError(f"{where}: settings differ: {'; '.join(diffs[:3])}{more}")
    rows = [json.loads(ln) for ln in rundir.read_lines(os.path.join(run, "metrics.jsonl"))]
    if any("grid" in r for r in rows):
        raise SpecError(f"{where}: a --grid program; reuse the cell folders a sweep split it into")
    if not rows:
        raise SpecError(f"{where}: no evaluations in its metrics.jsonl")
    chunk = min(r["env_steps"] for r in rows)  # the first evaluation: one chunk of env steps
    rows_to = -(-spec.total_env_steps // chunk) * chunk
    reached = {}
    for r in rows:
        reached[r["seed"]] = max(reached.get(r["seed"], 0), r["env_steps"])
    for k in seeds:
        if k not in reached:
            raise SpecError(f"{where}: no seed {k} there (seeds {', '.join(map(str, sorted(reached)))})")
        if reached[k] < rows_to:
            raise SpecError(f"{where}: seed {k} was evaluated to {reached[k]:,} env steps, the cell runs "
                            f"{rows_to:,}")
    return {"run": run, "rows_to": rows_to, "assumed": assumed, "run_commit": res.get("goaljax_commit")}


def reuse_copy(spec: Spec, step: Step) -> int:
    """The reused run's rows of the step's seeds, up to the cell's env steps, into the
    step's folder, with its config (``reused_from`` naming the run) and the DONE file."""
    info = step.reuse
    run, to = info["run"], info["rows_to"]
    seeds = [step.seed] if step.seed is not None else list(range(spec.seed, spec.seed + spec.seeds))
    os.makedirs(step.d, exist_ok=True)
    for name in ("metrics.jsonl", "queries.jsonl"):
        rows = [json.loads(ln) for ln in rundir.read_lines(os.path.join(run, name))]
        rundir.write_jsonl(os.path.join(step.d, name), [r for r in rows if r["seed"] in seeds and r["env_steps"] <= to])
    cfg = rundir.read_config(run)
    cfg["run"].update(logdir=step.d, total_env_steps=spec.total_env_steps, num_seeds=len(seeds), seed=seeds[0])
    cfg["reused_from"] = run
    rundir.write_json(os.path.join(step.d, "config.json"), cfg)
    rundir.write_json(os.path.join(step.d, DONE), {"argv": step.argv, "reused_from": run, "rows_to": to,
                                                    "assumed": info["assumed"], "run_commit": info["run_commit"]})
    print(f"reused {run} (rows to {to:,} env steps" + (f"; {len(info['assumed'])} settings it does not record "
          "taken as what such runs ran with" if info["assumed"] else "") + ")", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m goaljax.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("spec", help="the sweep's TOML file")
    p.add_argument("--out", default=None, help="the sweep's folder (default sweeps/<name>)")
    p.add_argument("--dry_run", action="store_true", help="check the spec and list what would run")
    p.add_argument("--table_only", action="store_true", help="run nothing: tabulate the cells finished so far")
    p.add_argument("--status", action="store_true",
                   help="run nothing: how many programs are done, running (how far, by which PID) and left, "
                        "and how long the trained ones took")
    p.add_argument("--programs", type=int, default=None, metavar="N",
                   help="train at most N programs in this process, then stop (reused runs do not count): "
                        "fit a sitting's time; the same command again goes on")
    p.add_argument("--time_limit", type=float, default=None, metavar="S",
                   help="seconds: start no program that the pace seen (its cell's trained seeds, else every "
                        "trained program; --status) says would not end within S of this command's start; "
                        "one not yet timed starts (unless --untimed_minutes). A program started runs to its end")
    p.add_argument("--untimed_minutes", type=float, default=None, metavar="M",
                   help="with --time_limit: the minutes a program is taken to need while none of this sweep's "
                        "has been timed (e.g. a like sweep's pace from its --status), so that a sweep not yet "
                        "timed starts nothing that would run past the limit")
    p.add_argument("--only", action="append", default=None, metavar="FLAG=VALUE[,...]",
                   help="run only the cells whose flags have these values (repeat for any of several), "
                        "e.g. --only algo=ddpg --only algo=dqfd; the table still has every cell")
    a = p.parse_args(argv)
    t_start = time.time()
    if a.programs is not None and a.programs < 1:
        print(f"error: --programs must be >= 1, got {a.programs}", file=sys.stderr)
        return 2
    if a.time_limit is not None and not a.time_limit > 0:
        print(f"error: --time_limit must be positive (seconds), got {a.time_limit:g}", file=sys.stderr)
        return 2
    if a.untimed_minutes is not None and (a.time_limit is None or not a.untimed_minutes > 0):
        print("error: --untimed_minutes needs --time_limit and must be positive (minutes), got "
              f"{a.untimed_minutes:g}" + ("" if a.time_limit is not None else " without --time_limit"),
              file=sys.stderr)
        return 2
    try:
        spec = load_spec(a.spec)
        out = a.out or os.path.join("sweeps", spec.name)
        steps = plan(spec, out)
        picked = None if a.only is None else only_cells(spec, a.only)
    except SpecError as e:
        print(f"error: {a.spec}: {e}", file=sys.stderr)
        return 2
    chosen = [s for s in steps if picked is None or any(c in picked for c in s.cells)]
    todo = [s for s in chosen if s.action != "done"]
    n_cells = len(spec.cells())
    n_done = sum(cell_done(out, spec, c) for c in spec.cells())
    batched = sum(1 for s in steps if len(s.cells) > 1)
    print(f"{spec.name}: {n_cells} cells ({n_done} done, {n_cells - n_done} to run"
          + (f"; {len(todo)} of their {len(steps)} one-seed programs" if spec.split_seeds else "") + f") in {out}"
          + (f"; {batched} batched program(s) of several cells" if batched else "")
          + (f"; --only picks {len(picked)} cell(s), {len(todo)} program(s) of them to run" if picked is not None else ""),
          file=sys.stderr)
    if a.status:
        print(status(out, steps))
        return 0
    if a.dry_run:
        for s in chosen:
            print(f"  {s.action:6s} {s.key}: python -m goaljax.train {' '.join(s.argv)}")
        return 0
    if not a.table_only and todo:
        from goaljax import train

        train.preload()  # one version of the code for every program of this process, whatever is edited meanwhile
    failed, took, elsewhere = [], [], []  # took: wall seconds of each program trained in this sitting
    trained, no_time = 0, 0
    sigs = SweepSignals()
    try:
        for i, s in enumerate([] if a.table_only else todo):
            seed = "" if s.seed is None else f" seed {s.seed}"
            if sigs.stop is not None:
                write_outputs(spec, out)
                print(f"sweep stopped by {signal.Signals(sigs.stop).name} between programs; {len(todo) - i} left: "
                      "run the same command again to go on", file=sys.stderr, flush=True)
                return interrupt.exit_code(sigs.stop)
            if sigs.drain:
                print(f"sweep: stopped on SIGUSR1 between programs; {len(todo) - i} left for another run of "
                      "the same command", file=sys.stderr, flush=True)
                break
            if a.programs is not None and trained >= a.programs:
                print(f"sweep: {trained} program(s) trained, the --programs limit; {len(todo) - i} left for "
                      "another run of the same command", file=sys.stderr, flush=True)
                break
            if a.time_limit is not None and s.action in ("run", "resume", "restart"):
                took_min = trained_minutes(out, steps)
                est = estimate_minutes(s, took_min, a.untimed_minutes)
                left_s = a.time_limit - (time.time() - t_start)
                if est is not None and est * 60 > left_s:
                    pace = "at the pace seen" if took_min else "at --untimed_minutes"
                    print(f"[{i + 1}/{len(todo)}] {s.key}{seed}: not started, ~{est:.0f} min {pace} and "
                          f"{max(left_s, 0) / 60:.0f} min left of --time_limit", file=sys.stderr, flush=True)
                    no_time += 1
                    continue
            claim = rundir.Claim(claim_path(out, s.d))
            holder = None
            if not claim.take():  # another worker of this sweep runs it
                holder = claim.holder() or -1
            elif os.path.isdir(s.d) and (holder := rundir.lock_holder(s.d)) is not None:
                claim.release()  # a goaljax.train run in its folder, started by hand or by an older sweep
            if holder is not None:
                print(f"[{i + 1}/{len(todo)}] {s.key}{seed}: skipped, another process is running it "
                      f"(PID {holder if holder > 0 else 'unknown'})", file=sys.stderr, flush=True)
                elsewhere.append(s)
                continue
            try:
                s = replan(spec, out, s)
                if s.action == "wait":
                    print(f"[{i + 1}/{len(todo)}] {s.key}{seed}: waiting, the run it reuses "
                          f"({reused_for(spec, s.cells[0], s.seed)}) is still being written", file=sys.stderr,
                          flush=True)
                    elsewhere.append(s)
                    continue
                code = run_step(spec, out, s, i, todo, took)
                trained += s.action in ("run", "resume", "restart")
            except SpecError as e:
                print(f"error: {a.spec}: {e}", file=sys.stderr)
                return 2
            finally:
                claim.release()
            if code in STOPPED:  # the run was stopped by a signal (with a checkpoint): so is the sweep
                print(f"sweep stopped at {s.key}; run the same command again to go on", file=sys.stderr)
                return code
            if code != 0:
                failed.append((s, code))
    finally:
        sigs.restore()
    write_outputs(spec, out)
    if no_time:
        print(f"sweep: {no_time} program(s) not started for --time_limit; the same command later goes on",
              file=sys.stderr)
    if elsewhere:
        print(f"sweep: {len(elsewhere)} program(s) were running in another process or waiting for a run one "
              "writes; the table has what was "
              "finished so far (the last worker to end writes it whole)", file=sys.stderr)
    if failed:
        print(f"error: {len(failed)} program(s) failed: " + "; ".join(f"{s.key} (exit {k})" for s, k in failed),
              file=sys.stderr)
        return 1
    return 0


class SweepSignals:
    """The sweep's own signal handling between programs (a program's ``goaljax.train``
    installs its own while it runs and puts these back after). SIGINT or SIGTERM sets
    ``stop`` (and ``interrupt.PENDING``, which a program still starting up takes as its
    own: it stops after its first chunk, with a checkpoint); again, the process ends at
    once. SIGUSR1 sets ``drain``: the running program ends as usual and no other starts.
    Without these a sweep started in the background, where the shell ignores SIGINT,
    would drop a SIGINT between programs. Installed only in the main thread;
    ``restore`` puts the previous handlers back."""

    def __init__(self):
        self.stop, self.drain, self.previous = None, False, {}
        if threading.current_thread() is not threading.main_thread():
            return
        for name in ("SIGINT", "SIGTERM", "SIGUSR1"):
            sig = getattr(signal, name, None)
            if sig is not None:
                self.previous[sig] = signal.signal(sig, self.note)

    def note(self, signum, frame):
        name = signal.Signals(signum).name
        if signum == getattr(signal, "SIGUSR1", None):
            self.drain = True
            print(f"sweep: {name}: finishing the running program, then stopping", file=sys.stderr, flush=True)
        elif self.stop is None:
            self.stop = interrupt.PENDING["signum"] = signum
            print(f"sweep: {name} received: no further program starts (send it again to stop now)",
                  file=sys.stderr, flush=True)
        else:
            print(f"sweep: {name} again: stopping now", file=sys.stderr, flush=True)
            os._exit(interrupt.exit_code(self.stop))

    def restore(self):
        for sig, h in self.previous.items():
            signal.signal(sig, h)
        self.previous = {}
        interrupt.PENDING["signum"] = None


def last_row(d: str) -> typing.Optional[dict]:
    """The last evaluation a run folder has written, or None."""
    rows = rundir.read_lines(os.path.join(d, "metrics.jsonl")) if os.path.isdir(d) else []
    return json.loads(rows[-1]) if rows else None


def total_steps(s: Step) -> int:
    """The env steps per seed that program ``s`` runs to (``Spec.argv`` always names them)."""
    return int(s.argv[s.argv.index("--total_env_steps") + 1])


def trained_minutes(out: str, steps: list) -> dict:
    """Program key -> the wall minutes of its finished programs that were trained (not
    reused), read from their last metrics row: one entry per seed of a split cell."""
    took = {}
    for s in steps:  # done = its DONE file is there (read anew: a plan made earlier may be stale)
        # a batched program's folder may be gone: its cells' rows carry its wall time
        d = s.d if os.path.isfile(os.path.join(s.d, DONE)) or len(s.cells) == 1 else cell_dir(out, s.cells[0])
        if not os.path.isfile(os.path.join(d, DONE)):
            continue
        done = rundir.read_json(os.path.join(d, DONE))
        row = last_row(d)
        if "reused_from" not in done and row is not None and row.get("wall_s"):
            took.setdefault(s.key, []).append(row["wall_s"] / 60)
    return took


def estimate_minutes(s: Step, took: dict, untimed: typing.Optional[float] = None) -> typing.Optional[float]:
    """How long program ``s`` should take, from ``trained_minutes``: the mean of its own
    cell's trained seeds, else of every trained program, else ``untimed`` (minutes the
    caller assumes a program takes); for a resume, the share of its env steps still to
    run. None before any program was timed and without ``untimed``."""
    pool = took.get(s.key) or [m for ms in took.values() for m in ms]
    if not pool and untimed is None:
        return None
    per = sum(pool) / len(pool) if pool else untimed
    if s.action == "resume":
        row = last_row(s.d)
        per *= max(0.0, 1 - (row["env_steps"] if row else 0) / total_steps(s))
    return per


def status(out: str, steps: list) -> str:
    """Where a sweep stands, read from disk: programs done (and the wall minutes of those
    trained, not reused), running (a goaljax.train run holds the folder: its env steps
    so far, pace and time left) and left, with the time the rest takes at the pace seen."""
    trained = [m for ms in trained_minutes(out, steps).values() for m in ms]
    running, left = [], {}
    for s in steps:
        seed = "" if s.seed is None else f" seed {s.seed}"
        if s.action == "done":
            continue
        holder = rundir.lock_holder(s.d) if os.path.isdir(s.d) else None
        if holder is None:
            left[s.action] = left.get(s.action, 0) + 1
            continue
        total = total_steps(s)
        row = last_row(s.d)
        at = row["env_steps"] if row else 0
        pace = ""
        if row and row.get("wall_s"):
            rate = at / row["wall_s"]
            pace = f" at {rate:,.0f} env steps/s, ~{(total - at) / rate / 60:.0f} min left"
        running.append(f"  running  {s.key}{seed}: {at:,} of {total:,} env steps{pace} "
                       f"(PID {holder if holder > 0 else 'unknown'})")
    n_done = sum(s.action == "done" for s in steps)
    lines = [f"{len(steps)} program(s): {n_done} done, {len(running)} running, {sum(left.values())} to do"
             + (f" ({', '.join(f'{v} {k}' for k, v in sorted(left.items()))})" if left else "")]
    if trained:
        per = sum(trained) / len(trained)
        span = (f"{min(trained):.0f}-{max(trained):.0f} min each (mean {per:.0f})"
                if f"{min(trained):.0f}" != f"{max(trained):.0f}" else f"{per:.0f} min each")
        lines.append(f"  the one trained here took {per:.0f} min" if len(trained) == 1 else
                     f"  the {len(trained)} trained here took {span}")
        to_train = sum(v for k, v in left.items() if k in ("run", "resume", "restart"))
        if to_train:
            lines.append(f"  the {to_train} left to train: ~{to_train * per / 60:.1f} h at that pace on one worker")
    else:
        lines.append("  none trained here yet to time")
    return "\n".join(lines + running)


def only_cells(spec: Spec, patterns: list) -> set:
    """The cells ``--only`` picks: those matching every ``flag=value`` of any one pattern
    (values compared as the cell's label writes them). A malformed pattern, a flag no cell
    sets or a pattern that picks nothing raises SpecError naming the accepted values."""
    cells = spec.cells()
    known = {}
    for c in cells:
        for k, v in (("task", c.task),) + tuple(c.values):
            known.setdefault(k, []).append(str(v))
    picked = set()
    for pat in patterns:
        want = []
        for part in pat.split(","):
            k, eq, v = part.strip().partition("=")
            if not eq or not k or not v:
                raise SpecError(f"--only {pat!r}: expected flag=value[,flag=value...]")
            if k not in known:
                raise SpecError(f"--only {pat!r}: no cell sets {k!r}; the cells set: {', '.join(known)}")
            if v not in known[k]:
                raise SpecError(f"--only {pat!r}: no cell has {k}={v}; its values: "
                                f"{', '.join(dict.fromkeys(known[k]))}")
            want.append((k, v))
        got = {c for c in cells if all(str(dict((("task", c.task),) + tuple(c.values)).get(k)) == v
                                       for k, v in want)}
        if not got:
            raise SpecError(f"--only {pat!r} picks no cell (each of its values is some cell's, not all one cell's)")
        picked |= got
    return picked


def run_step(spec: Spec, out: str, s: Step, i: int, todo: list, took: list) -> int:
    """Run (or resume, restart, reuse) one program, holding its claim; then its DONE file
    and, when it completes a cell, the cell's merged rows. Its exit code."""
    from goaljax import train

    seed = "" if s.seed is None else f" seed {s.seed}"
    print(f"[{i + 1}/{len(todo)}] {s.key}{seed} ({s.action})", file=sys.stderr, flush=True)
    if s.action == "done":  # another worker finished it since this one planned
        return 0
    if s.action == "restart" or (s.action == "reuse" and os.path.isdir(s.d) and os.listdir(s.d)):
        k = 1  # kept beside it, not deleted
        while os.path.exists(f"{s.d}.unfinished-{k}"):
            k += 1
        os.replace(s.d, f"{s.d}.unfinished-{k}")
    t0 = time.perf_counter()
    code = reuse_copy(spec, s) if s.action == "reuse" else train.main(s.argv)
    if s.action != "reuse" and code == 0:
        took.append(time.perf_counter() - t0)
        left = sum(1 for x in todo[i + 1:] if x.action != "reuse")
        if left:
            per = sum(took) / len(took)
            print(f"sweep: {len(took)} program(s) trained in this sitting, {per / 60:.0f} min each; ~{left * per / 60:.0f} "
                  f"min for the {left} after it in the list at that pace (less those other workers run)",
                  file=sys.stderr, flush=True)
    if code != 0:
        return code
    if len(s.cells) > 1:
        split_batched(spec, out, s)
    else:
        c = s.cells[0]
        if s.action != "reuse":  # reuse_copy wrote its own
            rundir.write_json(os.path.join(s.d, DONE), {"argv": spec.argv(c, s.d, s.seed)})
        if s.seed is not None and all(seed_done(spec, c, seed_dir(out, c, k), k)
                                      for k in range(spec.seed, spec.seed + spec.seeds)):
            merge_seeds(spec, out, c)
    return 0


def legend_label(c: Cell) -> str:
    """A cell's name in a figure's legend: its flags, a file path by its file name."""
    short = lambda v: os.path.basename(v) if isinstance(v, str) and "/" in v else v
    return dataclasses.replace(c, values=tuple((k, short(v)) for k, v in c.values)).label


def write_outputs(spec: Spec, out: str) -> None:
    """table.md, results.json and the curves of the cells finished so far (each file
    replaced whole, so a worker reading them never sees half of one)."""
    from goaljax import plot

    results = {}
    for c in spec.cells():
        r = finished_result(spec, out, c)
        if r is not None:
            results[c.key] = r
    os.makedirs(out, exist_ok=True)
    rundir.write_atomic(os.path.join(out, "table.md"), table(spec, results))
    rundir.write_atomic(os.path.join(out, "results.json"),
                      json.dumps({"spec": dataclasses.asdict(spec), "results": results}, indent=1, default=str))
    for t in spec.tasks:
        cells = [c for c in spec.cells() if c.task == t and c.key in results and "partial" not in results[c.key]]
        if not cells:
            continue
        dirs = [cell_dir(out, c) for c in cells] + ["--labels"] + [legend_label(c) for c in cells]
        # the tabulated column, then each further one (one the runs do not log: plot says so in
        # one line, the table stands)
        for col, name, title in [(spec.column, f"curves_{t}.png", f"{spec.name}: {t}")] + [
                (col, f"curves_{t}_{col}.png", f"{spec.name}: {t}, {col}") for col in spec.figures]:
            plot.main(dirs + ["-o", os.path.join(out, name), "--title", title, "--column", col])
    print(table(spec, results))

if __name__ == "__main__":
    sys.exit(main())
