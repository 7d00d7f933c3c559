"""The compiled trainer end to end and the CLI: learning, trace count, resume, bad input."""

import json
import os

import jax
import numpy as np
import pytest

from goaljax import expert, rundir, train, trainer
from goaljax.config import Config, DDPGConfig, EnvConfig, RunConfig
from goaljax.envs import make

SMALL = ["--task", "point2d", "--algo", "her", "--num_envs", "8", "--eval_every", "2", "--eval_episodes", "16",
         "--buffer_episodes", "200", "--n_batches", "4", "--hidden", "32"]


def run_cli(args, capsys):
    code = train.main(args)
    return code, capsys.readouterr().err


@pytest.mark.timeout(600)
def test_fetch_reach_learns_and_iteration_traces_once():
    cfg = Config(EnvConfig(task="fetch_reach", num_envs=16), DDPGConfig(buffer_episodes=1000, n_batches=40),
                 RunConfig(eval_every=5, eval_episodes=64))
    tr = trainer.make_trainer(cfg, make("fetch_reach", "native"))
    c = jax.jit(jax.vmap(tr.init))(jax.random.PRNGKey(0)[None])
    chunk = jax.jit(jax.vmap(tr.chunk))
    before = trainer.TRACE_COUNT["iteration"]
    evals = []
    for _ in range(3):  # 3 chunks × 5 iterations × 16 episodes × 50 steps = 12,000 env steps
        c, m = chunk(c)
        evals.append(float(m["eval_success"][0]))
    assert trainer.TRACE_COUNT["iteration"] == before + 1
    assert int(c.env_steps[0]) == 12_000 and int(c.buffer.size[0]) == 240
    assert max(evals) >= 0.5, evals  # measured 0.72 after 8,000 steps (seed 0)


@pytest.mark.timeout(600)
def test_resume_equals_uninterrupted_run(tmp_path, capsys):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    assert run_cli(SMALL + ["--total_env_steps", "1600", "--logdir", a], capsys)[0] == 0
    assert run_cli(["--resume", a, "--total_env_steps", "3200"], capsys)[0] == 0
    assert run_cli(SMALL + ["--total_env_steps", "3200", "--logdir", b], capsys)[0] == 0
    rows = lambda d: [{k: v for k, v in json.loads(l).items() if k != "wall_s"} for l in open(os.path.join(d, "metrics.jsonl"))]
    ra, rb = rows(a), rows(b)
    assert len(ra) == len(rb) == 4 and ra == rb
    assert {"seed", "env_steps", "success_rate", "queries_used"} <= set(ra[0])
    assert os.listdir(os.path.join(a, "tb"))


