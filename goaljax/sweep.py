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
    [paper]                            # optional: "task: flag=value, ..." -> the paper's number
    "fetch_reach: lambda2=0.003" = 0.97

Each cell is a separate program: grid values are not yet batched into one vmapped
program with the seeds (a cell compiles once; its seeds are vmapped).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import sys
import tomllib
import typing

from goaljax import rundir
from goaljax.cli import SECTIONS, field_kind
from goaljax.config import ConfigError

KEYS = {"name", "task", "tasks", "algo", "seeds", "seed", "total_env_steps", "flags", "grid", "metric", "paper"}
METRICS = ("final_success", "steps_to", "convergence")
COLUMNS = ("success_rate", "success_unseen")  # which evaluation: the training goals', or the held-out half's
RESERVED = {"task", "algo", "num_seeds", "seed", "total_env_steps", "logdir", "resume"}  # the spec sets these
DONE = "sweep_done.json"


class SpecError(ValueError):
    pass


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

    def cells(self) -> list[Cell]:
        names = list(self.grid)
        combos = itertools.product(*(self.grid[k] for k in names)) if names else [()]
        return [Cell(t, tuple(zip(names, c))) for t in self.tasks for c in combos]

    def argv(self, cell: Cell, logdir: str) -> list[str]:
        types = flag_types()
        a = ["--task", cell.task, "--num_seeds", str(self.seeds), "--seed", str(self.seed),
             "--total_env_steps", str(self.total_env_steps), "--logdir", logdir]
        if self.algo:
            a += ["--algo", self.algo]
        for k, v in {**self.flags, **dict(cell.values)}.items():
            a += flag_args(k, v, types)
        return a


def load_spec(path: str) -> Spec:
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise SpecError(f"{path}: no such file")
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML ({e})")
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
    flags = raw.get("flags", {})
    for k, v in flags.items():
        flag_args(k, v, types)
        if k in grid:
            raise SpecError(f"{k!r} is both in [flags] and in [grid]")
    metric = raw.get("metric", {})
    kind = metric.get("kind", "final_success")
    if kind not in METRICS:
        raise SpecError(f"metric.kind {kind!r}: valid are {', '.join(METRICS)}")
    column = metric.get("column", "success_rate")
    if column not in COLUMNS:
        raise SpecError(f"metric.column {column!r}: valid are {', '.join(COLUMNS)}")
    if column == "success_unseen" and {**flags, **{k: None for k in grid}}.get("goal_split") != "x":
        raise SpecError("metric.column success_unseen needs goal_split = \"x\" in [flags]")
    thr = metric.get("threshold", 0.8 if kind == "steps_to" else 0.95)
    if not isinstance(thr, (int, float)) or not 0 < thr <= 1:
        raise SpecError(f"metric.threshold must be in (0, 1], got {thr!r}")
    spec = Spec(name=raw.get("name", os.path.splitext(os.path.basename(path))[0]), tasks=tuple(tasks),
                algo=raw.get("algo"), seeds=raw["seeds"], seed=raw.get("seed", 0),
                total_env_steps=raw["total_env_steps"], flags=flags, grid=grid, metric=kind, threshold=float(thr),
                paper=raw.get("paper", {}), column=column)
    keys = {c.key for c in spec.cells()}
    for k in spec.paper:
        if k not in keys:
            raise SpecError(f"paper key {k!r} names no cell (cells: {'; '.join(sorted(keys))})")
    return spec


# ----- metrics --------------------------------------------------------------------------
def seed_value(rows, kind: str, thr: float):
    """One seed's number from its [(env_steps, success)] (sorted): see the module doc."""
    if not rows:
        return None
    if kind == "final_success":
        return rows[-1][1]
    if kind == "steps_to":
        return next((s for s, y in rows if y >= thr - 1e-6), None)
    final = sum(y for _, y in rows[-3:]) / len(rows[-3:])  # convergence: the last 3 evaluations' mean
    later_min = [min(y for _, y in rows[i:]) for i in range(len(rows))]
    return next((rows[i][0] for i in range(len(rows)) if later_min[i] >= thr * final - 1e-6), None)


def cell_result(d: str, kind: str, thr: float, column: str = "success_rate") -> dict:
    from goaljax import plot

    per_seed = {s: [(st, y) for st, y, _ in rows] for s, rows in plot.load_records(d, column).items()}
    vals = {s: seed_value(r, kind, thr) for s, r in per_seed.items()}
    got = [v for v in vals.values() if v is not None]
    mean = sum(got) / len(got) if got else None
    sd = math.sqrt(sum((v - mean) ** 2 for v in got) / len(got)) if got else None
    return {"per_seed": vals, "mean": mean, "sd": sd, "n": len(got), "seeds": len(vals),
            "env_steps": max((r[-1][0] for r in per_seed.values() if r), default=0)}


def fmt(v, kind: str) -> str:
    if v is None:
        return "—"
    return f"{v:.2f}" if kind == "final_success" else f"{v:,.0f}"


