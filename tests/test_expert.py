"""Frozen experts: loading, the pure policy, errors, the noisy demonstrator."""

import dataclasses
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from goaljax import expert as ex
from goaljax.envs.point2d import Point2D


def _numpy_actor(params, obs, goal, clip_obs=200.0, norm_clip=5.0):
    no = np.clip((np.clip(obs, -clip_obs, clip_obs) - params["o_mean"]) / params["o_std"], -norm_clip, norm_clip)
    ng = np.clip((np.clip(goal, -clip_obs, clip_obs) - params["g_mean"]) / params["g_std"], -norm_clip, norm_clip)
    x = np.concatenate([no, ng], -1)
    layers = params["actor"]["params"]["MLP_0"]
    n = len(layers)
    for i in range(n):
        d = layers[f"Dense_{i}"]
        x = x @ np.asarray(d["kernel"]) + np.asarray(d["bias"])
        if i < n - 1:
            x = np.maximum(x, 0)
    return np.tanh(x)


def _tiny_expert_dir(tmp_path, task="point2d"):
    from goaljax.nets import Actor

    env = Point2D()
    actor = Actor(8, 2, env.action_size)
    p = actor.init(jax.random.PRNGKey(3), jnp.zeros((1, 2)), jnp.zeros((1, 2)))
    params = {"actor": jax.tree.map(np.asarray, p), "o_mean": np.array([0.1, -0.2], np.float32),
              "o_std": np.array([0.5, 2.0], np.float32), "g_mean": np.zeros(2, np.float32),
              "g_std": np.full(2, 0.3, np.float32)}
    man = {"task": task, "algo": "her", "obs_size": 2, "goal_size": 2, "action_size": 2,
           "architecture": {"hidden": 8, "layers": 2}, "clip_obs": 200.0, "norm_clip": 5.0,
           "success": {"rate": 0.0, "episodes": 0, "physics": "jax", "model": "analytic"},
           "trained_env_steps": 0, "seed": 0}
    d = str(tmp_path / "tiny")
    ex.save(d, params, man)
    return d, params


def test_saved_expert_matches_numpy_actor(tmp_path):
    d, params = _tiny_expert_dir(tmp_path)
    e = ex.load("point2d", d, env=Point2D())
    obs = np.random.default_rng(0).normal(size=(16, 2)).astype(np.float32) * 3
    goal = np.random.default_rng(1).uniform(-1, 1, size=(16, 2)).astype(np.float32)
    got = np.asarray(jax.jit(jax.vmap(e))(obs, goal))
    np.testing.assert_allclose(got, _numpy_actor(params, obs, goal), atol=1e-5)
    np.testing.assert_allclose(np.asarray(e.apply(e.params, obs, goal)), got, atol=1e-6)


def test_save_overwrites_atomically(tmp_path):
    d, _ = _tiny_expert_dir(tmp_path)
    d2, _ = _tiny_expert_dir(tmp_path)  # same path again: replaced, no .tmp/.old left behind
    assert d == d2 and sorted(os.listdir(tmp_path)) == ["tiny"]


def test_shipped_experts_load_and_report_success():
    from goaljax.envs import list_tasks

    shipped = ex.available()
    assert shipped == sorted(list_tasks())  # every task ships one (the parametrized test below runs them all)
    for t in shipped:
        m = json.load(open(os.path.join(ex.shipped_path(t), ex.MANIFEST)))
        for k in ("algo", "trained_env_steps", "seed", "train_wall_s", "physics", "model", "command", "success"):
            assert k in m, (t, k)
        assert m["success"]["episodes"] >= 1000
        size = sum(os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(ex.shipped_path(t)) for f in fs)
        assert size < 5e6, (t, size)


