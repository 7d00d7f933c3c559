"""The research scripts in experiments/ whose output the library ships or reports: the
hand_reach demonstrator's fit and refinement (its model ships as envs/hand_reach_demo.npz),
the reachability bound and the manipulation breakdown. They are tested here, apart from
the library's own tests, because a change to them changes a shipped artifact or a
committed table."""

import jax
import numpy as np
import pytest


@pytest.fixture(scope="module")
def reach(native_envs):
    return native_envs("hand_reach")


@pytest.mark.timeout(120)
def test_hand_reach_reachability_bound(reach):
    """The IK lower bound: 0 at the initial fingertips, a goal moved out of reach keeps its
    distance, and goal_types names the finger a thumb goal moves (hand-made goals)."""
    from experiments.hand_reach_reachability import Kinematics, goal_types

    kin = Kinematics(reach)
    init = np.asarray(reach.initial_goal, np.float64)
    dist, per_tip, q = kin.solve(init, [kin.q0])
    assert dist < 1e-6 and q is not None
    far = init + np.tile([0.0, 0.0, 0.3], 5)  # 30 cm above every fingertip: beyond the fingers' span
    dist, per_tip, _ = kin.solve(far, [kin.q0])
    assert dist > 0.2 and per_tip.shape == (5,)
    moved = init.reshape(5, 3).copy()
    moved[[2, 4]] += 0.01  # thumb and ring finger
    assert goal_types(reach, np.stack([init, moved.reshape(15)])).tolist() == [-1, 2]


def test_hand_manipulate_breakdown_halves():
    """The breakdown's halves on hand-made final states: at the goal, 2 cm off, 0.2 rad off, fallen."""
    from experiments.hand_manipulate_breakdown import halves
    from goaljax.envs.hand import HandManipulateEnv
    from goaljax.envs.rotations import quat_from_angle_and_axis

    env = HandManipulateEnv.__new__(HandManipulateEnv)  # distances need no model
    env.ignore_z, env.rotation_symmetric, env.distance_threshold = False, False, 0.01
    goal = np.array([1.0, 0.87, 0.17, 1.0, 0.0, 0.0, 0.0])
    turned = np.asarray(quat_from_angle_and_axis(0.2, np.array([0.0, 1.0, 0.0])))
    ach = np.stack([goal, goal + [0.02, 0, 0, 0, 0, 0, 0], np.r_[goal[:3], turned],
                    np.r_[1.0, 0.87, -0.15, goal[3:]]])
    r = halves(env, ach, np.tile(goal, (4, 1)))
    assert (r["pos_ok"], r["rot_ok"], r["both"], r["dropped"]) == (0.5, 0.75, 0.25, 0.25)
    assert abs(r["d_rot"] - 0.0) < 1e-6  # median of 0, 0, 0.2, 0


@pytest.mark.timeout(300)
def test_hand_reach_scripted_matches_numpy_and_solves_ring_goals(reach):
    """The scripted demonstrator's action equals a NumPy evaluation of its fitted model
    (family read off the goal, features(thumb goal − ref) @ W, ctrl → action), and held for an
    episode it meets goals of every family, thumb–ring included (the trained expert meets
    none of those: experiments/results/hand_reach_breakdown.md)."""
    from experiments.hand_reach_reachability import goal_types
    from goaljax.envs.scripted import HAND_REACH_DEMO, controller

    pol = controller("hand_reach")
    s = jax.vmap(reach.reset)(jax.random.split(jax.random.PRNGKey(4), 64))
    act = np.asarray(jax.jit(jax.vmap(pol))(s.obs, s.desired_goal))
    g = np.asarray(s.desired_goal, np.float64)
    kind = goal_types(reach, g)
    M = np.load(HAND_REACH_DEMO)
    ref = np.empty((64, 20))
    for i, (goal, f) in enumerate(zip(g, kind)):
        if f < 0:
            ctrl = M["c_init"]
        else:
            d = (goal.reshape(5, 3)[4] - M["ref"][f]) / 0.005
            feats = [1.0, *d] + ([d[i] * d[j] for i in range(3) for j in range(i, 3)] if M["degree"] >= 2 else []) \
                + ([d[i] * d[j] * d[k] for i in range(3) for j in range(i, 3) for k in range(j, 3)] if M["degree"] == 3 else [])
            ctrl = np.asarray(feats) @ M["W"][f]
        ref[i] = np.clip((ctrl - (M["ctrl_hi"] + M["ctrl_lo"]) / 2) / ((M["ctrl_hi"] - M["ctrl_lo"]) / 2), -1, 1)
    np.testing.assert_allclose(act, ref, atol=1e-5)
    assert set(kind.tolist()) == {-1, 0, 1, 2, 3}

    def step(s, _):
        return jax.vmap(reach.step)(s, jax.vmap(pol)(s.obs, s.desired_goal)), None

    s, _ = jax.jit(lambda s: jax.lax.scan(step, s, None, reach.episode_length))(s)
    ok = np.asarray(s.success) > 0
    assert ok.mean() >= 0.4, ok.mean()
    assert ok[kind == 2].any() and ok[kind == -1].all(), (kind, ok)


