"""Scripted controllers (Fetch, point2d, hand_reach): pure JAX policies ``(obs, goal) -> action`` on one example.

They read the phase of the task from the observation alone (no memory), so they can
replay any episode from its initial state inside the graph: test oracles, and a
fallback demonstrator (``--expert scripted``). Observation layout: fetch.py ``_obs``.
hand_reach's holds actuator targets fitted per goal family (``hand_reach``, open loop).
"""

from __future__ import annotations

import functools
import os

import jax.numpy as jnp
import numpy as np

from goaljax.envs.hand import reach_goal_family

STEP = 0.05  # metres of mocap motion per unit action (fetch_env.py:92)


def _move(grip, target, gain=1.0):
    return jnp.clip(gain * (target - grip) / STEP, -1.0, 1.0)


def reach(obs, goal):
    return jnp.concatenate([_move(obs[:3], goal), jnp.zeros(1)])


def _push_like(obs, goal, behind=0.06, hover=0.08, speed=1.0):
    grip, obj = obs[:3], obs[3:6]
    d = goal[:2] - obj[:2]
    u = d / (jnp.linalg.norm(d) + 1e-6)
    pre = obj[:2] - behind * u  # where the gripper stands to push the object goalwards
    off = grip[:2] - pre
    along = jnp.dot(grip[:2] - obj[:2], u)  # < 0: behind the object
    lateral = jnp.linalg.norm((grip[:2] - obj[:2]) - along * u)
    low = obj[2]
    aligned = (lateral < 0.015) & (along < -0.02) & (grip[2] < low + 0.02)
    far = jnp.linalg.norm(off) > 0.015
    # not aligned: rise clear of the object, fly over the pre-push point, go down
    high = grip[2] > low + 0.6 * hover
    fly = jnp.concatenate([jnp.where(high, pre, grip[:2]), (low + hover)[None]])
    down = jnp.concatenate([pre, low[None]])
    approach = jnp.where(far, fly, down)
    # aligned: push through the object towards the goal at table height
    push = jnp.concatenate([goal[:2] - 0.9 * behind * u, low[None]])
    target = jnp.where(aligned, push, approach)
    mv = jnp.where(aligned, _move(grip, target, gain=0.5) * speed, _move(grip, target))
    return jnp.concatenate([mv, jnp.zeros(1)])


def push(obs, goal):
    return _push_like(obs, goal)


def slide(obs, goal, mu_g=0.1 * 9.81):
    """Hit the puck so that friction stops it at the goal: v = sqrt(2 mu g D) (Slide's
    table and puck have friction 0.1), pushing at that speed until it runs ahead."""
    grip, obj = obs[:3], obs[3:6]
    d = goal[:2] - obj[:2]
    dist = jnp.linalg.norm(d)
    u = d / (dist + 1e-6)
    v = jnp.sqrt(2.0 * mu_g * dist) * 0.04 / STEP  # m/s → action units per 0.04 s step
    base = _push_like(obs, goal, behind=0.05)
    along = jnp.dot(grip[:2] - obj[:2], u)
    lateral = jnp.linalg.norm((grip[:2] - obj[:2]) - along * u)
    aligned = (lateral < 0.015) & (along < -0.02) & (grip[2] < obj[2] + 0.02)
    hit = jnp.concatenate([jnp.clip(v, 0.0, 1.0) * u, _move(grip[2:], obj[2:]), jnp.zeros(1)])
    return jnp.where(aligned, hit, base)


