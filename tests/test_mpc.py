"""The model-predictive hand demonstrator: its cost, its demo files, their resumption."""

import dataclasses

import numpy as np
import pytest

from goaljax import demofile, mpc

TINY = mpc.MPCConfig(samples=3, horizon=2)  # a whole 100-step episode in about a second


@pytest.fixture(scope="module")
def block():
    from goaljax.envs import make

    return make("hand_block", "native", model="reference", num_threads=1)


def test_cost_linear_and_end_weight_by_hand(block):
    p = mpc.Planner(block, mpc.MPCConfig(drop=100.0))
    goal = np.array([1.0, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0])
    half = np.cos(0.25), np.sin(0.25)  # a 0.5 rad turn about x
    obj = np.zeros((2, 2, 7))
    obj[0, 0] = [1.0, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0]  # on the goal
    obj[0, 1] = [1.0, 0.02, 0.2, half[0], half[1], 0.0, 0.0]  # 2 cm off, 0.5 rad off
    obj[1, 0] = [1.0, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0]  # 15 cm below, dropped (z < 8 cm)
    obj[1, 1] = obj[0, 0]
    c = p.cost(obj, goal, end=30.0)
    # pos_scale 0 is the task's threshold (1 cm), rot_scale 0.1 rad; the last step x30
    assert c[0] == pytest.approx(0.0 + 30 * (2.0 + 5.0), rel=1e-6)
    assert c[1] == pytest.approx(15.0 + 100.0 + 0.0, rel=1e-6)
    assert p.cost(obj, goal)[0] == pytest.approx(3 * 7.0, rel=1e-6)  # not the episode's end: terminal 3
    worse = mpc.Planner(block, mpc.MPCConfig(drop=100.0, cost="max"))  # the larger of 2 (cm) and 5 (0.1 rad)
    assert worse.cost(obj, goal, end=30.0)[0] == pytest.approx(30 * 5.0, rel=1e-6)


def test_bad_settings_fail_in_one_line(block):
    for cfg, word in [(dataclasses.replace(TINY, samples=0), "--samples"),
                      (dataclasses.replace(TINY, plan_timestep=0.03), "--plan_timestep"),
                      (dataclasses.replace(TINY, knots=2), "--knots 0"),
                      (dataclasses.replace(TINY, noise_knots=1), "--noise_knots"),
                      (dataclasses.replace(TINY, cost="cubic"), "--cost")]:
        with pytest.raises(mpc.MPCError, match=word) as e:
            mpc.check(cfg, block)
        assert "\n" not in str(e.value)
    from goaljax.envs import make

    with pytest.raises(mpc.MPCError, match="hand_block, hand_egg, hand_pen"):
        mpc.check(TINY, make("fetch_reach", "native"))


