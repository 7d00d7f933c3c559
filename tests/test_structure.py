"""How the pieces fit: no import cycles, one place for defaults, the task registry, the
physics choice, the native backend's failure path, stages traced once, exported experts
equal to the trainer's policy."""

import ast
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _imports(path: str, package: str) -> set:
    """Modules of ``package`` that the file imports anywhere (function-local imports too)."""
    out = set()
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(package):
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)  # from goaljax import expert
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith(package))
    return out


def test_no_import_cycle_inside_goaljax():
    pkg = os.path.join(ROOT, "goaljax")
    mods = {f"goaljax.{f[:-3]}": os.path.join(pkg, f) for f in os.listdir(pkg) if f.endswith(".py")}
    graph = {m: {d for d in _imports(p, "goaljax") if d in mods and d != m} for m, p in mods.items()}
    assert graph["goaljax.train"] >= {"goaljax.rundir", "goaljax.algos"}  # the parser sees imports

    def cycle_from(m, path):
        for d in graph[m]:
            if d in path:
                return path[path.index(d):] + [d]
            c = cycle_from(d, path + [d])
            if c:
                return c
        return None

    for m in graph:
        assert cycle_from(m, [m]) is None, cycle_from(m, [m])


@pytest.mark.parametrize("task,budget,demos,gamma", [("fetch_push", 20, 128, 0.98), ("hand_block", 50, 400, 0.99),
                                                      ("point2d", 20, 128, 0.98)])
def test_defaults_resolved_once_per_task(task, budget, demos, gamma):
    from goaljax.config import Config, EnvConfig, RunConfig, resolve_defaults, validate

    cfg = validate(Config(env=EnvConfig(task=task), run=RunConfig(algo="goal")))
    g = cfg.goal
    assert (g.query_budget, g.num_demos, g.query_threshold, g.q_filter_eta) == (budget, demos, 0.0, "0.015")
    assert cfg.ddpg.gamma == pytest.approx(gamma) and resolve_defaults(cfg) == cfg
    nulls = [(s, k) for s, part in cfg.to_dict().items() for k, v in part.items() if v is None]
    assert nulls == [("env", "model"), ("run", "grid"), ("run", "coordinator"), ("run", "stop_success"), ("run", "time_limit"),
                     ("run", "logdir"), ("run", "resume"), ("run", "resume_step"),
                     ("goal", "demos")]  # None there means "not set", not "decided later"


@pytest.mark.parametrize("task,envs,updates", [("hand_block", 512, 539), ("fetch_push", 8, 8), ("fetch_push", 38, 40),
                                               ("fetch_reach", 16, 80), ("point2d", 1, 5)])
def test_num_envs_alone_keeps_the_recipes_update_to_data_ratio(task, envs, updates):
    from goaljax.cli import parse
    from goaljax.config import update_ratio, validate
    from goaljax.envs import task as task_of

    H = task_of(task).episode_length
    cfg = validate(parse(["--task", task, "--num_envs", str(envs)])[0])
    assert (cfg.env.num_envs, cfg.ddpg.n_batches) == (envs, updates)
    r = update_ratio(cfg, H)
    assert r["samples_per_env_step"] == pytest.approx(r["recipe"]["samples_per_env_step"], rel=0.07)
    # given explicitly, the updates are the user's: the ratio then changes, and is reported as such
    mine = validate(parse(["--task", task, "--num_envs", str(envs), "--n_batches", "40"])[0])
    assert mine.ddpg.n_batches == 40
    assert cfg.ddpg.batch_size == validate(parse(["--task", task])[0]).ddpg.batch_size  # the batch is kept