@pytest.mark.timeout(120)
def test_a_built_package_ships_every_expert_file(tmp_path):
    """A non-editable install gets every shipped expert: setuptools' build_py (what a wheel
    holds) copies each file of goaljax/experts/ beside the package code."""
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    src, lib = tmp_path / "src", tmp_path / "lib"  # a clean copy: an editable install's egg-info lists files too
    skip = shutil.ignore_patterns("__pycache__", "*.egg-info")
    for d in ("goaljax", "envs"):
        shutil.copytree(os.path.join(root, d), src / d, ignore=skip)
    for f in ("setup.py", "pyproject.toml", "README.md"):
        shutil.copy(os.path.join(root, f), src / f)
    out = subprocess.run([sys.executable, "setup.py", "build_py", "--build-lib", str(lib)], cwd=src,
                         capture_output=True, text=True, timeout=100)
    assert out.returncode == 0, out.stderr[-2000:]
    built = {os.path.relpath(os.path.join(r, f), lib) for r, _, fs in os.walk(lib) for f in fs}
    experts = os.path.join(root, "goaljax", "experts")
    shipped = {os.path.relpath(os.path.join(r, f), root) for r, _, fs in os.walk(experts) for f in fs
               if "__pycache__" not in r}
    assert len(shipped) > 9 and shipped <= built, sorted(shipped - built)[:5]
    for mod in ("goaljax/train.py", "goaljax/envs/fetch.py", "goaljax/envs/hand_reach_demo.npz"):
        assert mod in built, mod


@pytest.mark.timeout(600)
@pytest.mark.parametrize("task", ["fetch_reach", "fetch_push", "fetch_pick_place", "fetch_slide", "hand_reach",
                                  "hand_block", "hand_egg", "hand_pen", "point2d"])
def test_shipped_expert_matches_its_manifest(task, native_envs):
    """Each shipped expert, run in the graph on 64 fresh goals, succeeds as often as its
    manifest says (1000 goals) within 3.5 binomial SDs at 64 episodes (p taken in
    [0.01, 0.99]) plus 0.02: 0.06 for a 1.000 expert, 0.19 at 0.5, 0.04 at 0.002, so a
    broken copy of a good expert fails."""
    env = native_envs(task)
    m = json.load(open(os.path.join(ex.shipped_path(task), ex.MANIFEST)))
    p = m["success"]["rate"]
    tol = 3.5 * np.sqrt(np.clip(p, 0.01, 0.99) * (1 - np.clip(p, 0.01, 0.99)) / 64) + 0.02
    rate = ex.success_rate(env, ex.load(task, env=env), 64, seed=777)
    assert abs(rate - p) < tol, (task, rate, p, tol)


def test_reach_expert_succeeds_in_graph(native_envs):
    env = native_envs("fetch_reach")
    e = ex.load("fetch_reach", env=env)
    rate = ex.success_rate(env, e, 64, seed=123)
    assert rate >= 0.95, rate


def test_point2d_scripted_solves_it():
    assert ex.success_rate(Point2D(), ex.resolve("point2d", "scripted"), 200, seed=1) == 1.0


def test_missing_expert_errors(tmp_path, monkeypatch):
    monkeypatch.setattr(ex, "EXPERT_DIR", str(tmp_path / "none"))
    with pytest.raises(ex.ExpertError, match=r"no expert shipped for task 'fetch_slide'.*--expert scripted.*--algo her"):
        ex.load("fetch_slide")
    with pytest.raises(ex.ExpertError, match=r"fetch_reach: no expert at .*manifest.json missing"):
        ex.load("fetch_reach", str(tmp_path))
    with pytest.raises(ex.ExpertError, match="no scripted controller"):
        ex.resolve("hand_block", "scripted")


def test_corrupt_or_incompatible_expert_errors(tmp_path):
    d, _ = _tiny_expert_dir(tmp_path)
    with pytest.raises(ex.ExpertError, match=r"trained for 'point2d', not 'fetch_reach'"):
        ex.load("fetch_reach", d)

    class Wide(Point2D):
        observation_size = 3

    with pytest.raises(ex.ExpertError, match="sizes"):
        ex.load("point2d", d, env=Wide())
    bad = str(tmp_path / "bad")
    shutil.copytree(d, bad)
    for root, _, files in os.walk(os.path.join(bad, ex.PARAMS)):
        for f in files:
            open(os.path.join(root, f), "wb").write(b"garbage")
    with pytest.raises(ex.ExpertError, match=r"point2d: expert checkpoint .*bad/params is unreadable or corrupt"):
        ex.load("point2d", bad)
    open(os.path.join(bad, ex.MANIFEST), "w").write("{not json")
    with pytest.raises(ex.ExpertError, match=r"point2d: expert manifest .* is corrupt"):
        ex.load("point2d", bad)


