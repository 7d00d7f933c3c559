"""How the pruned Fetch model and the MJX backend compare with the reference.

For each task, on the same initial states and goals (same keys; the pruned model's
reset maps the reference's settled state, fetch_pruned.py):

1. gripper tracking: the grip site of the pruned model vs the reference model under the
   same uniform random actions (mean / max over steps and episodes, metres);
2. scripted-controller success of the reference model vs the pruned model (native);
3. paired episodes native-pruned vs mjx-pruned: fraction of pairs whose final success
   agrees, and the largest observation gap over the first 5 steps.

    python -m benchmarks.fetch_models --episodes 256 [--tasks fetch_push,...]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from goaljax.envs import make
from goaljax.envs.scripted import controller

TASKS = ["fetch_reach", "fetch_push", "fetch_pick_place", "fetch_slide"]


def episodes(env, key, n, policy=None, chunk=None):
    """Final success and per-step obs of n episodes (vmap + scan), ``chunk`` envs per call.

    Each episode's reset and random actions come from its own key, so results do not
    depend on the chunking (MJX runs in chunks: large MJX batches deadlock XLA:CPU here).
    """
    chunk = chunk or n

    @jax.jit
    def run(keys):
        s = jax.vmap(env.reset)(keys)

        def body(s, t):
            if policy is None:
                k = jax.vmap(lambda k: jax.random.fold_in(k, t))(keys)
                a = jax.vmap(lambda k: jax.random.uniform(k, (env.action_size,), minval=-1.0, maxval=1.0))(k)
            else:
                a = jax.vmap(policy)(s.obs, s.desired_goal)
            s = jax.vmap(env.step)(s, a)
            return s, s.obs

        s, obs = jax.lax.scan(body, s, jnp.arange(env.episode_length))
        return s.success, obs

    keys = jax.random.split(key, n)
    parts = [jax.block_until_ready(run(keys[i : i + chunk])) for i in range(0, n, chunk)]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts], axis=1)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--mjx_episodes", type=int, default=None, help="default: --episodes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mjx_chunk", type=int, default=32, help="MJX envs per call (XLA:CPU deadlocks at 256)")
    args = p.parse_args(argv)
    n, nm = args.episodes, args.mjx_episodes or args.episodes
    key = jax.random.PRNGKey(args.seed)
    rows = []
    for task in args.tasks.split(","):
        t0 = time.time()
        ref = make(task, "native", model="reference")
        nat = make(task, "native", model="pruned")
        pol = controller(task)
        _, o_ref = episodes(ref, key, n)
        _, o_pr = episodes(nat, key, n)
        err = np.linalg.norm(o_ref[..., :3] - o_pr[..., :3], axis=-1)
        s_ref, _ = episodes(ref, key, n, pol)
        s_nat, o_nat = episodes(nat, key, nm, pol)
        mx = make(task, "mjx", model="pruned")
        s_mjx, o_mjx = episodes(mx, key, nm, pol, chunk=args.mjx_chunk)
        gap5 = np.abs(o_nat[:5] - o_mjx[:5]).max()
        rows.append((task, err.mean(), err.max(), s_ref.mean(), s_nat.mean(), s_mjx.mean(),
                     (s_nat == s_mjx).mean(), gap5, time.time() - t0))
        print(f"{task}: done in {rows[-1][-1]:.0f}s", flush=True)
    print(f"\n{n} episodes per model ({nm} paired native/mjx episodes), seed {args.seed}, "
          f"jax {jax.__version__}, backend {jax.default_backend()}\n")
    print("| task | grip tracking pruned vs reference, mean / max (mm) | scripted success reference | "
          "pruned (native) | pruned (mjx) | native/mjx pairs agreeing | max obs gap, first 5 steps |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {1e3 * r[1]:.1f} / {1e3 * r[2]:.1f} | {r[3]:.3f} | {r[4]:.3f} | {r[5]:.3f} | "
              f"{r[6]:.3f} | {r[7]:.1e} |")


if __name__ == "__main__":
    main()