def test_knotted_noise_is_linear_between_its_knots(block):
    """noise_knots 3 over a 5-step plan: knots at steps 0, 2, 4 drawn as the rng draws
    (samples, 3, nu), the steps between them their midpoints; a plan shorter than the
    knots gets one knot per step; 0 keeps independent per-step noise (the same draws)."""
    p = mpc.Planner(block, mpc.MPCConfig(samples=4, horizon=5, noise_knots=3))
    z = np.random.default_rng(7).normal(0.0, 0.25, (4, 3, p.nu))
    n = p.noise(np.random.default_rng(7), 5)
    np.testing.assert_allclose(n[:, [0, 2, 4]], z, rtol=0, atol=1e-15)
    np.testing.assert_allclose(n[:, 1], (z[:, 0] + z[:, 1]) / 2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(n[:, 3], (z[:, 1] + z[:, 2]) / 2, rtol=0, atol=1e-15)
    short = p.noise(np.random.default_rng(7), 2)
    np.testing.assert_array_equal(short, np.random.default_rng(7).normal(0.0, 0.25, (4, 2, p.nu)))
    plain = mpc.Planner(block, mpc.MPCConfig(samples=4, horizon=5, noise_knots=0)).noise(np.random.default_rng(7), 5)
    np.testing.assert_array_equal(plain, np.random.default_rng(7).normal(0.0, 0.25, (4, 5, p.nu)))


def test_executed_plan_is_the_envs_own_episode(block):
    """The planner executes on MuJoCo C; the recorded episode is the jitted env's replay of
    its actions: the two end in the same object pose, bit for bit (float32)."""
    import jax

    p = mpc.Planner(block, TINY)
    s0 = jax.jit(block.reset)(jax.random.PRNGKey(3))
    ep, secs, tries = mpc.demo_from(p, mpc.replayer(block), s0, np.random.default_rng(0))
    q = p.exec_data.qpos[p.obj_q: p.obj_q + 7].astype(np.float32)
    np.testing.assert_array_equal(ep["ag"][-1], q)
    np.testing.assert_array_equal(ep["obs"][0], np.asarray(s0.obs))
    assert ep["ok"] == float(p.met(q, np.asarray(s0.desired_goal))) and tries == 1
    assert ep["u"].shape == (100, 20) and np.abs(ep["u"]).max() <= 1.0
    assert not np.allclose(ep["u"], 0.0)  # it planned something


def test_fixed_candidates_are_rolled_out_beside_the_nominal(block):
    """A planner's ``candidates`` replace random samples 1..L with the plans it returns,
    over the window being planned; the other samples stay random."""
    import jax

    seen = []

    class Spy(mpc.Planner):
        def candidates(self, t_env, k):
            return np.full((1, k, self.nu), 0.5) if t_env % 2 else None

    p = Spy(block, dataclasses.replace(TINY, samples=4))
    roll = p.runner.rollout
    p.runner = type("R", (), {"rollout": lambda _, *a, **kw: (seen.append(np.array(a[3])), roll(*a, **kw))[1]})()
    s0 = jax.jit(block.reset)(jax.random.PRNGKey(3))
    row = block.backend.to_state_row(s0.physics)
    p.plan_once(row, np.asarray(s0.desired_goal, np.float64), np.random.default_rng(0), start=96)
    assert len(seen) == 4 and [c.shape[:2] for c in seen] == [(4, 2 * p.plan_sub)] * 3 + [(4, p.plan_sub)]
    for t, ctrl in zip(range(96, 100), seen):
        fixed = np.allclose(ctrl[1], p.ctrl(np.full(p.nu, 0.5)))
        assert fixed == bool(t % 2)  # sample 1 is the candidate at odd steps, a random sample otherwise
        assert not np.allclose(ctrl[2], ctrl[1]) and not np.allclose(ctrl[3], ctrl[1])


@pytest.mark.timeout(300)
def test_the_shipped_block_demos_are_what_the_planner_plans(block):
    """The committed hand_block demo file of the library defaults (400 demos, knotted
    noise, seed 0) is what the planner still plans: its goal 2, the first it met, is met
    again, starting with the same actions (the first steps; later ones may drift in the
    last bits on another CPU or MuJoCo build); its recorded meta says the success the docs
    quote. The older file (independent noise per step) is recorded as planned then."""
    import os

    import jax

    here = os.path.join(os.path.dirname(__file__), "..", "experiments", "results", "hand_mpc_demos")
    arrays, meta = demofile.load(os.path.join(here, "hand_block_knots4.npz"), block)
    assert meta["n"] == 400 and int(arrays["ok"].sum()) == 89 and meta["planner"]["samples"] == 32
    assert arrays["ok"][:3].tolist() == [0.0, 0.0, 1.0]
    cfg = mpc.MPCConfig()
    recorded = {k: v for k, v in meta["planner"].items() if k != "threads"}
    assert {k: v for k, v in dataclasses.asdict(cfg).items() if k != "threads"} == recorded  # the defaults recorded it
    _, old = demofile.load(os.path.join(here, "hand_block.npz"), block)
    assert old["n"] == 400 and old["success"] == 57 / 400
    assert {**recorded, **mpc.PREDATES} == {**old["planner"], **mpc.PREDATES} and "noise_knots" not in old["planner"]
    p = mpc.Planner(block, cfg, meta["seed"])
    s0 = jax.jit(block.reset)(jax.random.fold_in(jax.random.PRNGKey(meta["seed"]), 2))
    np.testing.assert_array_equal(np.asarray(s0.desired_goal), arrays["g"][2])
    ep, _, _ = mpc.demo_from(p, mpc.replayer(block), s0, np.random.default_rng([meta["seed"], 2]))
    np.testing.assert_allclose(ep["u"][:5], arrays["u"][2][:5], atol=1e-6)
    assert ep["ok"] == 1.0


@pytest.mark.timeout(300)
def test_record_resumes_and_refuses_other_settings(tmp_path, block):
    a, b = str(tmp_path / "a.npz"), str(tmp_path / "b.npz")
    said = []
    mpc.record(mpc.RecordConfig(goals=2, out=a, seed=5), TINY, say=said.append)
    mpc.record(mpc.RecordConfig(goals=1, out=b, seed=5), TINY, say=said.append)
    mpc.record(mpc.RecordConfig(goals=2, out=b, seed=5), dataclasses.replace(TINY, threads=2),
               say=said.append)  # continues: the threads change no bit of a demo
    assert any("holds 1 demos" in s for s in said)
    (xa, _), (xb, mb) = demofile.load(a, block), demofile.load(b, block)
    for k in demofile.FIELDS:  # goal i and its samples depend on (seed, i) only
        np.testing.assert_array_equal(xa[k], xb[k])
    assert mb["n"] == 2 and len(mb["seconds"]) == 2 and mb["by"] == "mpc" and mb["planner"]["samples"] == 3
    assert not np.array_equal(xa["g"][0], xa["g"][1])
    said.clear()
    mpc.record(mpc.RecordConfig(goals=2, out=b, seed=5), TINY, say=said.append)
    assert said and "nothing to do" in said[-1]
    before = open(b, "rb").read()
    with pytest.raises(mpc.MPCError, match="other settings .*planner"):
        mpc.record(mpc.RecordConfig(goals=3, out=b, seed=5), dataclasses.replace(TINY, samples=4))
    with pytest.raises(mpc.MPCError, match="other settings .*seed"):
        mpc.record(mpc.RecordConfig(goals=3, out=b, seed=6), TINY)
    assert open(b, "rb").read() == before  # nothing overwritten


def test_a_file_older_than_a_setting_continues_only_at_the_settings_old_value(tmp_path, block, monkeypatch):
    """A file whose meta predates noise_knots was planned without it: it is continued
    with --noise_knots 0 and refused with today's default 4 (or any other table value)."""
    import json

    a = str(tmp_path / "a.npz")
    plain = dataclasses.replace(TINY, noise_knots=0)
    mpc.record(mpc.RecordConfig(goals=1, out=a, seed=5), plain)
    arrays, meta = demofile.load(a, block)
    del meta["planner"]["noise_knots"]
    demofile.save(a, arrays, meta)
    with monkeypatch.context() as m:  # the table, not today's default, says how the file was planned
        m.setitem(mpc.PREDATES, "noise_knots", 2)
        with pytest.raises(mpc.MPCError, match="other settings .*planner"):
            mpc.record(mpc.RecordConfig(goals=2, out=a, seed=5), plain)
    assert TINY.noise_knots == 4  # today's default
    with pytest.raises(mpc.MPCError, match="other settings .*planner"):
        mpc.record(mpc.RecordConfig(goals=2, out=a, seed=5), TINY)
    mpc.record(mpc.RecordConfig(goals=2, out=a, seed=5), plain)
    with np.load(a) as z:
        assert json.loads(str(z["meta"]))["n"] == 2
    assert set(mpc.PREDATES) <= set(dataclasses.asdict(TINY))


@pytest.mark.timeout(600)
def test_queries_of_an_mjx_run_are_planned_and_recorded_on_mujoco_c(block):
    """On MJX the planner's env is a native twin with the same task and model, and a
    query's MJX start state carries over to it: the same observation to float32."""
    import jax

    from goaljax.envs import make

    assert mpc.planning_env(block)[0] is block
    mj = make("hand_block", "mjx", model="pruned")
    twin, carry_over = mpc.planning_env(mj)
    assert (twin.name, twin.physics, twin.model) == ("hand_block", "native", "pruned")
    nat = make("hand_block", "native", model="pruned", num_threads=1)
    s = jax.jit(nat.reset)(jax.random.PRNGKey(4))
    sm = jax.jit(mj.reset_to)(mj.backend.from_state_row(np.asarray(nat.backend.to_state_row(s.physics))),
                              s.desired_goal)
    back = jax.jit(twin.reset_to)(carry_over(jax.tree.map(np.asarray, sm.physics)), sm.desired_goal)
    np.testing.assert_allclose(np.asarray(back.obs), np.asarray(s.obs), atol=1e-5)
    np.testing.assert_allclose(np.asarray(back.achieved_goal), np.asarray(s.achieved_goal), atol=1e-6)


def test_cli_errors_before_any_planning(capsys):
    assert mpc.main(["--task", "hand_reach", "--out", "x.npz"]) == 2
    assert "hand_block, hand_egg, hand_pen" in capsys.readouterr().err
    assert mpc.main(["--goals", "3"]) == 2
    assert "--out FILE is required" in capsys.readouterr().err
    assert mpc.main(["--model", "mjx", "--out", "x.npz"]) == 2
    assert "valid: reference, pruned" in capsys.readouterr().err


def test_wilson():
    lo, hi = mpc.wilson(4, 20)
    assert (round(lo, 2), round(hi, 2)) == (0.08, 0.42)


def test_expert_mpc_is_for_goals_queries_on_hand_tasks():
    from goaljax.config import ConfigError
    from goaljax.train import resolve

    with pytest.raises(ConfigError, match="python -m goaljax.mpc") as e:
        resolve(["--task", "hand_block", "--algo", "ddpg_demo", "--expert", "mpc"])
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="hand_block, hand_egg, hand_pen"):
        resolve(["--task", "fetch_reach", "--algo", "goal", "--expert", "mpc"])
    assert resolve(["--task", "hand_egg", "--algo", "goal", "--expert", "mpc"]).goal.expert == "mpc"
    # the default: the planner for GoAL on the hand manipulation tasks, the shipped expert elsewhere
    assert resolve(["--task", "hand_pen"]).goal.expert == "mpc"
    assert resolve(["--task", "hand_block", "--algo", "ddpg_demo"]).goal.expert == "shipped"
    assert resolve(["--task", "hand_reach"]).goal.expert == "shipped"


