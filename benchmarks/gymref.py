"""The gymnasium-robotics reference envs, made to run with mujoco 4 (tests and benchmarks only).

gymnasium-robotics 1.4.2's joint helpers (utils/mujoco_utils.py:142,167,192,213) assert
``joint_type in (mjJNT_HINGE, mjJNT_SLIDE)`` with a numpy int; mujoco 4's enum does not
compare equal to it that way round, so every env fails at setup (docs/envs.md, "The reference").
``patch()`` rebinds those four helpers with the same logic on ``int(joint_type)``; no
installed file is touched and the library never imports this module.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

IDS = {
    "fetch_reach": "FetchReach-v4",
    "fetch_push": "FetchPush-v4",
    "fetch_pick_place": "FetchPickAndPlace-v4",
    "fetch_slide": "FetchSlide-v4",
    "hand_reach": "HandReach-v3",
    "hand_block": "HandManipulateBlock-v1",
    "hand_egg": "HandManipulateEgg-v1",
    "hand_pen": "HandManipulatePen-v1",
}

_J = mujoco.mjtJoint
_QDIM = {int(_J.mjJNT_FREE): 7, int(_J.mjJNT_BALL): 4, int(_J.mjJNT_HINGE): 1, int(_J.mjJNT_SLIDE): 1}
_VDIM = {int(_J.mjJNT_FREE): 6, int(_J.mjJNT_BALL): 3, int(_J.mjJNT_HINGE): 1, int(_J.mjJNT_SLIDE): 1}


def _span(model, name, vel, getter=False):
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    assert j != -1, f"Joint with name '{name}' is not part of the model!"
    kind = int(model.jnt_type[j])
    n = _VDIM[kind] if vel else _QDIM[kind]
    if vel and getter and kind == int(_J.mjJNT_BALL):
        n = 4  # the reference's get_joint_qvel reads 4 numbers for a ball joint: kept
    start = model.jnt_dofadr[j] if vel else model.jnt_qposadr[j]
    return start, n


def _setter(vel):
    def set_joint(model, data, name, value):
        a, n = _span(model, name, vel)
        value = np.array(value)
        if n > 1:
            assert value.shape == (n,), f"Value has incorrect shape {name}: {value}"
        (data.qvel if vel else data.qpos)[a : a + n] = value

    return set_joint


def _getter(vel):
    def get_joint(model, data, name):
        a, n = _span(model, name, vel, getter=True)
        return (data.qvel if vel else data.qpos)[a : a + n].copy()

    return get_joint


@functools.lru_cache(maxsize=None)
def patch() -> None:
    from gymnasium_robotics.utils import mujoco_utils as mu

    mu.set_joint_qpos, mu.set_joint_qvel = _setter(False), _setter(True)
    mu.get_joint_qpos, mu.get_joint_qvel = _getter(False), _getter(True)


def make(task: str):
    """The unwrapped gymnasium-robotics env for one of our task names."""
    patch()
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make(IDS[task]).unwrapped


def state_row(env) -> np.ndarray:
    m, d = env.model, env.data
    row = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION))
    mujoco.mj_getState(m, d, row, mujoco.mjtState.mjSTATE_INTEGRATION)
    return row