@pytest.mark.timeout(300)
def test_config_json_records_every_resolved_value(tmp_path, capsys):
    from goaljax import train

    d = str(tmp_path / "r")
    assert train.main(["--task", "point2d", "--expert", "scripted", "--num_envs", "4", "--eval_every", "1",
                       "--eval_episodes", "8", "--buffer_episodes", "50", "--hidden", "16",
                       "--imitator_hidden", "16", "--num_dropout_masks", "8", "--total_env_steps", "300",
                       "--logdir", d]) == 0
    saved = json.load(open(os.path.join(d, "config.json")))
    assert saved["goal"]["query_budget"] == 20 and saved["goal"]["query_threshold"] == 0.0
    assert saved["goal"]["num_demos"] == 128 and saved["ddpg"]["gamma"] == pytest.approx(0.98)
    # --num_envs 4 alone on point2d (recipe: 40 updates per 8 envs): 20 updates, the recipe's ratio
    assert (saved["env"]["num_envs"], saved["ddpg"]["n_batches"], saved["ddpg"]["batch_size"]) == (4, 20, 256)
    ratio = saved["resolved"]["update_ratio"]
    assert ratio["samples_per_env_step"] == ratio["recipe"]["samples_per_env_step"] == 25.6
    err = capsys.readouterr().err
    # 300 asked, whole iterations of 4 envs x 50 steps: 400, said at the start; the summary at the end
    assert "updates: 20 of batch 256 per iteration of 4 envs x 50 steps = 100 updates per 1,000 env steps" in err
    assert "training 400 env steps per seed: --total_env_steps 300 rounded up" in err
    assert f"run {d}: 400 env steps per seed" in err and "seed 0: final success" in err
    assert "Adroit" not in err  # gymnasium_robotics is not imported


def test_task_registry_accepts_a_new_task():
    from goaljax.envs import TASKS, Task, list_tasks, make, register
    from goaljax.envs.point2d import Point2D

    class Far(Point2D):
        name = "point2d_far"
        distance_threshold = 0.2

    from goaljax import recipes
    from goaljax.config import Config, EnvConfig, validate

    register(Task("point2d_far", "point2d", 50, lambda *a, **k: Far(), physical=False))
    try:
        assert "point2d_far" in list_tasks() and make("point2d_far").distance_threshold == 0.2
        assert validate(Config(env=EnvConfig(task="point2d_far"))).goal.query_budget == 20  # its family's recipe
        recipes.set_recipe("point2d_far", query_budget=7)
        assert validate(Config(env=EnvConfig(task="point2d_far"))).goal.query_budget == 7  # its own
        with pytest.raises(ValueError, match="not recipe settings: lr; recipe settings: num_envs"):
            recipes.set_recipe("point2d_far", lr=1.0)
        with pytest.raises(ValueError, match="already registered"):
            register(TASKS["point2d_far"])
    finally:
        TASKS.pop("point2d_far")
        recipes.TASKS.pop("point2d_far", None)
    with pytest.raises(ValueError, match="unknown task 'point2d_far'"):
        make("point2d_far")


def test_physics_auto_picks_by_platform(monkeypatch):
    from goaljax import envs

    assert envs.resolve_physics("auto") == ("native" if jax.default_backend() == "cpu" else "mjx")
    monkeypatch.setattr(envs.jax, "default_backend", lambda: "gpu")
    assert envs.resolve_physics("auto") == "mjx" and envs.resolve_physics("native") == "native"
    monkeypatch.setattr(envs.jax, "default_backend", lambda: "cpu")
    assert envs.resolve_physics("auto") == "native"
    assert envs.make("fetch_reach", "auto").physics == "native"  # and its model: the reference one
    with pytest.raises(ValueError, match="unknown physics 'gpu'; valid: auto, mjx, native"):
        envs.resolve_physics("gpu")