def test_hand_reach_features_and_lift():
    """Degree-3 features of a hand-computed offset; lifting a model to a higher degree gives
    the same ctrl for any goal (zero rows for the appended terms) and refuses to lower it."""
    from experiments.hand_reach_demo import lift
    from goaljax.envs.scripted import HAND_REACH_JITTER, hand_reach_features

    phi = hand_reach_features(np.array([1.0, 2.0, -1.0]) * HAND_REACH_JITTER, 3)
    np.testing.assert_allclose(phi, [1, 1, 2, -1, 1, 2, -1, 4, -2, 1,
                                     1, 2, -1, 4, -2, 1, 8, -4, 2, -1], atol=1e-12)
    rng = np.random.default_rng(1)
    model = {"W": rng.normal(size=(4, 10, 20)), "degree": np.asarray(2), "ref": np.zeros((4, 3))}
    up = lift(model, 3)
    assert up["W"].shape == (4, 20, 20) and int(up["degree"]) == 3
    delta = rng.normal(scale=0.01, size=(7, 3))
    for f in range(4):
        np.testing.assert_allclose(hand_reach_features(delta, 3) @ up["W"][f], hand_reach_features(delta, 2) @ model["W"][f])
    with pytest.raises(ValueError, match="cannot lower a degree-3 model to degree 2"):
        lift(up, 2)


def test_hand_reach_demo_refine_rejects_bad_options_before_any_work(tmp_path):
    from experiments.hand_reach_demo import main
    from goaljax.envs.scripted import HAND_REACH_DEMO

    with pytest.raises(SystemExit, match="--types must list finger families among 0,1,2,3"):
        main(["--refine", "--types=5", "--out", HAND_REACH_DEMO])
    with pytest.raises(SystemExit, match="no model at --out"):
        main(["--refine", "--out", str(tmp_path / "none.npz")])
    have = int(np.load(HAND_REACH_DEMO)["degree"])
    assert have == 2  # the shipped model is the degree-2 fit (docs/experts.md)
    with pytest.raises(SystemExit, match=f"--degree 1 is below the model's {have}"):
        main(["--refine", "--degree", "1", "--out", HAND_REACH_DEMO])