def table(spec: Spec, results: dict) -> str:
    what = {"final_success": "final success",
            "steps_to": f"env steps to {spec.threshold:g}",
            "convergence": f"convergence point (env steps; ≥ {spec.threshold:g} × final from there on)"}[spec.metric]
    lines = [f"# {spec.name}", "",
             f"{spec.algo or 'goal'}, {spec.seeds} seeds (from {spec.seed}), {spec.total_env_steps:,} env steps per "
             f"seed; {what}{' on the held-out goals (success_unseen)' if spec.column == 'success_unseen' else ''}, "
             "mean ± SD over seeds (`python -m goaljax.sweep`).", "",
             f"| task | cell | {what} | per seed | paper |", "|---|---|---|---|---|"]
    for c in spec.cells():
        r = results.get(c.key)
        if r is None:
            lines.append(f"| {c.task} | {c.label} | not run | | {spec.paper.get(c.key, '')} |")
            continue
        m = "—" if r["mean"] is None else f"{fmt(r['mean'], spec.metric)} ± {fmt(r['sd'], spec.metric)}"
        if r["n"] < r["seeds"]:
            m += f" ({r['n']}/{r['seeds']} seeds reached it)"
        per = " / ".join(fmt(v, spec.metric) for v in r["per_seed"].values())
        lines.append(f"| {c.task} | {c.label} | {m} | {per} | {spec.paper.get(c.key, '')} |")
    return "\n".join(lines) + "\n"


# ----- running ----------------------------------------------------------------------------
def plan(spec: Spec, out: str) -> list[tuple[Cell, str, list, str]]:
    """(cell, its run dir, the train argv, what to do: run | resume | restart | done) for every cell,
    every argv checked as ``goaljax.train`` would check it (one line, nothing compiled)."""
    from goaljax import train

    steps = []
    for c in spec.cells():
        d = os.path.join(out, "cells", c.folder)
        argv = spec.argv(c, d)
        done = os.path.join(d, DONE)
        if os.path.isfile(done) and rundir.read_json(done).get("argv") == argv:
            steps.append((c, d, argv, "done"))
            continue
        if rundir.latest_checkpoint(d) is not None and os.path.isfile(os.path.join(d, "config.json")):
            action = "resume"
        else:  # nothing resumable there: a cell cut short before its first checkpoint starts over
            action = "restart" if os.path.isdir(d) and os.listdir(d) else "run"
        check = (["--resume", d] + [a for a in argv if a != "--logdir" and a != d]) if action == "resume" else argv
        try:
            train.resolve(check)
        except ConfigError as e:
            raise SpecError(f"cell {c.key}: {e}")
        except SystemExit:
            raise SpecError(f"cell {c.key}: python -m goaljax.train rejected {' '.join(argv)}")
        steps.append((c, d, check, action))
    return steps


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m goaljax.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("spec", help="the sweep's TOML file")
    p.add_argument("--out", default=None, help="the sweep's folder (default sweeps/<name>)")
    p.add_argument("--dry_run", action="store_true", help="check the spec and list what would run")
    p.add_argument("--table_only", action="store_true", help="run nothing: tabulate the cells finished so far")
    a = p.parse_args(argv)
    try:
        spec = load_spec(a.spec)
        out = a.out or os.path.join("sweeps", spec.name)
        steps = plan(spec, out)
    except SpecError as e:
        print(f"error: {a.spec}: {e}", file=sys.stderr)
        return 2
    todo = [s for s in steps if s[3] != "done"]
    print(f"{spec.name}: {len(steps)} cells ({len(steps) - len(todo)} done, {len(todo)} to run) in {out}",
          file=sys.stderr)
    if a.dry_run:
        for c, d, av, action in steps:
            print(f"  {action:6s} {c.key}: python -m goaljax.train {' '.join(av)}")
        return 0
    from goaljax import train

    failed = []
    for i, (c, d, av, action) in enumerate([] if a.table_only else todo):
        print(f"[{i + 1}/{len(todo)}] {c.key} ({action})", file=sys.stderr, flush=True)
        if action == "restart":  # kept beside it, not deleted
            k = 1
            while os.path.exists(f"{d}.unfinished-{k}"):
                k += 1
            os.replace(d, f"{d}.unfinished-{k}")
        code = train.main(av)
        if code != 0:
            failed.append((c, code))
            continue
        full = spec.argv(c, d)
        with open(os.path.join(d, DONE + ".tmp"), "w") as f:
            json.dump({"argv": full}, f)
        os.replace(os.path.join(d, DONE + ".tmp"), os.path.join(d, DONE))
    results = {}
    for c, d, _, _ in steps:
        if os.path.isfile(os.path.join(d, DONE)):
            results[c.key] = cell_result(d, spec.metric, spec.threshold, spec.column)
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write(table(spec, results))
    with open(os.path.join(out, "results.json"), "w") as f:
        json.dump({"spec": dataclasses.asdict(spec), "results": results}, f, indent=1, default=str)
    from goaljax import plot

    for t in spec.tasks:
        dirs = [d for c, d, _, _ in steps if c.task == t and c.key in results]
        if dirs:
            plot.main(dirs + ["-o", os.path.join(out, f"curves_{t}.png"), "--title", f"{spec.name}: {t}"])
    print(table(spec, results))
    if failed:
        print(f"error: {len(failed)} cell(s) failed: " + "; ".join(f"{c.key} (exit {k})" for c, k in failed),
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