def test_native_failure_path_is_reported_not_raised(native_envs, tmp_path, monkeypatch):
    """A bad state (NaN input; a blow-up MuJoCo silently resets) and an exception inside
    the C call come back as physics_ok = False for that simulation only."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT in the cwd
    env = native_envs("hand_block")
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    rows = env.backend.to_state_row(s.physics).copy()
    nq = env.mj_model.nq
    rows[1, 1:4] = np.nan  # qpos
    rows[2, 1 + nq: 4 + nq] = 1e12  # qvel: MuJoCo resets that simulation and steps on, finite
    step = jax.jit(jax.vmap(env.step))
    out = step(s.replace(physics=env.backend.from_state_row(rows)), jnp.zeros((3, 20)))
    np.testing.assert_array_equal(np.asarray(out.info["physics_ok"]), [True, False, False])
    assert np.isfinite(np.asarray(out.obs[2])).all()  # finite, yet flagged

    sim = env.backend._sim(3)
    orig = sim.batch

    class Raising:
        def __getattr__(self, k):
            return getattr(orig, k)

        def step(self, *a, **k):
            raise RuntimeError("simulated failure inside mujoco.batch")

    sim.batch = Raising()
    try:
        out = step(s, jnp.zeros((3, 20)))
    finally:
        sim.batch = orig
    np.testing.assert_array_equal(np.asarray(out.info["physics_ok"]), [False, False, False])
    assert bool(np.asarray(step(s, jnp.zeros((3, 20))).info["physics_ok"]).all())  # and it recovers


def _goal_trainer(**kw):
    from goaljax.algos import build_trainer
    from goaljax.cli import parse
    from goaljax.envs import make

    args = dict(task="point2d", num_envs=8, hidden=32, n_batches=2, buffer_episodes=20, eval_every=3,
                eval_episodes=8, imitator_hidden=32, num_dropout_masks=8, imitator_steps=2, expert="scripted", **kw)
    cfg, _ = parse([f"--{k}={v}" for k, v in args.items()])
    return build_trainer(cfg, make(cfg.env.task))


def test_goal_iteration_traced_once():
    from goaljax.trainer import SEED_AXIS, TRACE_COUNT

    tr = _goal_trainer()
    c = jax.jit(jax.vmap(tr.init))(jnp.stack([jax.random.PRNGKey(s) for s in range(2)]))
    chunk = jax.jit(jax.vmap(tr.chunk, axis_name=SEED_AXIS))
    before = TRACE_COUNT["iteration"]
    for _ in range(3):
        c, _ = chunk(c)
    assert TRACE_COUNT["iteration"] - before == 1


def test_lambda2_anneals_every_so_many_episodes():
    from goaljax.goal import lambda2_at

    tr = _goal_trainer(lambda2_every=10)
    gc = tr.gc
    got = [float(lambda2_at(gc, jnp.asarray(e))) for e in (0, 9, 10, 29, 30)]
    np.testing.assert_allclose(got, [3.0, 3.0, 3.0 * 0.98, 3.0 * 0.98 ** 2, 3.0 * 0.98 ** 3], rtol=1e-6)
    # in the trainer: 8 episodes per iteration, so 8, 16, 24 episodes after iterations 1-3
    _, m = jax.jit(tr.chunk)(jax.jit(tr.init)(jax.random.PRNGKey(0)))
    np.testing.assert_allclose(np.asarray(m["lambda2"]), [3.0, 3.0 * 0.98, 3.0 * 0.98 ** 2], rtol=1e-6)


def test_pgs_priorities_stay_with_their_episodes_when_the_buffer_wraps():
    from goaljax import demos, replay

    tr = _goal_trainer()  # buffer of 20 episodes, 8 per store: the third store wraps
    c = jax.jit(tr.init)(jax.random.PRNGKey(0))
    eps0, _ = tr.base.collect(c.base, jax.random.PRNGKey(1))
    c = c.replace(omega=demos.demo_add(c.omega, jax.tree.map(lambda x: x[:1], eps0), jnp.ones(1), jnp.ones(1, bool)))
    want = {}
    store = jax.jit(tr.store)
    for i in range(4):  # 32 episodes into 20 slots
        eps, _ = tr.base.collect(c.base, jax.random.PRNGKey(10 + i))
        p = np.asarray(tr.priorities(c, eps))
        assert not np.allclose(p, 1.0)  # real priorities (Omega holds a demo), not the uniform ones
        slots = np.asarray(replay.slots(c.base.buffer, 8))
        for j, k in enumerate(slots):
            want[int(k)] = (np.asarray(eps.g[j]), p[j])
        c = store(c, eps, jax.random.PRNGKey(20 + i))
    assert int(c.base.buffer.size) == 20 and int(c.base.buffer.ptr) == 12
    for k, (g, p) in want.items():
        np.testing.assert_array_equal(np.asarray(c.base.buffer.data.g[k]), g)
        np.testing.assert_allclose(np.asarray(c.prio[k]), p, rtol=1e-6)


@pytest.mark.timeout(300)
def test_exported_expert_acts_exactly_as_the_trainer(tmp_path):
    from goaljax import expert, rundir, train
    from goaljax.algos import build_trainer
    from goaljax.config import Config
    from goaljax.envs import make

    d = str(tmp_path / "run")
    assert train.main(["--task", "point2d", "--algo", "her", "--num_envs", "8", "--eval_every", "2",
                       "--eval_episodes", "8", "--buffer_episodes", "100", "--n_batches", "4", "--hidden", "32",
                       "--total_env_steps", "800", "--logdir", d]) == 0
    expert.export(d, str(tmp_path / "exp"), episodes=20, select_episodes=20, seed=0)
    e = expert.load("point2d", str(tmp_path / "exp"))
    cfg = Config.from_dict(rundir.read_config(d))
    env = make("point2d")
    tr = build_trainer(cfg, env)
    mngr = rundir.checkpoint_manager(d)
    abstract = jax.eval_shape(jax.vmap(tr.init), jnp.stack([jax.random.PRNGKey(0)]))
    carry, _ = rundir.restore_checkpoint(mngr, mngr.latest_step(), abstract)
    mngr.close()
    carry = jax.tree.map(lambda x: x[0], carry)
    o = jax.random.uniform(jax.random.PRNGKey(5), (64, 2), minval=-1, maxval=1)
    g = jax.random.uniform(jax.random.PRNGKey(6), (64, 2), minval=-1, maxval=1)
    np.testing.assert_array_equal(np.asarray(e(o, g)), np.asarray(tr.act(carry, o, g)))


def test_checkpoint_with_more_fields_restores_the_trainers_part(tmp_path):
    """A DDPG+Demo checkpoint written when its carry still held GoAL's unused fields
    resumes: the fields the trainer has are read as saved, the rest ignored."""
    from flax import struct

    from goaljax import rundir

    @struct.dataclass
    class Old:
        base: dict
        imitator: jax.Array

    @struct.dataclass
    class New:
        base: dict

    old = Old({"w": jnp.arange(6.0).reshape(2, 3)}, jnp.ones(4))
    mngr = rundir.checkpoint_manager(str(tmp_path), create=True)
    rundir.save_checkpoint(mngr, 1, old, {"chunk": 1, "wall_s": 2.0})
    new, host = rundir.restore_checkpoint(mngr, 1, jax.eval_shape(lambda: New({"w": jnp.zeros((2, 3))})))
    mngr.close()
    assert isinstance(new, New) and host == {"chunk": 1, "wall_s": 2.0}
    np.testing.assert_array_equal(np.asarray(new.base["w"]), np.arange(6.0).reshape(2, 3))


def test_help_renders():
    """--help formats every field's help string (argparse %-expands them: a bare % breaks it)."""
    from goaljax.cli import build_parser

    text = build_parser().format_help()
    assert "--query_quantile" in text and "--goal_split" in text