@pytest.mark.timeout(120)
def test_hand_reach_demo_fit_and_hold(reach):
    """fit recovers an exact linear / quadratic ctrl(thumb goal) per family and skips far-off
    samples; Hold of the fitted all-back-to-initial ctrl leaves the fingertips within 1 mm of home."""
    from experiments.hand_reach_demo import Hold, fit
    from goaljax.envs.scripted import HAND_REACH_DEMO, hand_reach_features

    rng = np.random.default_rng(0)
    c0, B0, Q0 = rng.normal(size=(4, 20)), rng.normal(size=(4, 20, 3)), rng.normal(size=(4, 20, 3))
    home = np.asarray(reach.initial_goal)
    rows = {"finger": [-1], "goal": [home], "ctrl": [np.zeros((2, 20))], "dist": [0.0]}
    for f in range(4):
        for k in range(21):
            goal = home + rng.normal(scale=0.005, size=15)
            th = goal.reshape(5, 3)[4]
            far = k == 20  # unreachable: must not enter the fit
            rows["finger"].append(f), rows["goal"].append(goal), rows["dist"].append(0.05 if far else 0.005)
            lin = c0[f] + B0[f] @ th
            rows["ctrl"].append(np.full((2, 20), 99.0) if far else np.stack([lin, lin + Q0[f] @ th ** 2]))
    s = {k: np.asarray(v) for k, v in rows.items()}
    for deg in (1, 2):
        m = fit(reach, {**s, "ctrl": s["ctrl"][:, deg - 1]}, degree=deg)
        for f in range(4):
            sel = (s["finger"] == f) & (s["dist"] < 0.01)
            th = s["goal"][sel].reshape(-1, 5, 3)[:, 4]
            pred = hand_reach_features(th - m["ref"][f], deg) @ m["W"][f]
            np.testing.assert_allclose(pred, s["ctrl"][sel, deg - 1], atol=1e-6)
    with pytest.raises(ValueError, match="family rf: 0 samples"):
        fit(reach, {**s, "ctrl": s["ctrl"][:, 0], "finger": np.where(s["finger"] == 2, 0, s["finger"])})
    _, tips = Hold(reach)(np.load(HAND_REACH_DEMO)["c_init"])
    assert np.linalg.norm(tips - np.asarray(reach.initial_goal)) < 1e-3


@pytest.mark.timeout(300)
def test_hand_reach_demo_refine_recovers_a_perturbed_model(reach):
    """Levenberg–Marquardt on the held-ctrl fingertip error: from the shipped mf model with
    its constant term knocked off by 0.15 rad (success on these goals falls to ~0), three
    iterations bring most goals back under 1 cm. A wrongly assembled Jacobian (J_c ⊗ φ)
    gives steps that do not lower the cost, which refine rejects, so the model would stay put."""
    from experiments.hand_reach_demo import Hold, refine
    from experiments.hand_reach_reachability import sample_goals
    from goaljax.envs.scripted import HAND_REACH_DEMO, hand_reach_features

    model = dict(np.load(HAND_REACH_DEMO))
    goals, kind = sample_goals(reach, 8, 64)
    sel = np.where(kind == 1)[0][:6]
    goals, kind = goals[sel], kind[sel]
    W = model["W"].copy()
    W[1, 0] += 0.15 * np.sign(np.random.default_rng(0).normal(size=20))
    hold = Hold(reach)

    def success(m):
        th = goals.reshape(-1, 5, 3)[:, 4] - m["ref"][1]
        c = np.clip(hand_reach_features(th, int(m["degree"])) @ m["W"][1], m["ctrl_lo"], m["ctrl_hi"])
        return np.mean([np.linalg.norm(hold(ci)[1] - g) < 0.01 for ci, g in zip(c, goals)])

    bad = {**model, "W": W}
    assert success(bad) <= 0.2
    out = refine(bad, goals, kind, iters=3, workers=2, families=[1], log=lambda *_: None)
    assert success(out) >= 0.6
    np.testing.assert_array_equal(out["W"][[0, 2, 3]], W[[0, 2, 3]])  # other families untouched