def test_noisy_demonstrator():
    base = lambda o, g: jnp.zeros(o.shape[:-1] + (4,))
    o = jnp.zeros((20000, 3))
    key = jax.random.PRNGKey(0)
    assert np.all(np.asarray(ex.noisy(base, 0.0, 0.03)(o, o, key)) == 0)
    u = np.asarray(jax.jit(ex.noisy(base, 0.2, 0.03))(o, o, key))
    hit = np.any(u != 0, axis=-1)
    assert abs(hit.mean() - 0.2) < 0.015
    assert abs(u[hit].std() - 0.03) < 0.002
    np.testing.assert_array_equal(u, np.asarray(jax.jit(ex.noisy(base, 0.2, 0.03))(o, o, key)))  # seeded
    assert not np.array_equal(u, np.asarray(ex.noisy(base, 0.2, 0.03)(o, o, jax.random.PRNGKey(1))))
    with pytest.raises(ValueError, match=r"probability must be in \[0, 1\]"):
        ex.noisy(base, 1.5, 0.03)


def test_cli_eval_and_errors(capsys):
    assert ex.main(["eval", "point2d", "--expert", "scripted", "--episodes", "50"]) == 0
    assert "success 1.0000 over 50" in capsys.readouterr().out
    assert ex.main(["eval", "nope"]) == 2
    assert "unknown task 'nope'" in capsys.readouterr().err


