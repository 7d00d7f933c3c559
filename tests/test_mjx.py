"""MJX backend vs native on the same pruned model (small CI version of
benchmarks/fetch_models.py, which runs 256 paired episodes per task)."""

import jax
import numpy as np
import pytest

from goaljax.envs import make
from goaljax.envs.scripted import controller

N = 32  # paired episodes per task in CI
POS_TOL = 1e-4  # metres, grip and object positions over the first 5 steps (measured 3.6e-7)


def paired(env, n, policy):
    @jax.jit
    def run(key):
        s = jax.vmap(env.reset)(jax.random.split(key, n))

        def body(s, _):
            s = jax.vmap(env.step)(s, jax.vmap(policy)(s.obs, s.desired_goal))
            return s, s.obs

        s, obs = jax.lax.scan(body, s, None, env.episode_length)
        return s.success, obs

    return jax.tree.map(np.asarray, run(jax.random.PRNGKey(42)))


@pytest.mark.timeout(900)
@pytest.mark.parametrize("task", ["fetch_push", "fetch_pick_place"])
def test_mjx_tracks_native_and_agrees_on_success(task):
    pol = controller(task)
    s_nat, o_nat = paired(make(task, "native", model="pruned"), N, pol)
    s_mjx, o_mjx = paired(make(task, "mjx", model="pruned"), N, pol)
    assert np.isfinite(o_mjx).all()
    pos = np.r_[0:3, 3:6]  # grip and object positions
    gap = np.abs(o_nat[:5][..., pos] - o_mjx[:5][..., pos]).max()
    assert gap < POS_TOL, gap
    agree = (s_nat == s_mjx).mean()
    print(f"{task}: native {s_nat.mean():.3f} mjx {s_mjx.mean():.3f} agree {agree:.3f} gap5 {gap:.1e}")
    assert agree >= 0.9 and s_mjx.mean() >= 0.85


def test_mjx_state_row_roundtrip():
    env = make("fetch_push", "mjx", model="pruned")
    row = env.setup.reset_row
    back = env.backend.to_state_row(env.backend.from_state_row(row))
    np.testing.assert_allclose(back, row, atol=1e-6)  # float32 carry of a float64 row