def test_seed_table_on_a_hand_made_sweep(tmp_path):
    """Split seeds are grouped into their cell, an unfinished run is left out unless asked
    for, and each column is what the hand-made rows say."""
    import json

    from experiments.seed_table import cell_stats, seed_runs, table

    def run(name, seed, ys, qs, done=True, conf=()):
        d = tmp_path / "cells" / name
        d.mkdir(parents=True)
        c = dict(conf)  # evaluation index -> (conf_queried, conf_not_queried) of a chunk that queried
        (d / "metrics.jsonl").write_text("".join(json.dumps(
            {"seed": seed, "env_steps": 1000 * (i + 1), "success_rate": y, "success_unseen": y / 2, "queries_used": 1,
             "queries_chunk": int(i in c), "conf_queried": c[i][0] if i in c else None,
             "conf_not_queried": c[i][1] if i in c else 1.0, "q_filter_pass": None if i == 0 else 1.0 - y}) + "\n"
            for i, y in enumerate(ys)))
        (d / "queries.jsonl").write_text("".join(json.dumps(
            {"seed": seed, "env_steps": s, "demo_success": ok, "goal": [1.3, 0.7, 0.42 + 0.1 * (s > 1000)]}) + "\n"
            for s, ok in qs))
        if done:
            (d / "sweep_done.json").write_text("{}")

    run("a__seed=0", 0, [0.1, 0.5, 0.9, 0.7], [(500, None), (1500, True)], conf={1: (3.0, 1.5)})
    run("a__seed=1", 1, [0.2, 0.3, 0.4, 0.6], [(500, None), (2500, False)], conf={1: (4.0, 2.0), 2: (3.0, 1.0)})
    run("a__seed=2", 2, [0.0, 0.0, 0.0], [], done=False)
    cells = seed_runs([str(tmp_path)])
    assert list(cells) == ["a"] and [s for s, _ in cells["a"]] == [0, 1]
    st = dict(cell_stats(cells["a"], 2500, [0.5, 0.8]))
    assert st[0]["final"] == 0.7 and abs(st[0]["last3"] - 0.7) < 1e-9 and st[0]["at"] == 0.9
    assert abs(st[0]["mean"] - 0.55) < 1e-9 and abs(st[1]["mean"] - 0.375) < 1e-9  # all four evaluations
    assert st[0]["to"] == [2000, 3000] and st[1]["to"] == [4000, None]
    assert (st[0]["queries"], st[0]["last_query"], st[0]["missed"]) == (2, 1500, 0)
    assert (st[1]["last_query"], st[1]["missed"]) == (2500, 1)
    assert st[0]["c_ratio"] == 2.0 and st[1]["c_ratio"] == 2.5  # medians of queried / not-queried C
    row = table(cells, 2500, [0.5, 0.8]).splitlines()[2]
    assert "0.70 / 0.60 (0.65 ± 0.05)" in row and "— / —" not in row and "3,000 / —" in row
    assert "| 0.55 / 0.38 (0.46 ± 0.09) |" in row  # the run means, mean 0.4625 and SD 0.0875
    assert [s for s, _ in seed_runs([str(tmp_path)], partial=True)["a"]] == [0, 1, 2]
    lifted = table(cells, None, [0.8], lifted=0.435).splitlines()  # one of each seed's two goals lifted
    assert lifted[0].endswith("| queried goals above z = 0.435 |") and lifted[2].endswith("| 0.50 / 0.50 (0.50 ± 0.00) |")
    assert "queried goals above" not in table(cells, None, [0.8])
    unseen = dict(cell_stats(cells["a"], None, [0.3], column="success_unseen"))  # half of each success
    assert unseen[0]["final"] == 0.35 and unseen[0]["to"] == [3000] and unseen[1]["to"] == [4000]
    with pytest.raises(ValueError, match="has no 'success_typo'"):
        table(cells, None, [0.8], column="success_typo")
    means = table(cells, None, [0.8], mean_of=["q_filter_pass"]).splitlines()  # 1 - y where logged (not the first row)
    assert means[0].endswith("| q_filter_pass, mean over the run |")
    assert means[2].endswith("| 0.300 / 0.567 (0.433 ± 0.133) |")  # (0.5 + 0.1 + 0.3) / 3, (0.7 + 0.6 + 0.4) / 3
    with pytest.raises(ValueError, match="logs 'q_filter_typo'"):
        table(cells, None, [0.8], mean_of=["q_filter_typo"])


