"""``python -m goaljax.sweep``: bad specs fail in one line before anything runs; a sweep runs
every cell, tabulates mean ± SD over seeds, and a finished sweep rerun does no work."""

import dataclasses
import json
import os
import signal

import pytest

from goaljax import sweep, train

BASE = """
task = "point2d"
algo = "her"
seeds = 2
total_env_steps = 800
[flags]
num_envs = 8
eval_every = 2
eval_episodes = 16
buffer_episodes = 200
hidden = 32
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("extra, msg", [
    ("[grid]\nlambda_two = [1, 2]\n", "unknown flag 'lambda_two'"),
    ("[grid]\nn_batches = []\n", "grid.n_batches must be a non-empty list"),
    ("[grid]\nn_batches = [2, \"four\"]\n", "n_batches = 'four': expected int"),
    ("[grid]\nn_batches = [2, -4]\n", "--n_batches must be >= 0, got -4"),
    ("[grid]\nnum_seeds = [1, 2]\n", "'num_seeds' is set by the spec's own keys"),
    ("[metric]\nkind = \"best\"\n", "metric.kind 'best': valid are final_success, steps_to, convergence, mean_success"),
    ("colour = 1\n", "unknown key 'colour'"),
    ("[paper]\n\"point2d: n_batches=9\" = 0.5\n[grid]\nn_batches = [2]\n", "paper key 'point2d: n_batches=9' names no cell"),
    ("[grid]\nn_batches = [2]\n[[cells]]\nn_batches = 4\n", "give [grid] or [[cells]], not both"),
    ("[[cells]]\nlambda_two = 1\n", "unknown flag 'lambda_two'"),
    ("[[cells]]\nn_batches = 2\n[[cells]]\nn_batches = 2\n", "two cells are the same: point2d: n_batches=2"),
    ("[[cells]]\nalgo = \"sac\"\n", "unknown algo 'sac'"),
    ("[metric]\nalso = [\"best\"]\n", "metric.also must be a list of metric kinds"),
    ("[metric]\nfigures = \"eval_distance\"\n", "metric.figures must be a list of metrics.jsonl column names"),
    ("[metric]\nfigures = [\"../x\"]\n", "metric.figures must be a list of metrics.jsonl column names"),
])
def test_bad_spec_is_one_line_and_writes_nothing(tmp_path, capsys, extra, msg):
    out = tmp_path / "out"
    spec = write(tmp_path, extra + BASE if not extra.startswith("[") else BASE + extra)
    assert sweep.main([spec, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.timeout(60)
def test_a_spec_extending_a_base_resolves_as_if_spelled_out(tmp_path):
    """extends: the base's keys but its name; [flags]/[metric]/[paper] merged key by key, the
    spec's own winning; its [grid] replaces the base's, and a base flag it varies is dropped."""
    os.makedirs(tmp_path / "base")
    write(tmp_path / "base", BASE.replace("[flags]", "name = \"base\"\n[flags]") + "layers = 2\n"
          "[grid]\nn_batches = [2, 4]\n[metric]\nkind = \"steps_to\"\nthreshold = 0.5\n"
          "[paper]\n\"point2d: hidden=16\" = 0.1\n", name="b.toml")
    child = write(tmp_path, "extends = \"base/b.toml\"\nseeds = 3\n[flags]\nnum_envs = 4\n"
                  "[grid]\nhidden = [16, 64]\n[metric]\nthreshold = 0.7\n[paper]\n\"point2d: hidden=64\" = 0.2\n",
                  name="child.toml")
    spelled = write(tmp_path, BASE.replace("seeds = 2", "seeds = 3").replace("num_envs = 8", "num_envs = 4")
                    .replace("hidden = 32\n", "") + "layers = 2\n[grid]\nhidden = [16, 64]\n"
                    "[metric]\nkind = \"steps_to\"\nthreshold = 0.7\n"
                    "[paper]\n\"point2d: hidden=16\" = 0.1\n\"point2d: hidden=64\" = 0.2\n", name="child2.toml")
    a, b = sweep.load_spec(child), sweep.load_spec(spelled)
    assert a.name == "child" and dataclasses.replace(a, name="child2") == b
    assert [c.key for c in a.cells()] == ["point2d: hidden=16", "point2d: hidden=64"]
    assert a.flags["num_envs"] == 4 and "hidden" not in a.flags and a.threshold == 0.7


@pytest.mark.timeout(60)
@pytest.mark.parametrize("files, msg", [
    ({"s.toml": "extends = \"a.toml\"\n", "a.toml": "extends = \"s.toml\"\n"}, "extends loops: s.toml -> a.toml -> s.toml"),
    ({"s.toml": "extends = \"nope.toml\"\n"}, "nope.toml: no such file"),
    ({"s.toml": "extends = 3\n"}, "extends must be a spec file (a string), got 3"),
])
def test_a_bad_extends_is_one_line(tmp_path, capsys, files, msg):
    for name, text in files.items():
        write(tmp_path, text + BASE, name=name)
    assert sweep.main([str(tmp_path / "s.toml"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


@pytest.mark.timeout(600)
def test_sweep_runs_every_cell_tabulates_and_a_rerun_does_no_work(tmp_path, capsys, monkeypatch):
    spec = write(tmp_path, BASE + "[grid]\nn_batches = [2, 4]\n[metric]\nkind = \"final_success\"\n"
                 "figures = [\"eval_distance\", \"eval_d_pos\"]\n[paper]\n\"point2d: n_batches=4\" = 0.5\n")
    out = str(tmp_path / "out")
    assert sweep.main([spec, "--out", out]) == 0
    capsys.readouterr()
    cells = sorted(os.listdir(os.path.join(out, "cells")))
    assert cells == ["point2d__n_batches=2", "point2d__n_batches=4"]
    res = json.load(open(os.path.join(out, "results.json")))["results"]
    for c in cells:  # each cell's number is its seeds' last evaluations, as its metrics.jsonl has them
        rows = [json.loads(ln) for ln in open(os.path.join(out, "cells", c, "metrics.jsonl"))]
        last = {r["seed"]: r["success_rate"] for r in rows if r["env_steps"] == 800}
        r = res[f"point2d: {c.split('__')[1]}"]
        assert sorted(last) == [0, 1] and r["mean"] == pytest.approx(sum(last.values()) / 2)
        cfg = json.load(open(os.path.join(out, "cells", c, "config.json")))
        assert cfg["ddpg"]["n_batches"] == int(c[-1]) and cfg["run"]["num_seeds"] == 2
    table = open(os.path.join(out, "table.md")).read()
    assert "| point2d | n_batches=4 |" in table and table.strip().splitlines()[-1].endswith("| 0.5 |")
    assert os.path.isfile(os.path.join(out, "curves_point2d.png"))
    # a further column is drawn beside it; one the runs do not log (point2d has no eval_d_pos) is
    # skipped in one line, and the table still stands
    assert os.path.isfile(os.path.join(out, "curves_point2d_eval_distance.png"))
    assert not os.path.exists(os.path.join(out, "curves_point2d_eval_d_pos.png"))
    # a finished sweep rerun trains nothing and writes the same table
    monkeypatch.setattr(train, "main", lambda argv: pytest.fail(f"trained again: {argv}"))
    assert sweep.main([spec, "--out", out]) == 0
    err = capsys.readouterr().err
    assert "2 cells (2 done, 0 to run)" in err and "no run given logs 'eval_d_pos'" in err
    assert open(os.path.join(out, "table.md")).read() == table


def test_legend_label_names_a_file_by_its_name():
    c = sweep.Cell("hand_block", (("algo", "ddpg_demo"), ("demos", "experiments/results/d/hand_block.npz"), ("lambda2", 1.0)))
    assert sweep.legend_label(c) == "algo=ddpg_demo, demos=hand_block.npz, lambda2=1.0"
    assert sweep.legend_label(sweep.Cell("point2d", ())) == "base"


def test_metrics_of_a_seed_by_hand():
    rows = [(100, 0.1), (200, 0.85), (300, 0.7), (400, 0.9), (500, 0.95), (600, 0.9)]
    assert sweep.seed_value(rows, "final_success", 0) == 0.9
    assert sweep.seed_value(rows, "steps_to", 0.8) == 200
    # final = mean of the last 3 = 0.9167; 0.95 x that = 0.8708: from 400 on every eval is above it
    assert sweep.seed_value(rows, "convergence", 0.95) == 400
    assert sweep.seed_value(rows, "steps_to", 0.99) is None
    assert abs(sweep.seed_value(rows, "mean_success", 0) - 4.4 / 6) < 1e-12  # every evaluation's mean
    assert sweep.fmt(4.4 / 6, "mean_success") == "0.73" and sweep.fmt(200, "steps_to") == "200"


def test_unseen_column_needs_the_goal_split(tmp_path, capsys):
    spec = write(tmp_path, BASE + "[metric]\ncolumn = \"success_unseen\"\n")
    assert sweep.main([spec, "--out", str(tmp_path / "o"), "--dry_run"]) == 2
    assert "needs goal_split = \"x\"" in capsys.readouterr().err
    ok = write(tmp_path, BASE.replace("[flags]", "[flags]\ngoal_split = \"x\"") + "[metric]\ncolumn = \"success_unseen\"\n",
               "ok.toml")
    assert sweep.main([ok, "--out", str(tmp_path / "o"), "--dry_run"]) == 0


def test_a_cell_cut_short_before_its_first_checkpoint_starts_over(tmp_path, capsys):
    spec = write(tmp_path, BASE)
    out = tmp_path / "out"
    d = out / "cells" / "point2d"
    d.mkdir(parents=True)
    (d / "config.json").write_text("{}")  # what a run killed while compiling leaves
    (d / "metrics.jsonl").write_text("")
    assert sweep.main([spec, "--out", str(out), "--dry_run"]) == 0
    assert "restart point2d: base" in capsys.readouterr().out
    assert sorted(os.listdir(d)) == ["config.json", "metrics.jsonl"]  # a dry run moves nothing


def test_explicit_cells_compare_algorithms_with_extra_metric_columns(tmp_path, capsys):
    """[[cells]] set their own algo (and flags); metric.also adds a column per metric, each
    computed from the cell's metrics.jsonl like the main one (no training: handmade rows)."""
    spec_path = write(tmp_path, BASE.replace('algo = "her"\n', "") + '[[cells]]\nalgo = "her"\n[[cells]]\n'
                      'algo = "ddpg"\nn_batches = 2\n[metric]\nkind = "steps_to"\nthreshold = 0.5\n'
                      'also = ["final_success"]\n')
    out = str(tmp_path / "out")
    assert sweep.main([spec_path, "--out", out, "--dry_run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "point2d: algo=her:" in lines[0] and "--algo her" in lines[0]
    assert "point2d: algo=ddpg, n_batches=2:" in lines[1] and "--algo ddpg" in lines[1] and "--n_batches 2" in lines[1]
    spec = sweep.load_spec(spec_path)
    d = tmp_path / "cell"
    d.mkdir()
    rows = [(0, 400, 0.2), (0, 800, 0.6), (1, 400, 0.5), (1, 800, 0.4)]  # (seed, env steps, success)
    (d / "metrics.jsonl").write_text("".join(json.dumps({"seed": s, "env_steps": t, "success_rate": y}) + "\n"
                                             for s, t, y in rows))
    r = sweep.cell_result(str(d), "steps_to", 0.5)
    r["also"] = {"final_success": sweep.cell_result(str(d), "final_success", 0.5)}
    assert r["per_seed"] == {0: 800, 1: 400} and r["also"]["final_success"]["mean"] == pytest.approx(0.5)
    table = sweep.table(spec, {"point2d: algo=her": r}).splitlines()
    assert "per cell, 2 seeds" in table[2]
    assert table[4] == "| task | cell | env steps to 0.5 | per seed | final success | paper |"
    assert table[6] == "| point2d | algo=her | 600 ± 200 | 800 / 400 | 0.50 ± 0.10 |  |"
    assert table[7].startswith("| point2d | algo=ddpg, n_batches=2 | not run |")


GOAL_BASE = """
task = "point2d"
algo = "goal"
seeds = 2
total_env_steps = 800
[flags]
expert = "scripted"
num_envs = 8
eval_every = 1
eval_episodes = 16
buffer_episodes = 200
n_batches = 4
hidden = 32
imitator_hidden = 32
num_dropout_masks = 20
[grid]
lambda2 = [0.3, 3.0]
[metric]
kind = "final_success"
"""


@pytest.mark.timeout(900)
def test_a_batched_grid_gives_the_cells_run_one_by_one(tmp_path, capsys):
    """Two lambda2 values x two seeds in ONE program (--grid): a cell split out of it has the
    metrics of the same cell run as its own program (to float rounding: a vmap of 4 vs 2)."""
    batched, alone = str(tmp_path / "batched"), str(tmp_path / "alone")
    spec = write(tmp_path, GOAL_BASE)
    assert sweep.main([spec, "--out", batched, "--dry_run"]) == 0
    out = capsys.readouterr()
    assert "1 batched program(s) of several cells" in out.err and "--grid lambda2=0.3,3.0" in out.out
    assert sweep.main([spec, "--out", batched]) == 0
    assert sorted(os.listdir(os.path.join(batched, "cells"))) == [
        "point2d__batched=lambda2", "point2d__lambda2=0.3", "point2d__lambda2=3.0"]
    # one cell of the row alone (its own program of 2 seeds), against its split-out copy
    one = write(tmp_path, "batch = false\n" + GOAL_BASE.replace("lambda2 = [0.3, 3.0]", "lambda2 = [3.0]"), "one.toml")
    assert sweep.main([one, "--out", alone]) == 0
    capsys.readouterr()
    for c in ("point2d__lambda2=3.0",):
        rows = lambda d: [json.loads(ln) for ln in open(os.path.join(d, "cells", c, "metrics.jsonl"))]
        a, b = rows(batched), rows(alone)
        assert len(a) == len(b) == 4
        for x, y in zip(a, b):
            assert set(x) == set(y)
            for k in x:
                if k == "wall_s":
                    continue
                if isinstance(x[k], float) and k not in ("success_rate", "train_success"):
                    assert x[k] == pytest.approx(y[k], rel=1e-3, abs=1e-6), (c, k)
                else:
                    assert x[k] == y[k], (c, k)
        cfg = json.load(open(os.path.join(batched, "cells", c, "config.json")))
        assert cfg["goal"]["lambda2"] == float(c.split("=")[1]) and cfg["run"]["grid"] is None
        q = [json.loads(ln) for ln in open(os.path.join(batched, "cells", c, "queries.jsonl"))]
        assert q and {r["seed"] for r in q} == {0, 1}
    # lambda2 acted: the two cells' actor losses differ
    la = [json.loads(ln)["actor_loss"] for c in ("point2d__lambda2=0.3", "point2d__lambda2=3.0")
          for ln in open(os.path.join(batched, "cells", c, "metrics.jsonl"))]
    assert la[:4] != la[4:]
    t = lambda d: open(os.path.join(d, "table.md")).read().splitlines()
    assert t(batched)[-1] == t(alone)[-1]  # the lambda2 = 3.0 row
    assert sweep.main([spec, "--out", batched]) == 0  # rerun: nothing to do
    assert "2 cells (2 done, 0 to run)" in capsys.readouterr().err


@pytest.mark.timeout(60)
def test_explicit_cells_that_differ_only_in_a_batchable_number_share_a_program(tmp_path, capsys):
    """[[cells]] batch as a grid's row does: the same flags but for a number the graph reads
    (Table 4's rho per method) make one program; a cell whose algorithm does not read the
    number, or that does not set it, or sets it to a non-number, runs alone."""
    cells = "".join(f"[[cells]]\nalgo = \"{a}\"\n{extra}" for a, extra in [
        ("ddpg_demo", "demo_noise_prob = 0.05\n"), ("ddpg_demo", "demo_noise_prob = 0.2\n"),
        ("goal", "confidence = \"quantile\"\ndemo_noise_prob = 0.05\n"),
        ("goal", "confidence = \"quantile\"\ndemo_noise_prob = 0.2\n"),
        ("goal", "confidence = \"quantile\"\n"),  # no rho: the same flags but one, alone
        ("goal", "confidence = \"quantile\"\nq_filter_eta = \"0.1\"\n"),
        ("goal", "confidence = \"quantile\"\nq_filter_eta = \"off\"\n"),
        ("her", "lambda2 = 1.0\n"), ("her", "lambda2 = 2.0\n")])  # DDPG+HER reads no lambda2
    spec = sweep.load_spec(write(tmp_path, BASE.replace('algo = "her"\n', "") + cells))
    groups = {f: [c.label for c in cs] for f, cs in spec.groups()}
    assert groups["point2d__algo=ddpg_demo__batched=demo_noise_prob"] == [
        "algo=ddpg_demo, demo_noise_prob=0.05", "algo=ddpg_demo, demo_noise_prob=0.2"]
    assert groups["point2d__algo=goal__confidence=quantile__batched=demo_noise_prob"] == [
        "algo=goal, confidence=quantile, demo_noise_prob=0.05", "algo=goal, confidence=quantile, demo_noise_prob=0.2"]
    assert sum(len(v) for v in groups.values()) == 9 and len(groups) == 7  # the other five alone
    assert all(len(v) == 1 for f, v in groups.items() if "batched" not in f)
    argv = spec.group_argv(spec.groups()[0][1], "d")
    assert argv[argv.index("--grid") + 1] == "demo_noise_prob=0.05,0.2" and "--demo_noise_prob" not in argv
    assert argv[argv.index("--algo") + 1] == "ddpg_demo"
    off = sweep.load_spec(write(tmp_path, "batch = false\n" + BASE.replace('algo = "her"\n', "") + cells, "off.toml"))
    assert len(off.groups()) == 9


@pytest.mark.timeout(600)
def test_split_seeds_run_one_program_per_seed_and_merge_as_one(tmp_path, capsys):
    """split_seeds: each seed its own program (its own folder, resumable alone); once all are
    done the cell holds their rows as if its seeds had run in one program."""
    whole, split = str(tmp_path / "whole"), str(tmp_path / "split")
    assert sweep.main([write(tmp_path, BASE, "w.toml"), "--out", whole]) == 0
    spec = write(tmp_path, "split_seeds = true\n" + BASE, "sp.toml")
    assert sweep.main([spec, "--out", split, "--dry_run"]) == 0
    out = capsys.readouterr()
    assert "2 of their 2 one-seed programs" in out.err and out.out.count("--num_seeds 1") == 2
    assert sweep.main([spec, "--out", split]) == 0
    assert "sweep: 1 program(s) trained in this sitting" in capsys.readouterr().err  # the pace, with what is left
    assert sorted(os.listdir(os.path.join(split, "cells"))) == ["point2d", "point2d__seed=0", "point2d__seed=1"]
    rows = lambda d: [json.loads(ln) for ln in open(os.path.join(d, "cells", "point2d", "metrics.jsonl"))]
    a, b = rows(whole), rows(split)
    assert [(r["seed"], r["env_steps"]) for r in a] == [(r["seed"], r["env_steps"]) for r in b]
    for x, y in zip(a, b):
        assert x["critic_loss"] == pytest.approx(y["critic_loss"], rel=1e-3), (x, y)
        assert x["success_rate"] == y["success_rate"]
    cfg = json.load(open(os.path.join(split, "cells", "point2d", "config.json")))
    assert cfg["run"]["num_seeds"] == 2 and len(cfg["seed_runs"]) == 2
    t = lambda d: open(os.path.join(d, "table.md")).read().splitlines()
    assert t(whole)[-1] == t(split)[-1]
    capsys.readouterr()
    assert sweep.main([spec, "--out", split]) == 0  # rerun: nothing to do
    assert "1 cells (1 done, 0 to run; 0 of their 2" in capsys.readouterr().err
    # before every seed is done, the table shows the finished ones, and says so
    os.remove(os.path.join(split, "cells", "point2d", sweep.DONE))
    os.remove(os.path.join(split, "cells", "point2d__seed=1", sweep.DONE))
    assert sweep.main([spec, "--out", split, "--table_only"]) == 0
    row = t(split)[-1]
    only = lambda d: list(json.load(open(os.path.join(d, "results.json")))["results"].values())
    seed0 = only(whole)[0]["per_seed"]["0"]
    assert f"| {seed0:.2f} ± 0.00 | {seed0:.2f} (1 of 2 seeds so far: 0) |" in row, row
    (res,) = only(split)
    assert res["partial"] == [1, 2] and list(res["per_seed"]) == ["0"]


def finished_run(tmp_path, name="old", steps=(800, 1600), seeds=(0, 1), **changes):
    """A hand-made finished run of BASE's cell: its config.json as goaljax.train would write
    it (``changes``: section.field -> value, None to leave a field out), evaluations of
    ``seeds`` at ``steps`` and a query row per evaluation."""
    d = tmp_path / name
    d.mkdir()
    cfg = train.resolve(["--task", "point2d", "--algo", "her", "--num_seeds", str(len(seeds)), "--seed", "0",
                         "--total_env_steps", str(max(steps)), "--logdir", str(d), "--num_envs", "8",
                         "--eval_every", "2", "--eval_episodes", "16", "--buffer_episodes", "200",
                         "--hidden", "32"]).to_dict()
    for k, v in changes.items():
        sec, field = k.split(".")
        if v is None:
            del cfg[sec][field]
        else:
            cfg[sec][field] = v
    (d / "config.json").write_text(json.dumps({**cfg, "resolved": {"task": "point2d", "goaljax_commit": "abc"}}))
    rows = [{"seed": k, "env_steps": s, "success_rate": 0.1 * k + s / 10000} for s in steps for k in seeds]
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (d / "queries.jsonl").write_text("".join(json.dumps({"seed": r["seed"], "env_steps": r["env_steps"]}) + "\n"
                                             for r in rows))
    return str(d)


def one_seed_trainer(ran: list):
    """A stand-in for goaljax.train.main on a one-seed program: its folder gets the config
    and one evaluation (success 0.5 at 800 env steps) of the seed it was given; ``ran``
    collects the folders."""
    def fake_train(argv):
        d = argv[argv.index("--logdir") + 1]
        ran.append(d)
        os.makedirs(d, exist_ok=True)
        open(os.path.join(d, "config.json"), "w").write(json.dumps(train.resolve(argv).to_dict()))
        k = int(argv[argv.index("--seed") + 1])
        open(os.path.join(d, "metrics.jsonl"), "w").write(json.dumps({"seed": k, "env_steps": 800,
                                                                      "success_rate": 0.5, "chunk": 1}) + "\n")
        open(os.path.join(d, "queries.jsonl"), "w").write("")
        return 0
    return fake_train


@pytest.mark.timeout(120)
def test_a_finished_run_is_reused_when_its_settings_match(tmp_path, capsys, monkeypatch):
    """[reuse]: a run whose recorded settings equal the cell's stands in for it (its rows
    up to the cell's env steps, nothing trained); one that differs, stops short or lacks a
    seed is a one-line error before anything runs; a setting it does not record is listed
    as assumed; dropping the entry makes the cell run again."""
    monkeypatch.setattr(train, "main", lambda argv: pytest.fail(f"trained: {argv}"))
    run = finished_run(tmp_path, **{"ddpg.lr_final": None, "goal.lambda2": 99.0})  # DDPG+HER reads no goal.*
    reuse = lambda r: f'[reuse]\n"point2d: base" = "{r}"\n'
    out = str(tmp_path / "out")
    assert sweep.main([write(tmp_path, BASE + reuse(run)), "--out", out]) == 0
    cell = os.path.join(out, "cells", "point2d")
    rows = [json.loads(ln) for ln in open(os.path.join(cell, "metrics.jsonl"))]
    assert [(r["seed"], r["env_steps"]) for r in rows] == [(0, 800), (1, 800)]  # not the 1600 rows
    assert len(open(os.path.join(cell, "queries.jsonl")).readlines()) == 2
    done = json.load(open(os.path.join(cell, sweep.DONE)))
    assert done["reused_from"] == run and done["rows_to"] == 800 and done["run_commit"] == "abc"
    assert "ddpg.lr_final" in done["assumed"] and "ddpg.batch_size" not in done["assumed"]
    cfg = json.load(open(os.path.join(cell, "config.json")))
    assert cfg["reused_from"] == run and cfg["run"]["total_env_steps"] == 800 and cfg["run"]["logdir"] == cell
    res = json.load(open(os.path.join(out, "results.json")))["results"]["point2d: base"]
    assert res["per_seed"] == {"0": pytest.approx(0.08), "1": pytest.approx(0.18)} and res["reused_from"] == run
    assert f"base from `{run}`" in open(os.path.join(out, "table.md")).read()
    capsys.readouterr()
    assert sweep.main([write(tmp_path, BASE + reuse(run)), "--out", out]) == 0  # done: nothing to do
    assert "1 cells (1 done, 0 to run)" in capsys.readouterr().err
    assert [s.action for s in sweep.plan(sweep.load_spec(write(tmp_path, BASE, "plain.toml")), out)] == ["restart"]
    for bad, msg in [(finished_run(tmp_path, "b1", **{"ddpg.batch_size": 64}), "settings differ: batch_size = 64 there"),
                     (finished_run(tmp_path, "b2", steps=(800,), seeds=(0,)), "no seed 1 there (seeds 0)"),
                     (finished_run(tmp_path, "b3", **{"run.eval_every": 4}), "eval_every = 4 there, 2 in the cell"),
                     (str(tmp_path / "nothing"), "not a goaljax run folder")]:
        o = tmp_path / ("o" + os.path.basename(bad))
        assert sweep.main([write(tmp_path, BASE + reuse(bad), "bad.toml"), "--out", str(o)]) == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, err
        assert not o.exists()
    # a setting the run does not record is compared as what such runs ran with (here today's default)
    unrec = finished_run(tmp_path, "b5", **{"ddpg.random_eps": None})
    assert sweep.main([write(tmp_path, BASE + "random_eps = 0.5\n" + reuse(unrec), "u.toml"), "--dry_run"]) == 2
    assert "(not recorded there: assumed), 0.5 in the cell" in capsys.readouterr().err
    long = BASE.replace("total_env_steps = 800", "total_env_steps = 2000")  # rounded up to 2400: past 1600
    assert sweep.main([write(tmp_path, long + reuse(run), "long.toml"), "--out", str(tmp_path / "o4")]) == 2
    assert "seed 0 was evaluated to 1,600 env steps, the cell runs 2,400" in capsys.readouterr().err
    grid = BASE + "[grid]\nlambda2 = [1.0, 2.0]\n" + '[reuse]\n"point2d: lambda2=1.0" = "x"\n'
    assert sweep.main([write(tmp_path, grid.replace('algo = "her"', 'algo = "goal"'), "g.toml"), "--dry_run"]) == 2
    assert "runs batched with other cells; set batch = false" in capsys.readouterr().err


@pytest.mark.timeout(120)
def test_reuse_fills_split_seed_programs(tmp_path, monkeypatch):
    """With split_seeds each seed's program takes that seed's rows of the reused run, and
    the merged cell says where they came from."""
    monkeypatch.setattr(train, "main", lambda argv: pytest.fail(f"trained: {argv}"))
    run = finished_run(tmp_path)
    out = str(tmp_path / "out")
    spec = write(tmp_path, "split_seeds = true\n" + BASE + f'[reuse]\n"point2d: base" = "{run}"\n')
    assert sweep.main([spec, "--out", out]) == 0
    for k in (0, 1):
        rows = [json.loads(ln) for ln in open(os.path.join(out, "cells", f"point2d__seed={k}", "metrics.jsonl"))]
        assert [(r["seed"], r["env_steps"]) for r in rows] == [(k, 800)]
    done = json.load(open(os.path.join(out, "cells", "point2d", sweep.DONE)))
    assert done["reused_from"] == run and len(done["seed_runs"]) == 2
    assert "reused_from" in json.load(open(os.path.join(out, "results.json")))["results"]["point2d: base"]


@pytest.mark.timeout(120)
def test_reuse_a_folder_per_seed_waits_for_one_being_written(tmp_path, capsys, monkeypatch):
    """A reuse path with {seed} names one run folder per seed (another sweep's split
    seeds): a seed whose folder exists is reused, one whose folder a goaljax.train run is
    still writing waits (not trained, not failed), one with no folder is trained; {seed}
    without split_seeds, or other braces, is a one-line error."""
    import shutil

    from goaljax import rundir

    runs = tmp_path / "runs"
    runs.mkdir()
    finished_run(runs, "s0", seeds=(0,))
    ran = []
    monkeypatch.setattr(train, "main", one_seed_trainer(ran))
    tmpl = str(runs / "s{seed}")
    spec = write(tmp_path, "split_seeds = true\n" + BASE.replace("seeds = 2", "seeds = 3")
                 + f'[reuse]\n"point2d: base" = "{tmpl}"\n')
    assert "seeds = 3" in open(spec).read()
    out = str(tmp_path / "out")
    os.makedirs(runs / "s1")
    with rundir.RunLock(str(runs / "s1")):  # seed 1's run is still being written elsewhere
        assert [s.action for s in sweep.plan(sweep.load_spec(spec), out)] == ["reuse", "wait", "run"]
        assert sweep.main([spec, "--out", out]) == 0
    err = capsys.readouterr().err
    assert f"waiting, the run it reuses ({runs / 's1'}) is still being written" in err
    assert ran == [os.path.join(out, "cells", "point2d__seed=2")]  # seed 0 reused, seed 1 waited
    assert not os.path.isdir(os.path.join(out, "cells", "point2d__seed=1"))
    shutil.rmtree(runs / "s1")
    finished_run(runs, "s1", seeds=(1,))  # now finished there: reused, and the cell merges
    assert sweep.main([spec, "--out", out]) == 0 and len(ran) == 1
    done = json.load(open(os.path.join(out, "cells", "point2d", sweep.DONE)))
    assert done["reused_from"] == tmpl and done["reused_seeds"] == [0, 1]
    d1 = json.load(open(os.path.join(out, "cells", "point2d__seed=1", sweep.DONE)))
    assert d1["reused_from"] == str(runs / "s1")
    capsys.readouterr()
    for text, msg in [(BASE + f'[reuse]\n"point2d: base" = "{tmpl}"\n', "needs split_seeds = true"),
                      ("split_seeds = true\n" + BASE + '[reuse]\n"point2d: base" = "r{k}"\n', "no other braces")]:
        assert sweep.main([write(tmp_path, text, "bad.toml"), "--dry_run"]) == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.timeout(120)
def test_a_run_stopped_by_a_signal_stops_the_sweep(tmp_path, capsys, monkeypatch):
    """SIGTERM stops the run at a chunk with a checkpoint (exit 143): the sweep stops there
    too instead of starting the next cell."""
    spec = write(tmp_path, BASE + "[grid]\nn_batches = [2, 4]\n")
    ran = []
    monkeypatch.setattr(train, "main", lambda argv: ran.append(argv) or 143)
    assert sweep.main([spec, "--out", str(tmp_path / "out")]) == 143
    assert len(ran) == 1 and "sweep stopped at point2d: n_batches=2" in capsys.readouterr().err


@pytest.mark.timeout(300)
def test_every_shipped_spec_plans(tmp_path, monkeypatch):
    """Each spec in experiments/sweeps loads and every one of its programs passes
    goaljax.train's checks (nothing runs), so a renamed flag cannot rot a paper table;
    the committed runs a spec reuses still match its cells."""
    top = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    monkeypatch.chdir(top)  # reuse paths are relative to the checkout's top, where the README runs sweeps
    root = os.path.join(top, "experiments", "sweeps")
    specs = sorted(f for f in os.listdir(root) if f.endswith(".toml"))
    assert len(specs) >= 10
    for f in specs:
        spec = sweep.load_spec(os.path.join(root, f))
        steps = sweep.plan(spec, str(tmp_path / f))
        assert steps and all(s.action in ("run", "reuse", "wait") for s in steps), f
        for key, run in spec.reuse.items():  # a committed run is reused; a {seed} folder may not exist yet
            using = [s.action for s in steps if s.cells[0].key == key]
            assert "reuse" in using or "{seed}" in run, (f, key)
        assert len(steps) == (len(spec.cells()) * spec.seeds if spec.split_seeds else len(spec.groups())), f


@pytest.mark.timeout(120)
def test_workers_skip_a_program_another_process_runs_and_never_rerun_a_finished_one(tmp_path, capsys, monkeypatch):
    """Two sweep processes on one spec share the work: a program claimed by another worker,
    or whose folder a goaljax.train run holds, is skipped; one another worker finished
    after this one planned is not run again."""
    from goaljax import rundir

    spec_path = write(tmp_path, BASE + "[grid]\nn_batches = [2, 4, 8]\n")
    out = str(tmp_path / "out")
    spec = sweep.load_spec(spec_path)
    steps = sweep.plan(spec, out)
    d = [s.d for s in steps]
    ran = []

    def fake_train(argv):
        ran.append(argv[argv.index("--logdir") + 1])
        os.makedirs(ran[-1], exist_ok=True)
        if len(ran) == 1:  # meanwhile another worker finishes the third program
            os.makedirs(d[2], exist_ok=True)
            rundir.write_json(os.path.join(d[2], sweep.DONE), {"argv": steps[2].argv})
        return 0

    monkeypatch.setattr(train, "main", fake_train)
    monkeypatch.setattr(sweep, "write_outputs", lambda spec, out: None)
    other = rundir.Claim(sweep.claim_path(out, d[0]))
    assert other.take()  # another worker of this sweep runs the first program
    assert sweep.main([spec_path, "--out", out]) == 0
    err = capsys.readouterr().err
    assert ran == [d[1]], ran
    assert f"skipped, another process is running it (PID {os.getpid()})" in err
    assert os.path.isfile(os.path.join(d[1], sweep.DONE)) and not os.path.isfile(os.path.join(d[0], sweep.DONE))
    other.release()

    os.makedirs(d[0])
    with rundir.RunLock(d[0]):  # now a goaljax.train run (an older sweep, or by hand) holds its folder
        assert rundir.lock_holder(d[0]) == os.getpid()
        assert sweep.main([spec_path, "--out", out]) == 0
        assert ran == [d[1]] and "skipped, another process is running it" in capsys.readouterr().err
    assert rundir.lock_holder(d[0]) is None
    assert sweep.main([spec_path, "--out", out]) == 0  # free again: only the first program is left
    assert ran == [d[1], d[0]]


@pytest.mark.timeout(120)
def test_split_seeds_reuse_the_seeds_a_run_has_and_train_the_others(tmp_path, capsys, monkeypatch):
    """With split_seeds a reused run with seed 0 only gives seed 0's rows; seed 1 is trained;
    once both are done a rerun does nothing and the table says which seed was reused."""
    run = finished_run(tmp_path, seeds=(0,))
    ran = []
    monkeypatch.setattr(train, "main", one_seed_trainer(ran))
    spec = write(tmp_path, "split_seeds = true\n" + BASE + f'[reuse]\n"point2d: base" = "{run}"\n')
    out = str(tmp_path / "out")
    assert sweep.main([spec, "--out", out]) == 0
    assert ran == [os.path.join(out, "cells", "point2d__seed=1")]
    assert "reused_from" in json.load(open(os.path.join(out, "cells", "point2d__seed=0", sweep.DONE)))
    assert "reused_from" not in json.load(open(os.path.join(out, "cells", "point2d__seed=1", sweep.DONE)))
    done = json.load(open(os.path.join(out, "cells", "point2d", sweep.DONE)))
    assert done["reused_from"] == run and done["reused_seeds"] == [0]
    res = json.load(open(os.path.join(out, "results.json")))["results"]["point2d: base"]
    assert res["per_seed"] == {"0": pytest.approx(0.08), "1": pytest.approx(0.5)}
    assert f"base (seed 0) from `{run}`" in open(os.path.join(out, "table.md")).read()
    capsys.readouterr()
    assert sweep.main([spec, "--out", out]) == 0 and len(ran) == 1
    assert "1 cells (1 done, 0 to run;" in capsys.readouterr().err


@pytest.mark.timeout(120)
def test_programs_limit_trains_that_many_then_stops_and_a_rerun_goes_on(tmp_path, capsys, monkeypatch):
    """--programs N trains N programs and stops with the rest left; the same command goes
    on from there; --programs 0 is refused in one line before anything runs."""
    spec_path = write(tmp_path, BASE + "[grid]\nn_batches = [2, 4, 8]\n")
    out = str(tmp_path / "out")
    d = [s.d for s in sweep.plan(sweep.load_spec(spec_path), out)]
    ran = []

    def fake_train(argv):
        ran.append(argv[argv.index("--logdir") + 1])
        os.makedirs(ran[-1], exist_ok=True)
        return 0

    monkeypatch.setattr(train, "main", fake_train)
    monkeypatch.setattr(sweep, "write_outputs", lambda spec, out: None)
    assert sweep.main([spec_path, "--out", out, "--programs", "0"]) == 2
    err = capsys.readouterr().err
    assert "--programs must be >= 1, got 0" in err and len(err.strip().splitlines()) == 1 and ran == []
    assert sweep.main([spec_path, "--out", out, "--programs", "2"]) == 0
    assert ran == d[:2], ran
    assert "2 program(s) trained, the --programs limit; 1 left" in capsys.readouterr().err
    assert sweep.main([spec_path, "--out", out, "--programs", "2"]) == 0
    assert ran == d, ran


@pytest.mark.timeout(60)
def test_only_runs_the_cells_picked_and_a_bad_pick_is_one_line(tmp_path, capsys, monkeypatch):
    """--only flag=value runs just the matching cells' programs (repeated: any of them); a
    pattern naming no flag, no value or no cell fails in one line before anything runs."""
    spec_path = write(tmp_path, BASE + "[grid]\nn_batches = [2, 4, 8]\nlambda2 = [1, 3]\n")
    out = str(tmp_path / "out")
    by_cell = {s.cells[0].label: s.d for s in sweep.plan(sweep.load_spec(spec_path), out)}
    ran = []

    def fake_train(argv):
        ran.append(argv[argv.index("--logdir") + 1])
        os.makedirs(ran[-1], exist_ok=True)
        return 0

    monkeypatch.setattr(train, "main", fake_train)
    monkeypatch.setattr(sweep, "write_outputs", lambda spec, out: None)
    for bad, msg in [("n_batches", "expected flag=value"), ("hidden=32", "no cell sets 'hidden'"),
                     ("n_batches=16", "no cell has n_batches=16; its values: 2, 4, 8"),
                     ("task=fetch_reach", "no cell has task=fetch_reach")]:
        assert sweep.main([spec_path, "--out", out, "--only", bad]) == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1 and ran == [], (bad, err)
    assert sweep.main([spec_path, "--out", out, "--only", "n_batches=4,lambda2=3", "--only", "n_batches=8"]) == 0
    assert sorted(ran) == sorted([by_cell["n_batches=4, lambda2=3"], by_cell["n_batches=8, lambda2=1"],
                                  by_cell["n_batches=8, lambda2=3"]]), ran


@pytest.mark.timeout(60)
def test_sigusr1_lets_the_running_program_end_and_starts_no_other(tmp_path, capsys, monkeypatch):
    """kill -USR1 on a worker: the program it runs finishes (and is done), the next is not
    started, the sweep ends normally with its handler put back; the same command goes on."""
    ran = []
    fake = one_seed_trainer(ran)

    def asked_during_the_first(argv):
        if not ran:
            os.kill(os.getpid(), signal.SIGUSR1)
        return fake(argv)

    monkeypatch.setattr(train, "main", asked_during_the_first)
    spec, out = write(tmp_path, "split_seeds = true\n" + BASE), str(tmp_path / "out")
    before = signal.getsignal(signal.SIGUSR1)
    assert sweep.main([spec, "--out", out]) == 0
    err = capsys.readouterr().err
    assert len(ran) == 1 and os.path.isfile(os.path.join(ran[0], sweep.DONE))
    assert "stopped on SIGUSR1 between programs; 1 left" in err, err
    assert signal.getsignal(signal.SIGUSR1) is before
    assert sweep.main([spec, "--out", out]) == 0 and len(ran) == 2
    assert os.path.isfile(os.path.join(out, "cells", "point2d", sweep.DONE))  # both seeds: merged


@pytest.mark.timeout(60)
def test_sigint_between_programs_stops_the_sweep_before_the_next(tmp_path, capsys, monkeypatch):
    """A SIGINT that reaches the sweep outside a run (here: the stand-in trainer installs
    no handler) is not lost, even where the shell started it ignoring SIGINT: no program
    starts after it, the exit code is 130, the handlers and the pending stop are reset."""
    from goaljax import interrupt

    ran = []
    fake = one_seed_trainer(ran)

    def interrupted_after_the_first(argv):
        code = fake(argv)
        if len(ran) == 1:
            os.kill(os.getpid(), signal.SIGINT)
        return code

    monkeypatch.setattr(train, "main", interrupted_after_the_first)
    spec, out = write(tmp_path, "split_seeds = true\n" + BASE), str(tmp_path / "out")
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a background job of a shell gets it
    try:
        assert sweep.main([spec, "--out", out]) == 130
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN and interrupt.PENDING["signum"] is None
    finally:
        signal.signal(signal.SIGINT, previous)
    err = capsys.readouterr().err
    assert len(ran) == 1 and "sweep stopped by SIGINT between programs; 1 left" in err, err
    assert sweep.main([spec, "--out", out]) == 0 and len(ran) == 2


@pytest.mark.timeout(60)
def test_settings_a_cell_does_not_read_are_not_compared():
    """Reuse and the done check compare what a cell reads: not the demo sections for
    DDPG+HER, not query_spread but under the paced rule, and not the Q-filter's form
    where its margin is 0 or off (q + 0|q| = q - 0|q|) unless a grid varies the margin."""
    def compared(*flags):
        cfg = train.resolve(["--task", "point2d", "--total_env_steps", "800", *flags]).to_dict()
        return {(sec, k) for sec, k, _ in sweep.compared_settings(cfg, {})}

    form, spread = ("goal", "q_filter_form"), ("goal", "query_spread")
    assert form not in compared("--algo", "ddpg_demo")  # its default margin: 0
    assert form in compared("--algo", "ddpg_demo", "--q_filter_eta", "0.015")
    assert form in compared("--algo", "ddpg_demo", "--grid", "q_filter_eta=0,0.015")
    assert form in compared("--algo", "goal") and form not in compared("--algo", "goal", "--q_filter_eta", "off")
    assert spread not in compared("--algo", "goal") and spread in compared("--algo", "goal", "--query_rule", "paced")
    assert ("ddpg", "batch_size") in compared("--algo", "her")
    assert not any(sec == "goal" for sec, _ in compared("--algo", "her"))


@pytest.mark.timeout(60)
def test_a_spec_naming_the_value_its_finished_cells_ran_keeps_them_done(tmp_path, capsys):
    """A finished program stays done when its spec comes to name a setting it ran with (a
    default since changed, pinned); a flag that changes what it computes makes it undone; one
    that ran under a default since changed, its spec silent, stops the sweep in one line."""
    spec_path = write(tmp_path, "split_seeds = true\n" + BASE + "[grid]\nn_batches = [2]\n")
    out = str(tmp_path / "out")
    steps = sweep.plan(sweep.load_spec(spec_path), out)
    for s in steps:
        finish_program(s, 60.0)

    def done(extra):
        spec = sweep.load_spec(write(tmp_path, "split_seeds = true\n" + BASE + extra + "[grid]\nn_batches = [2]\n",
                                     "s2.toml"))
        return [d for _, _, _, _, d in sweep.programs(spec, out)]

    assert done("") == [True, True]
    assert done("polyak = 0.95\n") == [True, True]     # what they ran: the default, now named
    assert done("polyak = 0.9\n") == [False, False]    # another value: to run again
    # a program that ran under another default (its config.json says 0.9; the command does
    # not name it): the sweep stops in one line before anything runs, naming the setting
    cfg_path = os.path.join(steps[1].d, "config.json")
    cfg = json.load(open(cfg_path))
    cfg["ddpg"]["polyak"] = 0.9
    open(cfg_path, "w").write(json.dumps(cfg))
    assert sweep.main([spec_path, "--out", out, "--table_only"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "polyak = 0.9 there, 0.95 now" in err and steps[1].d in err, err
    assert done("polyak = 0.9\n") == [False, True]     # named in the spec: that one is kept


def finish_program(s, wall_s):
    """Write one-seed program ``s``'s folder as if goaljax.train had run it in ``wall_s`` seconds."""
    from goaljax import rundir

    os.makedirs(s.d)
    open(os.path.join(s.d, "config.json"), "w").write(json.dumps(train.resolve(s.argv).to_dict()))
    open(os.path.join(s.d, "metrics.jsonl"), "w").write(json.dumps(
        {"seed": s.seed, "env_steps": 800, "success_rate": 0.5, "chunk": 1, "wall_s": wall_s}) + "\n")
    open(os.path.join(s.d, "queries.jsonl"), "w").write("")
    rundir.write_json(os.path.join(s.d, sweep.DONE), {"argv": s.argv})


@pytest.mark.timeout(120)
def test_status_counts_done_running_and_left_and_times_the_trained(tmp_path, capsys, monkeypatch):
    """--status runs nothing and reads the disk: a trained program's wall time, a reused
    one not timed, a folder a goaljax.train run holds as running with its env steps, pace
    and time left, the rest to do with the time they take at the pace seen."""
    from goaljax import rundir

    monkeypatch.setattr(train, "main", lambda argv: pytest.fail(f"trained: {argv}"))
    run = finished_run(tmp_path, seeds=(0,), **{"ddpg.n_batches": 2})
    spec_path = write(tmp_path, "split_seeds = true\n" + BASE.replace("seeds = 2", "seeds = 3")
                      + "[grid]\nn_batches = [2, 4]\n" + f'[reuse]\n"point2d: n_batches=2" = "{run}"\n')
    out = str(tmp_path / "out")
    spec = sweep.load_spec(spec_path)
    steps = {(s.key, s.seed): s for s in sweep.plan(spec, out)}
    assert sweep.main([spec_path, "--out", out, "--status"]) == 0
    first = capsys.readouterr().out
    assert first.startswith("6 program(s): 0 done, 0 running, 6 to do (1 reuse, 5 run)"), first
    assert "none trained here yet to time" in first

    finish_program(steps[("point2d: n_batches=4", 0)], 600.0)
    finish_program(steps[("point2d: n_batches=4", 1)], 1200.0)
    busy = steps[("point2d: n_batches=2", 1)].d
    os.makedirs(busy)
    open(os.path.join(busy, "metrics.jsonl"), "w").write(json.dumps({"seed": 1, "env_steps": 200, "wall_s": 20.0}) + "\n")
    with rundir.RunLock(busy):
        assert sweep.main([spec_path, "--out", out, "--status"]) == 0
    got = capsys.readouterr().out.splitlines()
    assert got[0] == "6 program(s): 2 done, 1 running, 3 to do (1 reuse, 2 run)", got
    assert got[1] == "  the 2 trained here took 10-20 min each (mean 15)"
    assert got[2] == "  the 2 left to train: ~0.5 h at that pace on one worker"
    assert got[3] == (f"  running  point2d: n_batches=2 seed 1: 200 of 800 env steps at 10 env steps/s, "
                      f"~1 min left (PID {os.getpid()})")
    assert not os.path.isdir(steps[("point2d: n_batches=2", 0)].d)  # the reuse is listed, not copied


@pytest.mark.timeout(120)
def test_time_limit_starts_only_the_programs_the_pace_seen_fits(tmp_path, capsys, monkeypatch):
    """--time_limit skips a program its own cell's trained seeds say is too long, times a
    cell never trained by every trained program, still does the reuses (no training) and
    starts what fits; bad values fail in one line."""
    started = []

    def fake_train(argv):
        started.append(argv[argv.index("--logdir") + 1])
        return 1  # a failed program: nothing written, the sweep goes on

    monkeypatch.setattr(train, "main", fake_train)
    run = finished_run(tmp_path, seeds=(0,), **{"ddpg.n_batches": 2})
    spec_path = write(tmp_path, "split_seeds = true\n" + BASE.replace("seeds = 2", "seeds = 3")
                      + "[grid]\nn_batches = [2, 4, 8]\n" + f'[reuse]\n"point2d: n_batches=2" = "{run}"\n')
    out = str(tmp_path / "out")
    steps = {(s.key, s.seed): s for s in sweep.plan(sweep.load_spec(spec_path), out)}
    finish_program(steps[("point2d: n_batches=4", 0)], 20 * 60.0)
    finish_program(steps[("point2d: n_batches=4", 1)], 40 * 60.0)   # its cell: 30 min a program
    finish_program(steps[("point2d: n_batches=8", 0)], 60 * 60.0)   # n_batches=8: 60 min
    # overall mean 40 min: n_batches=2 (never trained here) is timed by it
    assert sweep.main([spec_path, "--out", out, "--time_limit", str(35 * 60)]) == 1   # the fake run fails
    err = capsys.readouterr().err
    assert started == [steps[("point2d: n_batches=4", 2)].d], started   # 30 min fits 35
    assert err.count(": not started, ") == 4, err   # n_batches=2 seeds 1, 2 (40 min); n_batches=8 seeds 1, 2 (60)
    assert "sweep: 4 program(s) not started for --time_limit" in err
    assert "point2d: n_batches=8 seed 1: not started, ~60 min at the pace seen and 35 min left" in err
    assert "point2d: n_batches=2 seed 1: not started, ~40 min" in err
    assert os.path.isfile(os.path.join(steps[("point2d: n_batches=2", 0)].d, sweep.DONE))  # reused all the same
    started.clear()
    assert sweep.main([spec_path, "--out", out, "--time_limit", str(45 * 60)]) == 1
    second = [steps[(k, s)].d for k, s in [("point2d: n_batches=2", 1), ("point2d: n_batches=2", 2),
                                            ("point2d: n_batches=4", 2)]]   # the list's order; 60 min does not fit
    assert started == second, started
    capsys.readouterr()
    for bad in ("0", "-5"):
        assert sweep.main([spec_path, "--out", out, "--time_limit", bad]) == 2
        assert capsys.readouterr().err.strip().splitlines()[-1] == \
            f"error: --time_limit must be positive (seconds), got {float(bad):g}"
    assert started == second   # nothing started by the refused commands


@pytest.mark.timeout(120)
def test_untimed_minutes_keeps_a_sweep_never_timed_within_the_time_limit(tmp_path, capsys, monkeypatch):
    """Without a timed program --time_limit starts one; --untimed_minutes is the pace assumed
    then, the pace seen replaces it once a program is timed, and it is refused without
    --time_limit or when not positive."""
    started = []
    monkeypatch.setattr(train, "main", lambda argv: started.append(argv[argv.index("--logdir") + 1]) or 1)
    spec_path = write(tmp_path, "split_seeds = true\n" + BASE + "[grid]\nn_batches = [2, 4]\n")
    out = str(tmp_path / "out")
    steps = sweep.plan(sweep.load_spec(spec_path), out)
    assert sweep.main([spec_path, "--out", out, "--time_limit", "60", "--untimed_minutes", "30"]) == 0
    err = capsys.readouterr().err
    assert started == [] and err.count(": not started, ~30 min at --untimed_minutes and ") == 4, err
    assert sweep.main([spec_path, "--out", out, "--time_limit", str(40 * 60), "--untimed_minutes", "30"]) == 1
    assert len(started) == 4, started   # 30 min fits 40, every program
    started.clear()
    finish_program(steps[0], 50 * 60.0)  # timed now: 50 min, longer than the limit, whatever M says
    assert sweep.main([spec_path, "--out", out, "--time_limit", str(40 * 60), "--untimed_minutes", "30"]) == 0
    assert started == [] and "~50 min at the pace seen" in capsys.readouterr().err
    for argv, why in ((["--untimed_minutes", "30"], "30 without --time_limit"),
                      (["--time_limit", "60", "--untimed_minutes", "0"], "0")):
        assert sweep.main([spec_path, "--out", out] + argv) == 2
        assert capsys.readouterr().err.strip().splitlines()[-1] == \
            f"error: --untimed_minutes needs --time_limit and must be positive (minutes), got {why}"
    assert started == []
