"""Do the MPC demonstrator's demos still meet their goals when MJX replays them?

On an accelerator the envs step on MJX (pruned model, float32) while ``--expert mpc``
plans on MuJoCo C (``goaljax.mpc``: the env's own model, here the pruned one, float64)
and the demo that enters Ω is the env's replay of the planned actions, open loop. This
replays a demo file recorded on the pruned model (``python -m goaljax.mpc --model
pruned``) through the MJX env from the same start states (goal i's
``fold_in(PRNGKey(seed), i)`` reset natively, carried over as a state row) and reports,
per demo, whether MuJoCo C and MJX met the goal, and how far apart the object ends up
along the episode.

    python -m goaljax.mpc --task hand_block --goals 40 --model pruned --out experiments/results/hand_mpc_mjx/hand_block_pruned.npz
    python -m experiments.hand_mpc_mjx experiments/results/hand_mpc_mjx/hand_block_pruned.npz --task hand_block
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from goaljax import demofile


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.hand_mpc_mjx", description=__doc__.split("\n")[0])
    p.add_argument("demos", help="a goaljax.mpc demo file recorded with --model pruned")
    p.add_argument("--task", required=True, choices=("hand_block", "hand_egg", "hand_pen"))
    p.add_argument("--batch", type=int, default=20, help="demos replayed side by side (XLA:CPU: at most 32)")
    p.add_argument("--out", default=None, help="JSON summary (default: beside the demo file)")
    a = p.parse_args(argv)
    import jax
    import jax.numpy as jnp

    from goaljax.envs import make

    nat, mj = make(a.task, "native", model="pruned", num_threads=1), make(a.task, "mjx", model="pruned")
    arrays, meta = demofile.load(a.demos, nat)
    if meta.get("by") != "mpc" or meta.get("model") != "pruned":
        raise SystemExit(f"error: {a.demos} is not a goaljax.mpc file planned on the pruned model "
                         "(python -m goaljax.mpc --model pruned)")
    n, H = arrays["ok"].shape[0], nat.episode_length
    reset = jax.jit(jax.vmap(nat.reset))
    base = jax.random.PRNGKey(meta["seed"])

    def replay(s0, u):
        def body(s, act):
            s = jax.vmap(mj.step)(s, act)
            return s, s.achieved_goal

        s_T, ag = jax.lax.scan(body, s0, jnp.swapaxes(u, 0, 1))
        return jnp.swapaxes(ag, 0, 1), s_T.success

    replay = jax.jit(replay)
    ag_m, ok_m = [], []
    t0 = time.time()
    for lo in range(0, n, a.batch):
        idx = np.arange(lo, min(lo + a.batch, n))
        idx_full = np.concatenate([idx, np.repeat(idx[-1], a.batch - len(idx))])  # one compiled shape
        s = reset(jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(idx_full)))
        np.testing.assert_allclose(np.asarray(s.desired_goal)[: len(idx)], arrays["g"][idx], atol=1e-6)
        sm = jax.vmap(mj.reset_to)(mj.backend.from_state_row(np.asarray(nat.backend.to_state_row(s.physics))),
                                   s.desired_goal)
        ag, ok = replay(sm, jnp.asarray(arrays["u"][idx_full]))
        ag_m.append(np.asarray(ag)[: len(idx)])
        ok_m.append(np.asarray(ok)[: len(idx)] > 0.5)
        print(f"replayed {idx[-1] + 1} of {n} on MJX ({time.time() - t0:.0f} s)", file=sys.stderr, flush=True)
    ag_m, ok_m = np.concatenate(ag_m), np.concatenate(ok_m)
    ok_c = arrays["ok"] > 0.5
    gap = np.linalg.norm(arrays["ag"][:, 1:, :3] - ag_m[..., :3], axis=-1)  # (n, H) object position, m
    d_pos, d_rot = (np.asarray(x) for x in nat.goal_distances(jnp.asarray(ag_m[:, -1]), jnp.asarray(arrays["g"])))
    steps = [s for s in (1, 5, 10, 25, 50, H) if s <= H]
    out = {"demos": a.demos, "task": a.task, "n": int(n),
           "met_c": int(ok_c.sum()), "met_mjx": int(ok_m.sum()),
           "met_both": int((ok_c & ok_m).sum()), "met_only_c": int((ok_c & ~ok_m).sum()),
           "met_only_mjx": int((~ok_c & ok_m).sum()),
           "position_gap_cm_median": {str(s): round(float(np.median(gap[:, s - 1])) * 100, 3) for s in steps},
           "position_gap_cm_p90": {str(s): round(float(np.percentile(gap[:, s - 1], 90)) * 100, 3) for s in steps},
           "mjx_final_d_pos_cm_median": round(float(np.median(d_pos)) * 100, 3),
           "mjx_final_d_rot_median": round(float(np.median(d_rot)), 4),
           "seconds": round(time.time() - t0, 1)}
    path = a.out or os.path.join(os.path.dirname(os.path.abspath(a.demos)), "mjx_replay.json")
    with open(path + ".tmp", "w") as f:
        json.dump(out, f, indent=1)
    os.replace(path + ".tmp", path)
    print(json.dumps(out, indent=1))
    print(f"MuJoCo C met {out['met_c']} of {n}, their MJX replays {out['met_mjx']} (both {out['met_both']}); "
          f"the object {out['position_gap_cm_median'][str(H)]} cm apart at the end (median)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