def test_seed_table_pairs_each_cell_with_its_reference_seed_by_seed(tmp_path, capsys):
    """--against N=0.5: each cell minus the cell that differs only in N, on the seeds both
    have, within its own confidence; the reference row says so; a value no cell has, or
    a malformed one, is a one-line error naming what the cells have."""
    import json

    from experiments.seed_table import main, seed_runs, table

    def run(name, seed, ys):
        d = tmp_path / "cells" / f"{name}__seed={seed}"
        d.mkdir(parents=True)
        (d / "metrics.jsonl").write_text("".join(json.dumps(
            {"seed": seed, "env_steps": 1000 * (i + 1), "success_rate": y}) + "\n" for i, y in enumerate(ys)))
        (d / "sweep_done.json").write_text("{}")

    run("t__confidence=bayesian__N=0.5", 0, [0.2, 0.4, 0.6])
    run("t__confidence=bayesian__N=0.5", 1, [0.5, 0.7, 0.9])
    run("t__confidence=bayesian__N=1.0", 0, [0.3, 0.5, 0.8])  # final +0.2, last 3 (and run mean) +0.1333
    run("t__confidence=bayesian__N=1.0", 1, [0.5, 0.6, 0.8])  # final -0.1, last 3 (and run mean) -0.0667
    run("t__confidence=bayesian__N=1.0", 2, [0.9, 0.9, 0.9])  # no reference at seed 2: left out
    run("t__confidence=quantile__N=1.0", 0, [0.0, 0.0, 0.1])  # no quantile reference at all
    rows = table(seed_runs([str(tmp_path)]), None, [0.8], against="N=0.5").splitlines()
    assert rows[0].endswith("| final − at N=0.5, per seed | last 3 − at N=0.5, per seed | run mean − at N=0.5, per seed |")
    ref, b1, q1 = rows[2:]
    assert ref.endswith("| (the reference) | (the reference) | (the reference) |")
    assert b1.endswith("| +0.20 / -0.10 (+0.05 ± 0.15), higher on 1 of 2 | +0.13 / -0.07 (+0.03 ± 0.10), higher on 1 of 2 "
                       "| +0.13 / -0.07 (+0.03 ± 0.10), higher on 1 of 2 |")
    assert q1.endswith("| — | — | — |")
    assert main([str(tmp_path), "--against", "N=0.50"]) == 0  # 0.50 is the cells' 0.5
    assert "(the reference)" in capsys.readouterr().out
    for bad, says in (["N=0.75", "no cell has it; the cells have N=0.5, N=1.0"], ["N", "expected FLAG=VALUE"]):
        with pytest.raises(SystemExit):
            main([str(tmp_path), "--against", bad])
        assert says in capsys.readouterr().err


def test_seed_table_orders_cells_by_their_numbers():
    """Rows follow the grid's values as numbers: budget 5 before 10 and 50, 1e-3 before 0.003."""
    from experiments.seed_table import cell_order

    names = ["t__query_budget=50", "t__query_budget=5", "t__query_budget=10", "t__lambda2=0.003", "t__lambda2=1e-3"]
    assert sorted(names, key=cell_order) == ["t__lambda2=1e-3", "t__lambda2=0.003", "t__query_budget=5",
                                             "t__query_budget=10", "t__query_budget=50"]
    assert sorted(names) != sorted(names, key=cell_order)  # plain string order puts 10 before 5


def test_hand_mpc_limits_compare_on_hand_made_demo_files(tmp_path, native_envs, capsys):
    """--compare reads two demo files on the goals they share: the goals each met, the
    thresholds met, and a file toward other goals is a one-line error."""
    from experiments.hand_mpc_limits import main
    from goaljax import demofile

    env = native_envs("hand_block")
    n = 3
    shapes = demofile.expected_shapes(env, n)
    g = np.zeros(shapes["g"], np.float32)
    g[:, :3] = [1.0, 0.87, 0.2]
    g[:, 3] = 1.0  # identity rotation

    def write(name, final_offsets, goals=g):
        d = {k: np.zeros(s, np.float32) for k, s in shapes.items()}
        d["g"] = goals
        d["ag"][:] = goals[:, None]
        d["ag"][:, -1, :3] += np.asarray(final_offsets, np.float32)
        d["ok"] = (np.linalg.norm(final_offsets, axis=1) < 0.01).astype(np.float32)
        path = str(tmp_path / name)
        demofile.save(path, d, {"task": "hand_block", "n": n})
        return path

    a = write("a.npz", [[0, 0, 0], [0.02, 0, 0], [0, 0, 0.005]])  # goals 0 and 2 met
    b = write("b.npz", [[0, 0.03, 0], [0, 0, 0], [0.05, 0, 0]])  # goal 1 met
    main([a, "--task", "hand_block", "--compare", b, "--first", "3"])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith(f"| {tmp_path}")]
    assert rows[0].split(" | ")[1:5] == ["2", "0, 2", "2", "3"]
    assert rows[1].split(" | ")[1:5] == ["1", "1", "1", "3"]
    assert "met by both 0, only by the first 2, only by the second 1; exact McNemar test, two-sided p = 1.000" in out
    from experiments.hand_mpc_limits import mcnemar

    assert mcnemar(0, 5) == 2 / 32 and mcnemar(3, 3) == 1.0 and mcnemar(0, 0) == 1.0  # by hand: 2 * C(5,0) / 2^5
    other = g.copy()
    other[:, 0] += 0.01
    c = write("c.npz", [[0, 0, 0]] * 3, other)
    with pytest.raises(SystemExit, match="other goals") as e:
        main([a, "--task", "hand_block", "--compare", c])
    assert "\n" not in str(e.value)