@pytest.mark.timeout(600)
def test_best_snapshots_follow_evaluations_and_resume(tmp_path, capsys):
    """best/ keeps each seed's 2 best evaluations (ties: the later); a resume drops what was
    taken after its checkpoint and ends with what an uninterrupted run keeps. The first
    sitting ends by --time_limit: after its first chunk, with a checkpoint."""
    import jax
    import numpy as np

    from goaljax import expert

    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    more = ["--num_seeds", "2", "--keep_best", "2", "--checkpoint_every", "2"]
    code, err = run_cli(SMALL + more + ["--total_env_steps", "4000", "--time_limit", "0.01", "--logdir", a], capsys)
    assert code == 0 and "stopped at 800 env steps/seed" in err and f"--resume {a}" in err
    assert os.listdir(os.path.join(a, "checkpoints")) == ["1"]  # off the --checkpoint_every 2 schedule
    best = lambda d: os.path.join(d, train.BEST)
    # as if killed after a later, better evaluation, and mid-way through another save: both must go
    some = os.path.join(best(a), sorted(os.listdir(best(a)))[0], expert.PARAMS)
    expert.save(os.path.join(best(a), "s0-c9"), expert.read_params(some),
                {"seed": 0, "chunk": 9, "eval_success": 1.0, "wall_s": 0.0})
    os.makedirs(os.path.join(best(a), "s0-c8.tmp"))
    assert run_cli(["--resume", a], capsys)[0] == 0  # the time limit is not inherited: runs to the end
    assert json.load(open(os.path.join(a, "config.json")))["run"]["time_limit"] is None
    assert run_cli(SMALL + more + ["--total_env_steps", "4000", "--logdir", b], capsys)[0] == 0
    assert [json.loads(l) | {"wall_s": 0} for l in open(os.path.join(a, "metrics.jsonl"))] == [
        json.loads(l) | {"wall_s": 0} for l in open(os.path.join(b, "metrics.jsonl"))]
    rows = [json.loads(l) for l in open(os.path.join(b, "metrics.jsonl"))]
    assert len(rows) == 10  # 5 chunks × 2 seeds
    for s in (0, 1):
        evals = [(r["success_rate"], r["chunk"]) for r in rows if r["seed"] == s]
        assert sorted(rundir.snapshots(b)[s]) == sorted(sorted(evals, reverse=True)[:2])
    assert sorted(os.listdir(best(a))) == sorted(os.listdir(best(b)))
    for n in os.listdir(best(b)):
        info = [{k: v for k, v in json.load(open(os.path.join(best(d), n, expert.MANIFEST))).items()
                 if k != "wall_s"} for d in (a, b)]
        assert info[0] == info[1]
        pa, pb = (jax.tree.leaves(expert.read_params(os.path.join(best(d), n, expert.PARAMS))) for d in (a, b))
        assert all(np.array_equal(x, y) for x, y in zip(pa, pb))
    # a snapshot is a loadable expert (--expert PATH), with the run's policy shape
    e = expert.load("point2d", os.path.join(best(b), n), env=make("point2d"))
    dd = json.load(open(os.path.join(b, "config.json")))["ddpg"]
    assert (e.hidden, e.layers, e.clip_obs, e.action_size) == (dd["hidden"], dd["layers"], dd["clip_obs"], 2)
    with pytest.raises(expert.ExpertError, match="trained for 'point2d'"):
        expert.load("fetch_reach", os.path.join(best(b), n))


GOAL_SMALL = ["--task", "point2d", "--algo", "goal", "--expert", "scripted", "--num_envs", "8", "--eval_every", "2",
              "--eval_episodes", "16", "--buffer_episodes", "200", "--n_batches", "4", "--hidden", "32",
              "--imitator_hidden", "32", "--num_dropout_masks", "20", "--imitator_steps", "4", "--query_budget", "3"]


@pytest.mark.timeout(600)
def test_goal_resume_equals_uninterrupted_run(tmp_path, capsys):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    assert run_cli(GOAL_SMALL + ["--total_env_steps", "1600", "--logdir", a], capsys)[0] == 0
    assert run_cli(["--resume", a, "--total_env_steps", "3200"], capsys)[0] == 0
    assert run_cli(GOAL_SMALL + ["--total_env_steps", "3200", "--logdir", b], capsys)[0] == 0
    rows = lambda d, f: [{k: v for k, v in json.loads(l).items() if k != "wall_s"} for l in open(os.path.join(d, f))]
    ra, rb = rows(a, "metrics.jsonl"), rows(b, "metrics.jsonl")
    assert len(ra) == 4 and ra == rb
    assert ra[-1]["queries_used"] == 3 and {"imitation_loss", "q_filter_pass", "conf_queried"} <= set(ra[0])
    qa = rows(a, "queries.jsonl")
    assert len(qa) == 3 and qa == rows(b, "queries.jsonl")


