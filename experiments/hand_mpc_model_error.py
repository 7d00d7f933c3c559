"""How far the MPC demonstrator's planning model is from the env's own, where it matters.

The planner (``goaljax.mpc``) predicts the object over ``--horizon`` env steps on a
coarser model (``--plan_timestep``, 0.008 s against the env's 0.002 s). This takes the
demos of a demo file recorded by it, re-executes each on the env's own model (MuJoCo C,
checked bit-identical to the file's last pose), and at several env steps t replays the
demo's own next ``--horizon`` actions open loop from the exact state twice: on the
planning model and on the env's model. It prints, per t, how far apart the object ends
(position, rotation angle), the mean signed difference, and how far the object moved in
that window; and, as the baseline for chaos, the same env-model replay from a state
whose qpos is perturbed by ``--perturb`` (if that diverges as much, no model could
predict better).

    python -m experiments.hand_mpc_model_error experiments/results/hand_mpc_demos/hand_block.npz --demos 40
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from goaljax import mpc
from goaljax.envs import make


def main(argv=None) -> None:
    import mujoco

    from goaljax.envs.physics.base import STATE_SPEC

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("file", help="a demo file written by python -m goaljax.mpc")
    p.add_argument("--demos", type=int, default=40, help="the file's first N demos")
    p.add_argument("--at", default="0,24,48,72", help="env steps at which a window starts")
    p.add_argument("--perturb", type=float, default=1e-6, help="qpos perturbation of the chaos baseline")
    a = p.parse_args(argv)
    with np.load(a.file, allow_pickle=False) as z:
        U, ag = np.asarray(z["u"]), np.asarray(z["ag"])
        meta = json.loads(str(z["meta"]))
    env = make(meta["task"], "native", model=meta["model"], num_threads=1)
    cfg = mpc.recorded(meta["planner"])  # the planner as the file was planned
    planner = mpc.Planner(env, cfg)
    m, pm, oq, sub, H = planner.m, planner.plan_m, planner.obj_q, planner.plan_sub, env.episode_length
    starts = [int(t) for t in a.at.split(",")]
    d, dp, dr, dc = (mujoco.MjData(x) for x in (m, pm, m, m))
    full = np.empty(planner.nfull)
    rng = np.random.default_rng(0)
    rows = {t: [] for t in starts}
    reset = jax.jit(env.reset)
    n = min(a.demos, len(U))
    for i in range(n):
        s0 = reset(jax.random.fold_in(jax.random.PRNGKey(meta["seed"]), i))
        mujoco.mj_setState(m, d, np.asarray(env.backend.to_state_row(s0.physics), np.float64), STATE_SPEC)
        for t in range(H):
            if t in rows:
                mujoco.mj_getState(m, d, full, mujoco.mjtState.mjSTATE_FULLPHYSICS)
                for x, mx in ((dp, pm), (dr, m), (dc, m)):
                    mujoco.mj_setState(mx, x, full, mujoco.mjtState.mjSTATE_FULLPHYSICS)
                    x.qacc_warmstart[:] = d.qacc_warmstart
                dc.qpos[:] += a.perturb * rng.standard_normal(m.nq)
                for k in range(t, min(t + cfg.horizon, H)):
                    c = planner.ctrl(U[i, k].astype(np.float64))
                    dp.ctrl[:] = dr.ctrl[:] = dc.ctrl[:] = c
                    mujoco.mj_step(pm, dp, nstep=sub)
                    mujoco.mj_step(m, dr, nstep=env.n_substeps)
                    mujoco.mj_step(m, dc, nstep=env.n_substeps)
                obj = lambda x: x.qpos[oq: oq + 7].copy()
                e = obj(dp)[:3] - obj(dr)[:3]
                rows[t].append([*e, np.linalg.norm(e), mpc.quat_angle(obj(dp)[3:], obj(dr)[3:]),
                                np.linalg.norm(obj(dc)[:3] - obj(dr)[:3]), mpc.quat_angle(obj(dc)[3:], obj(dr)[3:]),
                                np.linalg.norm(obj(dr)[:3] - d.qpos[oq: oq + 3])])
            d.ctrl[:] = planner.ctrl(U[i, t].astype(np.float64))
            mujoco.mj_step(m, d, nstep=env.n_substeps)
        if np.any(d.qpos[oq: oq + 7].astype(np.float32) != ag[i, -1]):
            raise SystemExit(f"demo {i}: re-executed on the env's model it does not end where the file says")
    print(f"{a.file}: {n} demos re-executed bit for bit; windows of {cfg.horizon} env steps, planning model "
          f"{pm.opt.timestep:g} s x {sub} vs the env's {m.opt.timestep:g} s x {env.n_substeps}\n")
    print("| window from env step | planning model vs env: median position (cm) | 90th pct (cm) | mean signed x / y / z "
          "(cm) | median rotation (rad) | chaos baseline: median position (cm) / rotation (rad) | object moved, median (cm) |")
    print("|---|---|---|---|---|---|---|")
    for t, v in rows.items():
        v = np.asarray(v)
        s = 100 * v[:, :3].mean(0)
        print(f"| {t} | {100 * np.median(v[:, 3]):.2f} | {100 * np.quantile(v[:, 3], 0.9):.2f} | "
              f"{s[0]:+.2f} / {s[1]:+.2f} / {s[2]:+.2f} | {np.median(v[:, 4]):.3f} | "
              f"{100 * np.median(v[:, 5]):.4f} / {np.median(v[:, 6]):.5f} | {100 * np.median(v[:, 7]):.2f} |")


if __name__ == "__main__":
    main()