@pytest.mark.timeout(300)
def test_hand_bc_expert_fits_a_learnable_demo_file_and_saves_a_loadable_expert(tmp_path, native_envs):
    """Hindsight goals are each demo's last achieved pose; on hand-made demos whose actions
    are a function of the observation the fit beats the mean action on held-out demos;
    --out writes an expert that goaljax.expert.load reads back with the measured success."""
    from experiments.hand_bc_expert import dataset, fit, main
    from goaljax import demofile, expert

    env = native_envs("hand_block")
    n = 12
    shapes = demofile.expected_shapes(env, n)
    rng = np.random.default_rng(0)
    d = {k: rng.normal(0, 1, s).astype(np.float32) for k, s in shapes.items()}
    d["u"] = np.tanh(d["obs"][:, :-1, :20] * 0.7).astype(np.float32)  # learnable from o alone
    d["ok"] = np.zeros(n, np.float32)
    o, g, a = dataset(d, "final")
    H = env.episode_length
    assert o.shape == (n * H, env.observation_size) and a.shape == (n * H, env.action_size)
    np.testing.assert_array_equal(g[H:2 * H], np.repeat(d["ag"][1:2, -1], H, axis=0))
    both = dataset(d, "both")
    assert len(both[0]) == 2 * n * H
    np.testing.assert_array_equal(both[1][:H], np.repeat(d["g"][:1], H, axis=0))
    tr = dataset({k: v[:10] for k, v in d.items()}, "own")
    va = dataset({k: v[10:] for k, v in d.items()}, "own")
    mean_loss = float(np.mean(np.sum((va[2] - tr[2].mean(0)) ** 2, -1)))
    pol, losses = fit(env, tr, va, 2000, 256, 1e-3, 0, say=lambda s: None)
    assert losses["val_loss"] < 0.5 * mean_loss, (losses, mean_loss)
    # early stopping: the policy returned is the one with the lowest held-out loss
    assert len(losses["val_curve"]) == 2 and losses["val_loss"] == min(losses["val_curve"])
    refit = float(np.mean(np.sum((np.asarray(jax.vmap(pol)(va[0], va[1])) - va[2]) ** 2, -1)))
    assert abs(refit - losses["val_loss"]) < 1e-4 * max(1.0, refit)
    path = str(tmp_path / "demos.npz")
    demofile.save(path, d, {"task": "hand_block", "n": n})
    out = str(tmp_path / "bc_expert")
    assert main([path, "--task", "hand_block", "--steps", "1000", "--episodes", "2", "--out", out]) == 0
    e = expert.load("hand_block", out, env=env)
    assert e.manifest["algo"] == "bc" and e.manifest["success"]["episodes"] == 2
    assert e.manifest["demos"]["n"] == n and "mean_action_val_loss" in e.manifest["bc"]
    from experiments.hand_bc_expert import final_errors, goal_use
    from goaljax.expert import success_rate
    ev = final_errors(env, e, 3, seed=4)
    assert ev["rate"] == success_rate(env, e, 3, seed=4) and 0 <= ev["rotation_met"] <= 1
    assert ev["median_d_pos_cm"] > 0 and e.manifest["final_errors"]["rate"] == e.manifest["success"]["rate"]
    blind = lambda o, g: jax.numpy.tanh(o[:20])  # a policy that ignores the goal uses it not at all
    assert goal_use(blind, o[::H], g[::H]) == 0.0 and goal_use(lambda o, g: g[:1] * 0 + g[0], o[::H], g[::H]) > 0
    u = jax.jit(lambda o, g: e(o, g))(jax.numpy.zeros(env.observation_size), jax.numpy.zeros(env.goal_size))
    assert u.shape == (env.action_size,) and float(jax.numpy.abs(u).max()) <= 1.0