@pytest.mark.timeout(900)
def test_a_batched_budget_and_window_give_the_member_run_alone(tmp_path, capsys):
    """--grid over the query budget and the relabel window (shapes sized for the grid's
    largest, each member masked to its own), under the paced rule, which reads the budget:
    the member with the smallest of both has the metrics and queries of its settings run
    alone (to float rounding), and each member spends its own budget."""
    base = GOAL_SMALL[:-2] + ["--query_rule", "paced", "--max_queries_per_iter", "3", "--total_env_steps", "1600"]
    g, a = str(tmp_path / "g"), str(tmp_path / "a")
    assert run_cli(base + ["--grid", "query_budget=2,6;relabel_window=0.25,1.0", "--logdir", g], capsys)[0] == 0
    assert run_cli(base + ["--query_budget", "2", "--relabel_window", "0.25", "--logdir", a], capsys)[0] == 0
    rows = lambda d, f="metrics.jsonl": [json.loads(ln) for ln in open(os.path.join(d, f))]
    small = {"query_budget": 2.0, "relabel_window": 0.25}
    mine, alone = [r for r in rows(g) if r["grid"] == small], rows(a)
    assert len(mine) == len(alone) == 2
    for x, y in zip(mine, alone):
        for k, v in y.items():
            if k in ("wall_s", "seed"):
                continue
            if isinstance(v, float) and k not in ("success_rate", "train_success"):
                assert x[k] == pytest.approx(v, rel=1e-3, abs=1e-6), k
            else:
                assert x[k] == v, k
    q = [r for r in rows(g, "queries.jsonl") if r["seed"] == mine[0]["seed"]]
    assert [r["env_steps"] for r in q] == [r["env_steps"] for r in rows(a, "queries.jsonl")]
    last = {json.dumps(r["grid"], sort_keys=True): r for r in rows(g)[-4:]}
    used = {k: r["queries_used"] for k, r in last.items()}
    assert all(u <= json.loads(k)["query_budget"] for k, u in used.items()) and max(used.values()) > 2
    owed = lambda w: [r["imitator_loss"] for r in rows(g) if r["grid"] == {"query_budget": 6.0, "relabel_window": w}]
    assert owed(0.25) != owed(1.0)  # the window acted
    cfg = json.load(open(os.path.join(g, "config.json")))
    assert cfg["run"]["grid"] == "query_budget=2,6;relabel_window=0.25,1.0"


