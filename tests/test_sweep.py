"""``python -m goaljax.sweep``: bad specs fail in one line before anything runs; a sweep runs
every cell, tabulates mean ± SD over seeds, and a finished sweep rerun does no work."""

import json
import os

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
    ("[metric]\nkind = \"best\"\n", "metric.kind 'best': valid are final_success, steps_to, convergence"),
    ("colour = 1\n", "unknown key 'colour'"),
    ("[paper]\n\"point2d: n_batches=9\" = 0.5\n[grid]\nn_batches = [2]\n", "paper key 'point2d: n_batches=9' names no cell"),
])
def test_bad_spec_is_one_line_and_writes_nothing(tmp_path, capsys, extra, msg):
    out = tmp_path / "out"
    spec = write(tmp_path, extra + BASE if not extra.startswith("[") else BASE + extra)
    assert sweep.main([spec, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.timeout(600)
def test_sweep_runs_every_cell_tabulates_and_a_rerun_does_no_work(tmp_path, capsys, monkeypatch):
    spec = write(tmp_path, BASE + "[grid]\nn_batches = [2, 4]\n[metric]\nkind = \"final_success\"\n"
                 "[paper]\n\"point2d: n_batches=4\" = 0.5\n")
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
    # a finished sweep rerun trains nothing and writes the same table
    monkeypatch.setattr(train, "main", lambda argv: pytest.fail(f"trained again: {argv}"))
    assert sweep.main([spec, "--out", out]) == 0
    assert "2 cells (2 done, 0 to run)" in capsys.readouterr().err
    assert open(os.path.join(out, "table.md")).read() == table


def test_metrics_of_a_seed_by_hand():
    rows = [(100, 0.1), (200, 0.85), (300, 0.7), (400, 0.9), (500, 0.95), (600, 0.9)]
    assert sweep.seed_value(rows, "final_success", 0) == 0.9
    assert sweep.seed_value(rows, "steps_to", 0.8) == 200
    # final = mean of the last 3 = 0.9167; 0.95 x that = 0.8708: from 400 on every eval is above it
    assert sweep.seed_value(rows, "convergence", 0.95) == 400
    assert sweep.seed_value(rows, "steps_to", 0.99) is None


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