def test_hand_mpc_limits_reach_on_hand_made_trajectories():
    """The furthest the object got along +z and -y, against the goals in the top quarter
    of that direction's offset (hand-made: 4 demos, one in each top quarter)."""
    from experiments.hand_mpc_limits import reach

    H = 5
    ag = np.zeros((4, H + 1, 7))
    g = np.zeros((4, 7))
    g[:, 2] = [0.01, 0.02, 0.03, 0.06]  # demo 3 is the highest goal
    g[:, 1] = [-0.05, 0.0, 0.0, 0.0]  # demo 0 is the farthest along -y
    ag[3, 2, 2] = 0.055  # lifted 5.5 cm at step 2, then back down to 2 cm
    ag[3, 3:, 2] = 0.02
    ag[0, 1:, 1] = -0.02  # 2 cm along -y, 3 short of the goal
    z_row, y_row = reach(ag, g)
    assert z_row.split(" | ")[1:5] == ["1", "6.0", "5.5 (5.5)", "2.0"] and z_row.endswith("| 1.00 |")
    assert y_row.split(" | ")[1:5] == ["1", "5.0", "2.0 (2.0)", "2.0"] and y_row.endswith("| 0.00 |")


@pytest.mark.timeout(300)
def test_hand_dagger_episodes_are_the_clone_then_the_planner(tmp_path, native_envs):
    """Each episode is the clone's for t0 steps, then the planner's, and the whole is an
    episode of the env (its replay from the reset ends where it says); a rerun continues
    the file, other settings are refused in one line; hand_bc_expert --more fits only the
    planner's steps."""
    import os

    from experiments.hand_bc_expert import dataset
    from experiments.hand_dagger import main
    from goaljax import demofile, expert, mpc

    env = native_envs("hand_block")
    clone = os.path.join(os.path.dirname(expert.__file__), "experts", "hand_block")
    out = str(tmp_path / "dagger.npz")
    tiny = ["--samples", "3", "--horizon", "2"]
    assert main([out, "--task", "hand_block", "--expert", clone, "--goals", "1", *tiny]) == 0
    assert main([out, "--task", "hand_block", "--expert", clone, "--goals", "2", *tiny]) == 0  # continued
    arrays, meta = demofile.load(out, env)
    assert meta["n"] == 2 and len(meta["t0"]) == 2 and meta["by"] == "dagger"
    H = env.episode_length
    pol = expert.load("hand_block", clone, env=env)
    replay = mpc.replayer(env)
    for i, t0 in enumerate(meta["t0"]):
        s0 = jax.jit(env.reset)(jax.random.fold_in(jax.random.PRNGKey(1), i))
        np.testing.assert_array_equal(np.asarray(s0.desired_goal), arrays["g"][i])
        obs, ag, ok = replay(s0, jax.numpy.asarray(arrays["u"][i]))
        np.testing.assert_array_equal(np.asarray(ag), arrays["ag"][i])  # a real episode of the env
        assert float(ok) == arrays["ok"][i]
        if t0 > 0:  # the clone's own first action
            np.testing.assert_allclose(arrays["u"][i][0], np.asarray(pol(s0.obs, s0.desired_goal)), atol=1e-6)
    with pytest.raises(SystemExit, match="other settings") as e:
        main([out, "--task", "hand_block", "--expert", clone, "--goals", "3", "--samples", "4", "--horizon", "2"])
    assert "\n" not in str(e.value)
    o, g, a = dataset(arrays, "own", meta["t0"])
    assert len(o) == sum(H - t for t in meta["t0"])
    np.testing.assert_array_equal(a[: H - meta["t0"][0]], arrays["u"][0][meta["t0"][0]:])
    plain = str(tmp_path / "plain.npz")  # a demo file without t0 is not taken as DAgger data
    demofile.save(plain, arrays, {"task": "hand_block", "n": 2})
    from experiments.hand_bc_expert import main as bc_main
    with pytest.raises(SystemExit, match="no t0") as e:
        bc_main([plain, "--task", "hand_block", "--more", plain])
    assert "\n" not in str(e.value)