@pytest.mark.timeout(600)
def test_num_seeds_run_in_one_program(tmp_path, capsys):
    d = str(tmp_path / "s")
    assert run_cli(SMALL + ["--total_env_steps", "800", "--num_seeds", "3", "--seed", "5", "--logdir", d], capsys)[0] == 0
    rows = [json.loads(l) for l in open(os.path.join(d, "metrics.jsonl"))]
    assert [r["seed"] for r in rows] == [5, 6, 7]
    assert len({r["critic_loss"] for r in rows}) == 3  # different seeds, different runs
    for r in rows:  # where the evaluation's episodes ended: point2d's unit box, success below its threshold
        assert 0.0 <= r["eval_distance"] < 3.0 and "eval_d_pos" not in r
        assert r["success_rate"] < 1.0 or r["eval_distance"] < 0.05
    cfg = json.load(open(os.path.join(d, "config.json")))
    assert cfg["run"]["num_seeds"] == 3 and cfg["resolved"]["physics"] == "jax"
    import mujoco

    assert cfg["resolved"]["mujoco"] == mujoco.__version__ and cfg["resolved"]["jax"] == jax.__version__
    import shutil
    import subprocess

    import goaljax
    import goaljax.envs

    src = os.path.dirname(goaljax.__file__)
    git = lambda *a: subprocess.run(["git", "-C", src, *a], capture_output=True, text=True)
    head = git("rev-parse", "HEAD") if shutil.which("git") else None
    want = head.stdout.strip() if head is not None and head.returncode == 0 else None  # None: no git checkout
    assert cfg["resolved"]["goaljax"] == goaljax.__version__ and cfg["resolved"]["goaljax_commit"] == want
    if want:  # the package's and the envs' tracked files, against that commit
        top = os.path.realpath(git("rev-parse", "--show-toplevel").stdout.strip())
        code = [p for p in (src, os.path.dirname(goaljax.envs.__file__))
                if os.path.commonpath([top, os.path.realpath(p)]) == top]
        st = git("status", "--porcelain", "--untracked-files=no", "--", *code)
        assert cfg["resolved"]["goaljax_modified"] == bool(st.stdout.strip())
    else:
        assert cfg["resolved"]["goaljax_modified"] is None
    if os.path.isfile("/proc/cpuinfo"):  # the CPU XLA compiled for
        info = open("/proc/cpuinfo").read()
        assert cfg["resolved"]["cpu"] in info and cfg["resolved"]["cpu_count"] == os.cpu_count()
        flags = next(l for l in info.splitlines() if l.startswith(("flags", "Features"))).split(":")[1].split()
        assert ("avx2" in flags) == ("avx2" in cfg["resolved"]["cpu_isa"]) and set(cfg["resolved"]["cpu_isa"]) <= set(flags)
    from goaljax import plot

    out = str(tmp_path / "c.png")
    assert plot.main([d, "-o", out]) == 0 and open(out, "rb").read(4) == b"\x89PNG"
    assert plot.main([str(tmp_path / "missing"), "-o", out]) == 2


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="no CPU affinity on this platform")
def test_machine_records_the_cpus_the_process_may_use():
    from goaljax.train import machine

    mine = os.sched_getaffinity(0)
    assert machine()["cpu_usable"] == len(mine) and machine()["cpu_count"] == os.cpu_count()
    os.sched_setaffinity(0, {min(mine)})  # as `taskset -c K` would: this thread only, restored below
    try:
        assert machine()["cpu_usable"] == 1 and machine()["cpu_count"] == os.cpu_count()
    finally:
        os.sched_setaffinity(0, mine)