@pytest.mark.timeout(600)
def test_export_from_a_run_and_never_replace_a_better_expert(tmp_path, capsys):
    from goaljax import train

    run = str(tmp_path / "run")
    assert train.main(["--task", "point2d", "--algo", "her", "--num_envs", "8", "--eval_every", "2",
                       "--eval_episodes", "16", "--buffer_episodes", "200", "--n_batches", "4", "--hidden", "32",
                       "--num_seeds", "2", "--total_env_steps", "1600", "--logdir", run]) == 0
    out = str(tmp_path / "exp")
    man = ex.export(run, out, episodes=50, select_episodes=50)  # the last checkpoint (chunk 2)
    assert man["task"] == "point2d" and man["seed"] in (0, 1) and man["trained_env_steps"] == 1600
    e = ex.load("point2d", out)
    assert e.hidden == 32 and e.manifest["success"]["episodes"] == 50
    # export's scorer (compiled once, parameters as an argument) gives success_rate's number ...
    from goaljax.envs import make
    env = make("point2d")
    assert man["success"]["rate"] == ex.success_rate(env, e, 50, seed=20_000)
    # ... and both count what a NumPy rollout of the exported actor on the same goals counts
    # (point2d: p <- clip(p + 0.05 clip(a, -1, 1), -1, 1), success ||p - g|| < 0.05 after H steps)
    goals = np.asarray(jax.vmap(env.reset)(jax.random.split(jax.random.split(jax.random.PRNGKey(20_000))[1],
                                                            50)).desired_goal)
    params = jax.tree.map(np.asarray, e.params)
    p = np.zeros((50, 2), np.float32)
    for _ in range(env.episode_length):
        p = np.clip(p + np.float32(0.05) * np.clip(_numpy_actor(params, p, goals), -1, 1), -1, 1).astype(np.float32)
    final = ex.final_states(env, e, jax.random.split(jax.random.PRNGKey(20_000))[1], 50)
    np.testing.assert_allclose(np.asarray(final.achieved_goal), p, atol=1e-4)  # the same episodes
    by_numpy = float((np.linalg.norm(p - goals, axis=-1) < 0.05).mean())
    assert abs(man["success"]["rate"] - by_numpy) <= 1 / 50, (man["success"]["rate"], by_numpy)
    # an expert that measured better is kept unless forced
    mp = os.path.join(out, ex.MANIFEST)
    m = json.load(open(mp))
    m["success"]["rate"] = 2.0
    json.dump(m, open(mp, "w"))
    man = ex.export(run, out, episodes=50, select_episodes=50, seed=0)
    assert json.load(open(mp))["success"]["rate"] == 2.0 and "kept the expert" in capsys.readouterr().err
    assert man["kept_previous"] == 2.0
    ex.export(run, out, episodes=50, select_episodes=50, seed=0, force=True)
    assert json.load(open(mp))["success"]["rate"] <= 1.0
    with pytest.raises(ex.ExpertError, match="no checkpoint 99"):
        ex.export(run, out, step=99)
    m = ex.export(run, str(tmp_path / "best"), episodes=50, select_episodes=50, step="best")
    # per seed: checkpoints 1 and 2, snapshots of chunks 1 and 2, and one weight average (the
    # average of all candidates is the same chunks {1, 2} as that of the checkpoints: not scored twice)
    sel = m["seed_selection"]["success"]
    assert len(sel) == 10, sel
    for s in (0, 1):
        for c in (1, 2):  # a snapshot holds the same policy as the checkpoint of its chunk: same score
            snap = [v for k, v in sel.items() if k.startswith(f"snapshot {c} seed {s} ")]
            assert snap == [sel[f"checkpoint {c} seed {s}"]]
    first_best = next(k for k, v in sel.items() if v == max(sel.values()))  # ties keep the first scored
    assert first_best.endswith(f"seed {m['seed']}")
    if first_best.startswith("checkpoint"):
        assert m["checkpoint"] == int(first_best.split()[1])
    else:
        assert first_best.startswith("average of checkpoints") and m["checkpoint"] == "average of chunks 1, 2"

    # the average is the elementwise mean of the two checkpoints' policies (a NumPy reference)
    def exported(c):
        ex.export(run, str(tmp_path / f"c{c}"), episodes=50, select_episodes=50, step=c, seed=0)
        return ex.load("point2d", str(tmp_path / f"c{c}"))

    e1, e2 = exported(1), exported(2)
    assert not all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(e1.params), jax.tree.leaves(e2.params)))
    mean = jax.tree.map(lambda a, b: ((np.asarray(a, np.float64) + np.asarray(b, np.float64)) / 2)
                        .astype(np.float32), e1.params, e2.params)
    got = ex.average_params([e1.params, e2.params])
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a, b), got, mean)
    avg = dataclasses.replace(e1, params=mean)
    assert sel["average of checkpoints (chunks 1, 2) seed 0"] == ex.success_rate(make("point2d"), avg, 50,
                                                                                   seed=10_000)


@pytest.mark.timeout(400)
def test_export_from_a_ddpg_demo_run(tmp_path):
    """A DDPG+Demo run's carry wraps the DDPG carry: export takes its policy (the
    checkpoint's actor and normalizers) and records the algorithm."""
    import orbax.checkpoint as ocp

    from goaljax import train

    run = str(tmp_path / "demo")
    assert train.main(["--task", "point2d", "--algo", "ddpg_demo", "--expert", "scripted", "--num_demos", "8",
                       "--demo_batch", "8", "--num_envs", "8", "--eval_every", "2", "--eval_episodes", "16",
                       "--buffer_episodes", "200", "--n_batches", "4", "--batch_size", "32", "--hidden", "32",
                       "--total_env_steps", "800", "--logdir", run]) == 0
    man = ex.export(run, str(tmp_path / "exp"), episodes=50, select_episodes=50)
    assert man["algo"] == "ddpg_demo" and man["config"]["goal"]["expert"] == "scripted"
    e = ex.load("point2d", str(tmp_path / "exp"))
    mngr = ocp.CheckpointManager(os.path.join(run, train.CKPT))
    raw = mngr.restore(mngr.latest_step(), args=ocp.args.Composite(carry=ocp.args.StandardRestore()))["carry"]
    mngr.close()
    actor = jax.tree.map(lambda x: np.asarray(x)[0], raw["base"]["params"]["actor"])  # seed 0 of the saved carry
    jax.tree.map(np.testing.assert_array_equal, jax.tree.leaves(e.params["actor"]), jax.tree.leaves(actor))