def test_hand_mpc_library_picks_the_demos_nearest_in_the_motion_asked():
    """The asked motion is the goal's offset from the object's start and the rotation from
    the start's orientation to the goal's (q and -q alike); nearest by 1 cm + 0.1 rad."""
    from experiments.hand_mpc_library import motion, nearest

    turn = lambda a: np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])  # about z
    start = np.concatenate([[1.0, 0.9, 0.2], turn(0.5)])
    goal = np.concatenate([[1.0, 0.87, 0.23], turn(1.5)])  # 3 cm along -y and 3 cm up, a 1 rad turn
    off, rot = motion(start[None], goal[None])
    np.testing.assert_allclose(off[0], [0.0, -0.03, 0.03], atol=1e-12)
    np.testing.assert_allclose(rot[0], turn(1.0), atol=1e-12)
    lib_start = np.stack([np.concatenate([[1.0, 0.9, 0.2], turn(0.0)])] * 4)
    lib_goal = np.stack([
        np.concatenate([[1.0, 0.90, 0.20], turn(1.0)]),  # the same turn, no offset: 4.2 units off
        np.concatenate([[1.0, 0.87, 0.23], turn(1.0)]),  # the very motion
        np.concatenate([[1.0, 0.87, 0.23], -turn(1.1)]),  # -q of a 1.1 rad turn: 0.1 rad off, 1 unit
        np.concatenate([[1.0, 0.87, 0.23], turn(3.0)]),  # 2 rad off: 20 units
    ])
    assert nearest(start, goal, lib_start, lib_goal, 4).tolist() == [1, 2, 0, 3]


def test_hand_mpc_mjx_refuses_a_file_not_planned_on_the_pruned_model():
    import os

    from experiments.hand_mpc_mjx import main

    ref = os.path.join(os.path.dirname(__file__), "..", "experiments", "results", "hand_mpc_demos", "hand_block.npz")
    with pytest.raises(SystemExit, match="not a goaljax.mpc file planned on the pruned model"):
        main([ref, "--task", "hand_block"])


def test_expert_demo_compare_describes_a_hand_made_episode():
    from experiments.expert_demo_compare import describe

    T, n = 4, 2
    obs = np.zeros((T + 1, n, 25), np.float32)
    obs[:, :, 5] = 0.425
    obs[2:4, 0, 5] = 0.45           # episode 0: lifted after step 2, dropped after step 4
    obs[1:, 1, 0] = [0.1, 0.2, 0.3, 0.4]  # episode 1: the gripper moves 0.4 m along x
    act = np.zeros((T, n, 4), np.float32)
    act[:, 0, 3] = [1, -1, -1, 1]   # two gripper sign changes
    act[:, 1, 0] = [0, 1, 0, 1]     # |Δa| on x: 1, 1, 1 -> jerk 1/3 over three move dims
    goal = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.425]], np.float32)
    ag = obs[:, :, 3:6].copy()
    ag[1:, 1] = goal[1]             # episode 1 at its goal from step 1
    f = describe(obs, act, ag, goal, np.array([False, True]), 0.435)
    np.testing.assert_array_equal(f["lifted_goal"], [True, False])
    np.testing.assert_allclose(f["at_goal"], [0.0, 1.0])
    assert np.isnan(f["t_goal"][0]) and f["t_goal"][1] == 1
    assert f["t_lift"][0] == 2 and np.isnan(f["t_lift"][1])
    np.testing.assert_array_equal(f["drop"], [1.0, 0.0])
    np.testing.assert_array_equal(f["grip_flips"], [2.0, 0.0])
    np.testing.assert_allclose(f["jerk"], [0.0, 1 / 3], rtol=1e-6)
    np.testing.assert_allclose(f["path"], [0.0, 0.4], rtol=1e-6)