@pytest.mark.timeout(600)
def test_goal_queries_answered_by_the_planner(tmp_path):
    """GoAL with --expert mpc: every query that triggers in the graph is planned between
    chunks from its own initial state and goal, enters Ω, and is a line of queries.jsonl."""
    import json
    import os

    from goaljax import train

    d = str(tmp_path / "run")
    cfg = train.resolve(["--task", "hand_block", "--algo", "goal", "--expert", "mpc", "--num_envs", "2",
                         "--hidden", "32", "--n_batches", "2", "--buffer_episodes", "20", "--eval_every", "1",
                         "--eval_episodes", "2", "--imitator_hidden", "32", "--num_dropout_masks", "10",
                         "--imitator_steps", "2", "--query_budget", "2", "--confidence", "none",
                         "--total_env_steps", "400", "--logdir", d])
    assert train.query_hook(cfg) is not None
    said = []
    hook = mpc.QueryPlanner(TINY, d, say=said.append)
    lock = train.open_logdir(cfg)
    try:
        assert train.run(cfg, hook) == 0
    finally:
        lock.release()
    rows = [json.loads(x) for x in open(os.path.join(d, "queries.jsonl"))]
    metrics = [json.loads(x) for x in open(os.path.join(d, "metrics.jsonl"))]
    assert len(rows) == metrics[-1]["queries_used"] == 2  # every failure is eligible (confidence none)
    assert all(r["answered_by"] == "mpc" and not r["declined"] and isinstance(r["demo_success"], bool) for r in rows)
    # chunk 1's demo entered Ω at its end: the imitator trains in chunk 2, not before
    assert metrics[0]["imitator_loss"] is None and metrics[1]["imitator_loss"] is not None
    assert all(m["demo_success"] is None for m in metrics)  # answered after the row: queries.jsonl has it
    assert said[0].startswith("queries: planned by the MPC demonstrator") and "3 samples x 2 env steps" in said[0]
    assert len(said) == 3 and all("mpc: seed 0, query at iteration" in s for s in said[1:])
    assert [r["iteration"] for r in rows] == [r["chunk"] for r in rows]  # eval_every 1: answered in its chunk