def test_plot_column_leaves_out_the_seeds_and_runs_that_do_not_log_it(tmp_path, capsys):
    """A reused run from before a column was logged: its seeds without it are left out of that
    column's curve (the others drawn), a run with none is left out in one line, none at all
    is an error; the tables' loader stays strict."""
    from goaljax import plot

    def run(name, rows):
        d = tmp_path / name
        d.mkdir()
        (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        return str(d)

    mixed = run("mixed", [{"seed": 0, "env_steps": 10, "success_rate": 0.0},  # seed 0: before eval_d_pos
                          {"seed": 1, "env_steps": 10, "success_rate": 0.0, "eval_d_pos": 0.04},
                          {"seed": 1, "env_steps": 20, "success_rate": 0.1, "eval_d_pos": 0.03}])
    old = run("old", [{"seed": 0, "env_steps": 10, "success_rate": 0.2}])
    assert plot.load(mixed, "eval_d_pos", skip_missing=True) == [(10, [0.04]), (20, [0.03])]
    assert plot.load(mixed) == [(10, [0.0, 0.0]), (20, [0.1])]
    with pytest.raises(ValueError, match="has no 'eval_d_pos'"):
        plot.load_records(mixed, "eval_d_pos")
    out = str(tmp_path / "d.png")
    assert plot.main([mixed, old, "-o", out, "--column", "eval_d_pos"]) == 0
    assert open(out, "rb").read(4) == b"\x89PNG"
    assert f"{old} logs no 'eval_d_pos'" in capsys.readouterr().err
    assert plot.main([old, "-o", str(tmp_path / "e.png"), "--column", "eval_d_pos"]) == 2
    assert "no run given logs 'eval_d_pos'" in capsys.readouterr().err and not (tmp_path / "e.png").exists()
    assert plot.main([mixed, old, "--labels", "a", "b", "-o", str(tmp_path / "f.png")]) == 0
    assert plot.main([mixed, old, "--labels", "a", "-o", str(tmp_path / "g.png")]) == 2
    assert "--labels gives 1 label(s) for 2 run(s)" in capsys.readouterr().err and not (tmp_path / "g.png").exists()


def test_stop_rule_on_hand_made_histories():
    assert train.held({0: [0.9, 0.85, 0.8], 1: [0.1, 0.8, 0.95, 1.0]}, 0.8, 3)
    assert not train.held({0: [0.9, 0.79, 0.9], 1: [0.9, 0.9, 0.9]}, 0.8, 3)  # seed 0 dipped
    assert not train.held({0: [0.9, 0.9], 1: [0.9, 0.9, 0.9]}, 0.8, 3)  # seed 0: too few evaluations
    assert train.held({0: [0.2, 0.9]}, 0.8, 1) and not train.held({}, 0.8, 1)
    assert train.held({0: [float(np.float32(45) / np.float32(50))]}, 0.9, 1)  # float32 45/50 < 0.9 in float64
    assert not train.held({0: [float(np.float32(44) / np.float32(50))]}, 0.9, 1)


@pytest.mark.timeout(600)
def test_stop_success_ends_with_a_checkpoint_and_resume_can_lift_it(tmp_path, capsys):
    d = str(tmp_path / "stop")
    # threshold 0 holds at every evaluation: the run stops after --stop_evals (2) of its 4 chunks
    code, err = run_cli(SMALL + ["--total_env_steps", "3200", "--checkpoint_every", "5", "--stop_success", "0",
                                 "--stop_evals", "2", "--logdir", d], capsys)
    assert code == 0 and "stopped at 1,600 env steps/seed" in err
    assert sorted(os.listdir(os.path.join(d, "checkpoints"))) == ["2"]  # written at the stop, not at 5
    assert len(open(os.path.join(d, "metrics.jsonl")).readlines()) == 2
    code, err = run_cli(["--resume", d], capsys)  # same rule: nothing to do, nothing written
    assert code == 0 and "already met --stop_success 0.0" in err
    assert len(open(os.path.join(d, "metrics.jsonl")).readlines()) == 2
    assert run_cli(["--resume", d, "--stop_success", "off"], capsys)[0] == 0
    assert [json.loads(l)["chunk"] for l in open(os.path.join(d, "metrics.jsonl"))] == [1, 2, 3, 4]
    assert json.load(open(os.path.join(d, "config.json")))["run"]["stop_success"] == "off"


def test_plot_summary_steps_to_threshold(tmp_path, capsys):
    from goaljax import plot

    def run(name, curves, queries=None):
        d = tmp_path / name
        d.mkdir()
        with open(d / "metrics.jsonl", "w") as f:
            for seed, ys in enumerate(curves):
                for i, y in enumerate(ys):
                    r = {"seed": seed, "env_steps": 100 * (i + 1), "success_rate": y}
                    if queries is not None:
                        r["queries_used"] = queries[seed]
                    f.write(json.dumps(r) + "\n")
        return str(d)

    base = run("her", [[0.1, 0.5, 0.8, 0.9], [0.1, 0.2, 0.6, 0.95]])
    # 0.7999999523 is 0.8 in float32: counts as reached
    fast = run("goal", [[0.3, 0.7999999523162842, 0.9, 0.9], [0.2, 0.6, 0.9, 1.0]], queries=[20, 19])
    assert plot.main([base, fast, "--summary", "0.8"]) == 0
    out = capsys.readouterr().out.splitlines()
    # her: seeds at 300 / 400; mean (0.1, 0.35, 0.7, 0.925) first >= 0.8 at 400
    assert out[2] == "| her | 2 | 300 / 400 | 400 | 1.00 | (400) 0.90 / 0.95 | — |"
    # goal: seeds at 200 / 300; mean (0.25, 0.7, 0.9, 0.95) at 300 -> 0.75 of her's
    assert out[3] == "| goal | 2 | 200 / 300 | 300 | 0.75 | (400) 0.90 / 1.00 | 20 / 19 |"
    slow = run("slow", [[0.1, 0.2, 0.3, 0.4]])
    assert plot.main([base, slow, "--summary", "0.8"]) == 0
    assert capsys.readouterr().out.splitlines()[3] == "| slow | 1 | not by 400 | not by 400 | — | (400) 0.40 | — |"
    assert plot.main([base, "--summary", "80"]) == 2
    assert "must be a success rate in [0, 1]" in capsys.readouterr().err


@pytest.mark.parametrize("args, msg", [
    (["--task", "fetch_pusj"], "unknown task 'fetch_pusj'; valid: fetch_reach"),
    (["--algo", "sac"], "unknown algo 'sac'; valid: goal, her, ddpg, ddpg_demo, goalgail, dqfd"),
    (["--algo", "goalgail", "--gail_reward", "wgan"],
     "unknown gail_reward 'wgan'; valid: negative, gail, airl, normalized"),
    (["--algo", "goalgail", "--gail_input", "obs"], "unknown gail_input 'obs'; valid: next_obs, action"),
    (["--algo", "goalgail", "--gail_reward_clip", "-1"], "--gail_reward_clip must be a number >= 0 or 'off'"),
    (["--algo", "goalgail", "--no-demo_in_batch"], "--no-demo_in_batch is ddpg_demo's option"),
    (["--algo", "dqfd", "--nstep", "0"], "--nstep must be positive, got 0"),
    (["--grid", "imitator_epochs=5,10"], "--grid: imitator_epochs cannot be batched (it is not a number read only "
     "inside the compiled graph); batchable: lambda2, q_filter_eta, query_threshold, demo_noise_prob, "
     "demo_noise_std, query_budget, relabel_window"),
    (["--grid", "query_budget=5,7.5"], "--grid: query_budget takes whole numbers, got 7.5"),
    (["--grid", "relabel_window=0.5,1.5"], "--relabel_window must be in (0, 1] (a fraction of H), got 1.5"),
    (["--grid", "lambda2"], "--grid must be FLAG=V1,V2[;FLAG=...], got 'lambda2'"),
    (["--grid", "lambda2=a,b"], "--grid: lambda2 takes numbers, got 'a,b'"),
    (["--grid", "lambda2=1,2", "--algo", "her"], "--grid: lambda2 is not used by --algo her (used by: goal)"),
    (["--grid", "demo_noise_prob=0.1,2"], "--demo_noise_prob must be in [0, 1], got 2.0"),
    (["--algo", "dqfd", "--per_beta", "2"], "--per_beta must be in [0, 1], got 2.0"),
    (["--confidence", "ensemble"], "unknown confidence 'ensemble'; valid: bayesian, quantile, none"),
    (["--q_filter_eta", "big"], "--q_filter_eta must be a number >= 0 or 'off', got 'big'"),
    (["--q_filter_form", "minus"], "unknown q_filter_form 'minus'; valid: text, printed"),
    (["--relabel_window", "0"], "--relabel_window must be in (0, 1] (a fraction of H), got 0.0"),
    (["--query_budget", "-1"], "--query_budget must be >= 0, got -1"),
    (["--query_rule", "pacd"], "unknown query_rule 'pacd'; valid: absolute, recent_quantile, paced"),
    (["--query_rule", "paced", "--query_spread", "0"], "--query_spread must be positive, got 0"),
    (["--query_score", "abs"], "unknown query_score 'abs'; valid: raw, relative"),
    (["--demo_noise_prob", "2"], "--demo_noise_prob must be in [0, 1], got 2.0"),
    (["--task", "hand_cube"], "unknown task 'hand_cube'"),
    (["--expert", "/nonexistent/expert"], "--algo goal needs a demonstrator: fetch_reach: no expert at /nonexistent/expert"),
    (["--physics", "bullet"], "unknown physics 'bullet'; valid: auto, mjx, native"),
    (["--num_envs", "0"], "--num_envs must be positive, got 0"),
    (["--total_env_steps", "-5"], "--total_env_steps must be positive, got -5"),
    (["--random_eps", "-0.1"], "--random_eps must be in [0, 1], got -0.1"),
    (["--actor_lr", "-1"], "--actor_lr must be positive, got -1.0"),
    (["--noise_eps", "-0.2"], "--noise_eps must be >= 0, got -0.2"),
    (["--stop_success", "high"], "--stop_success must be a number in [0, 1] or 'off', got 'high'"),
    (["--stop_success", "1.5"], "--stop_success must be a number in [0, 1] or 'off', got '1.5'"),
    (["--stop_evals", "0"], "--stop_evals must be positive, got 0"),
    (["--time_limit", "0"], "--time_limit must be positive (seconds), got 0.0"),
    (["--keep_best", "-1"], "--keep_best must be >= 0, got -1"),
    (["--goal_demo_rows", "256"], "--goal_demo_rows (256) must be smaller than --batch_size (256)"),
    (["--task", "fetch_push", "--algo", "ddpg_demo", "--batch_size", "128"],
     "--demo_batch (128) must be smaller than --batch_size (128): the demo rows are part of each minibatch"),
])
@pytest.mark.timeout(120)  # each case must fail before compiling anything
def test_bad_input_one_line(args, msg, capsys, tmp_path):
    assert_one_line_error(args, msg, capsys, tmp_path)


def assert_one_line_error(args, msg, capsys, tmp_path):
    code, err = run_cli(args + ["--logdir", str(tmp_path / "x")], capsys)
    assert code == 2 and err.strip().startswith(f"error: {msg}") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()  # nothing written


@pytest.mark.parametrize("args, msg", [
    (["--task", "fetch_slide", "--algo", "goal"],
     "--algo goal needs a demonstrator: no expert shipped for task 'fetch_slide' (shipped: none); "
     "options: --expert scripted, --expert PATH, --algo her"),
    (["--task", "hand_block", "--expert", "shipped"], "--algo goal needs a demonstrator: no expert shipped for "
     "task 'hand_block' (shipped: none); options: --expert mpc (GoAL), --expert PATH, --algo her"),
    (["--task", "fetch_slide", "--algo", "ddpg_demo"],
     "--algo ddpg_demo needs a demonstrator: no expert shipped for task 'fetch_slide'"),
    (["--task", "fetch_push", "--algo", "goalgail"],
     "--algo goalgail needs a demonstrator: no expert shipped for task 'fetch_push'"),
    (["--task", "fetch_push", "--algo", "dqfd"],
     "--algo dqfd needs a demonstrator: no expert shipped for task 'fetch_push'"),
])
@pytest.mark.timeout(120)
def test_missing_expert_one_line(args, msg, capsys, tmp_path, monkeypatch):
    # Which experts ship changes as they are trained: point the package at an empty expert dir.
    monkeypatch.setattr(expert, "EXPERT_DIR", str(tmp_path / "no_experts"))
    assert_one_line_error(args, msg, capsys, tmp_path)


def test_resume_errors(tmp_path, capsys):
    code, err = run_cli(["--resume", str(tmp_path / "nope")], capsys)
    assert code == 2 and "no config.json there" in err and len(err.strip().splitlines()) == 1
    d = tmp_path / "corrupt"
    d.mkdir()
    (d / "config.json").write_text("{not json")
    code, err = run_cli(["--resume", str(d)], capsys)
    assert code == 2 and "config.json is unreadable or corrupt" in err
    d2 = tmp_path / "nockpt"
    d2.mkdir()
    (d2 / "config.json").write_text(json.dumps(Config().to_dict()))
    code, err = run_cli(["--resume", str(d2)], capsys)
    assert code == 2 and "no checkpoint in" in err


@pytest.mark.timeout(600)
def test_corrupt_checkpoint_and_existing_logdir(tmp_path, capsys):
    d = str(tmp_path / "run")
    assert run_cli(SMALL + ["--total_env_steps", "800", "--logdir", d], capsys)[0] == 0
    metrics = open(os.path.join(d, "metrics.jsonl")).read()
    code, err = run_cli(SMALL + ["--total_env_steps", "800", "--logdir", d], capsys)
    assert code == 2 and "already holds a run; pass --resume" in err
    assert open(os.path.join(d, "metrics.jsonl")).read() == metrics  # not overwritten
    # a resume takes the run's settings: repeating them is fine (nothing left to do), changing one is an error
    code, err = run_cli(["--resume", d] + SMALL + ["--total_env_steps", "800", "--keep_best", "1"], capsys)
    assert code == 0 and "already at 800 env steps/seed" in err
    for flag, msg in ((["--batch_size", "64"], "--batch_size 64 differs from the run's 256 (config.json)"),
                      (["--no-pgs"], "--pgs False differs from the run's True"),
                      (["--logdir", str(tmp_path / "other")], "drop --logdir")):
        code, err = run_cli(["--resume", d] + flag, capsys)
        assert code == 2 and msg in err and len(err.strip().splitlines()) == 1, err
    with pytest.raises(SystemExit):  # no abbreviations (which flags were given is read off argv exactly)
        train.main(["--resume", d, "--total", "1600"])
    assert "unrecognized arguments: --total" in capsys.readouterr().err
    assert open(os.path.join(d, "metrics.jsonl")).read() == metrics
    ck = os.path.join(d, "checkpoints", "1")
    for root, _, files in os.walk(ck):
        for f in files:
            if os.path.getsize(os.path.join(root, f)) > 0:
                open(os.path.join(root, f), "wb").write(b"garbage")
    code, err = run_cli(["--resume", d, "--total_env_steps", "1600"], capsys)
    assert code == 2 and "checkpoint 1 is unreadable" in err and len(err.strip().splitlines()) == 1
    assert open(os.path.join(d, "metrics.jsonl")).read() == metrics


def test_unwritable_logdir(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    code, err = run_cli(SMALL + ["--logdir", str(f / "sub")], capsys)
    assert code == 2 and "is not writable" in err


@pytest.mark.timeout(600)
def test_nan_loss_stops_and_keeps_last_checkpoint(tmp_path, capsys, monkeypatch):
    d = str(tmp_path / "nan")
    assert run_cli(SMALL + ["--total_env_steps", "800", "--logdir", d], capsys)[0] == 0
    from goaljax import ddpg

    monkeypatch.setattr(ddpg, "td_target", lambda r, q, gamma, clip=None: r * np.nan)
    code, err = run_cli(["--resume", d, "--total_env_steps", "1600"], capsys)
    assert code == 1 and "non-finite loss" in err and "last good checkpoint is kept" in err
    assert sorted(os.listdir(os.path.join(d, "checkpoints"))) == ["1"]
    assert len(open(os.path.join(d, "metrics.jsonl")).readlines()) == 1


@pytest.mark.timeout(600)
def test_goal_split_reports_the_held_out_half(tmp_path, capsys):
    d = str(tmp_path / "split")
    assert run_cli(SMALL + ["--total_env_steps", "800", "--goal_split", "x", "--logdir", d], capsys)[0] == 0
    row = json.loads(open(os.path.join(d, "metrics.jsonl")).readline())
    assert 0.0 <= row["success_unseen"] <= 1.0 and 0.0 <= row["success_rate"] <= 1.0
    code, err = run_cli(SMALL + ["--goal_split", "y", "--logdir", str(tmp_path / "bad")], capsys)
    assert code == 2 and "unknown goal_split 'y'; valid: none, x" in err