def test_preload_imports_all_the_code_and_fixes_the_version_runs_record(tmp_path, monkeypatch):
    """A sweep runs many programs in one process: after ``preload`` every code module is
    loaded (none is first imported later, after an edit), and the runs record the version
    fixed then, not a commit made since."""
    import sys

    from goaljax import train

    monkeypatch.setattr(train, "_SOURCE", {})  # this process's own is left as it was
    version = train.preload()
    assert version == train._SOURCE and set(version) == {"goaljax", "goaljax_commit", "goaljax_modified"}
    modules = set()
    for folder, package in (("goaljax", "goaljax"), ("envs", "goaljax.envs"), ("envs/physics", "goaljax.envs.physics")):
        modules |= {f"{package}.{f[:-3]}" for f in os.listdir(os.path.join(ROOT, folder))
                    if f.endswith(".py") and f != "__init__.py"}
    assert "goaljax.goalgail" in modules and "goaljax.envs.physics.native" in modules
    assert not (modules - set(train.NOT_PRELOADED)) - set(sys.modules)
    monkeypatch.setitem(train._SOURCE, "goaljax_commit", "f" * 40)  # as if HEAD had moved since
    d = str(tmp_path / "r")
    assert train.main(["--task", "point2d", "--algo", "her", "--num_envs", "4", "--eval_every", "1",
                       "--eval_episodes", "8", "--buffer_episodes", "50", "--hidden", "16",
                       "--total_env_steps", "200", "--logdir", d]) == 0
    assert json.load(open(os.path.join(d, "config.json")))["resolved"]["goaljax_commit"] == "f" * 40