def test_a_run_plans_its_queries_with_the_settings_it_began_with(tmp_path):
    """mpc.json pins a run's planner: a new run writes today's defaults, a resumed one
    reads what it wrote (whatever the defaults are now), a run begun before the file
    existed gets the PREDATES values, and an unknown setting is refused in one line."""
    import json
    import os

    from goaljax import rundir

    new = str(tmp_path / "new")
    assert mpc.run_planner(new, threads=3) == mpc.MPCConfig(threads=3)
    path = os.path.join(new, mpc.RUN_FILE)
    rec = json.load(open(path))
    assert "threads" not in rec and rec["noise_knots"] == mpc.MPCConfig().noise_knots
    rec["samples"] = 7
    rundir.write_json(path, rec)
    assert mpc.run_planner(new).samples == 7  # as the run recorded
    del rec["noise_knots"]  # a file older than a setting: planned at its old value
    rundir.write_json(path, rec)
    assert mpc.run_planner(new).noise_knots == mpc.PREDATES["noise_knots"]
    old = str(tmp_path / "old")
    os.makedirs(os.path.join(old, rundir.CKPT, "3"))  # checkpoints, no mpc.json
    cfg = mpc.run_planner(old)
    assert all(getattr(cfg, k) == v for k, v in mpc.PREDATES.items()) and cfg.samples == mpc.MPCConfig().samples
    assert json.load(open(os.path.join(old, mpc.RUN_FILE)))["noise_knots"] == mpc.PREDATES["noise_knots"]
    rundir.write_json(path, {**rec, "colour": 1})
    with pytest.raises(mpc.MPCError, match="colour") as e:
        mpc.run_planner(new)
    assert "\n" not in str(e.value)