def pick_place(obs, goal):
    grip, obj, rel, fingers = obs[:3], obs[3:6], obs[6:9], obs[9:11]
    width = fingers.sum()
    held = jnp.linalg.norm(rel) < 0.02  # object between the fingers
    xy_ok = jnp.linalg.norm(rel[:2]) < 0.01
    # phase 1: over the object, open; phase 2: down to it, open; 3: close; 4: carry
    hover = jnp.concatenate([obj[:2], (obj[2] + 0.06)[None]])
    target = jnp.where(xy_ok, obj, hover)
    approach = jnp.concatenate([_move(grip, target), jnp.ones(1)])
    closing = jnp.concatenate([jnp.zeros(3), -jnp.ones(1)])
    carry = jnp.concatenate([_move(grip, goal + (grip - obj)), -jnp.ones(1)])
    return jnp.where(held, jnp.where(width > 0.06, closing, carry), approach)


def point2d(obs, goal, step=0.05):
    """Straight to the goal at full speed, then hold (point2d moves 0.05 per unit action)."""
    return jnp.clip((goal - obs) / step, -1.0, 1.0)


HAND_REACH_DEMO = os.path.join(os.path.dirname(__file__), "hand_reach_demo.npz")
HAND_REACH_JITTER = 0.005  # m: the meeting point's N(0, σ²) jitter (reach.py), the feature scale


def hand_reach_features(delta, degree: int):
    """[1, δ/σ, for degree ≥ 2 the 6 products (δ/σ)_i (δ/σ)_j (i ≤ j), for degree 3 the 10
    products (δ/σ)_i (δ/σ)_j (δ/σ)_k (i ≤ j ≤ k)] of a thumb-goal offset δ (…, 3); NumPy or
    JAX arrays alike. Each degree appends columns, so a lower-degree model is the
    higher-degree one with zero rows for the new terms."""
    xp = np if isinstance(delta, np.ndarray) else jnp
    d = delta / HAND_REACH_JITTER
    cols = [xp.ones(d.shape[:-1] + (1,), d.dtype), d]
    if degree >= 2:
        cols.append(xp.stack([d[..., i] * d[..., j] for i in range(3) for j in range(i, 3)], -1))
    if degree >= 3:
        cols.append(xp.stack([d[..., i] * d[..., j] * d[..., k] for i in range(3) for j in range(i, 3)
                              for k in range(j, 3)], -1))
    return xp.concatenate(cols, -1)


@functools.lru_cache(maxsize=None)
def _hand_reach_model(path: str = HAND_REACH_DEMO) -> dict:
    with np.load(path) as z:
        m = {k: z[k].astype(np.float32) for k in ("W", "ref", "c_init", "initial_goal", "ctrl_lo", "ctrl_hi")}
        m["degree"] = int(z["degree"])
    return m


def hand_reach(obs, goal):
    """Constant actuator targets fitted per goal family (experiments/hand_reach_demo.py:
    the simulated best held ctrl, a polynomial in the thumb goal's offset from the family's
    mean). The family is read off the goal: the finger whose target left its initial
    position (none: all back to initial). Open loop: ``obs`` is not read (fingertip
    feedback through the family's mean Jacobian made it worse: docs/experts.md)."""
    del obs
    M = _hand_reach_model()
    W, ref = jnp.asarray(M["W"]), jnp.asarray(M["ref"])  # numpy cached, not traced values
    f = reach_goal_family(goal, M["initial_goal"])
    fi = jnp.maximum(f, 0)  # the home family's -1 picks c_init below
    ctrl = jnp.where(f < 0, M["c_init"], hand_reach_features(goal.reshape(5, 3)[4] - ref[fi], M["degree"]) @ W[fi])
    lo, hi = M["ctrl_lo"], M["ctrl_hi"]
    return jnp.clip((2 * ctrl - hi - lo) / (hi - lo), -1.0, 1.0)  # inverse of hand.py's centre + a·half-range


CONTROLLERS = {"point2d": point2d, "fetch_reach": reach, "fetch_push": push, "fetch_pick_place": pick_place, "fetch_slide": slide, "hand_reach": hand_reach}


def controller(task: str):
    if task not in CONTROLLERS:
        raise ValueError(f"no scripted controller for {task!r}; available: {', '.join(CONTROLLERS)}")
    return CONTROLLERS[task]
