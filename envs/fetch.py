"""Fetch goal tasks (FetchReach/Push/PickAndPlace/Slide-v4 of gymnasium-robotics 1.4.2).

Everything the reference does per step is reproduced (file:line refer to
gymnasium_robotics 1.4.2): the action is clipped (robot_env.py:132); the mocap is
re-seated on ``robot0:gripper_link``'s pose and moved by 0.05·a[:3], its quaternion
gets ``+ [1, 0, 1, 0]`` un-normalised (fetch_env.py:85-105, mujoco_utils.py:51-107);
PickAndPlace's two position actuators get ``finger qpos + a[3]`` (ctrl_set_action);
20 substeps; a blocked gripper's finger joints are pinned to 0 then ``mj_forward``
(fetch_env.py:295-303). Quirks kept because they change numbers:

* PickAndPlace runs no ``mj_forward`` after stepping, so its observation reads site
  poses and Jacobians from the state *before the last substep* (with current qvel).
* The initial state is the one left by the settling in ``_env_setup``: qvel is not
  zero and the fingers are not pinned yet (fetch_env.py:404-428 steps 10 times with
  the mocap moved, and does not reset qvel).
* ``initial_gripper_xpos`` (goal and object sampling centre) is the grip *site*.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from goaljax.envs.assets import load_spec
from goaljax.envs.base import GoalEnv, State
from goaljax.envs.physics.base import PhysicsSpec, qpos_adr, dof_adr, STATE_SPEC, state_size
from goaljax.envs.rotations import mat2euler

OBJ_JOINT = "object0:joint"
FINGERS = ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint")  # robot_get_obs order


@dataclasses.dataclass(frozen=True)
class FetchTask:
    xml: str
    initial_qpos: dict
    has_object: bool
    block_gripper: bool
    gripper_extra_height: float
    target_in_the_air: bool
    target_offset: tuple
    obj_range: float
    target_range: float
    distance_threshold: float = 0.05
    n_substeps: int = 20
    episode_length: int = 50


_ARM_START = {"robot0:slide0": 0.405, "robot0:slide1": 0.48, "robot0:slide2": 0.0}
TASKS = {
    # fetch/reach.py:126-142
    "fetch_reach": FetchTask(
        "fetch/reach.xml", {"robot0:slide0": 0.4049, "robot0:slide1": 0.48, "robot0:slide2": 0.0},
        False, True, 0.2, True, (0.0, 0.0, 0.0), 0.15, 0.15,
    ),
    # fetch/push.py:168-185
    "fetch_push": FetchTask(
        "fetch/push.xml", {**_ARM_START, OBJ_JOINT: [1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0]},
        True, True, 0.0, False, (0.0, 0.0, 0.0), 0.15, 0.15,
    ),
    # fetch/pick_and_place.py:140-157
    "fetch_pick_place": FetchTask(
        "fetch/pick_and_place.xml", {**_ARM_START, OBJ_JOINT: [1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0]},
        True, False, 0.2, True, (0.0, 0.0, 0.0), 0.15, 0.15,
    ),
    # fetch/slide.py:167-184
    "fetch_slide": FetchTask(
        "fetch/slide.xml",
        {"robot0:slide0": 0.05, "robot0:slide1": 0.48, "robot0:slide2": 0.0,
         OBJ_JOINT: [1.7, 1.1, 0.41, 1.0, 0.0, 0.0, 0.0]},
        True, True, -0.02, False, (0.4, 0.0, 0.0), 0.1, 0.3,
    ),
}

Model = Literal["reference", "pruned"]


def build_model(task: FetchTask, model: Model) -> mujoco.MjModel:
    spec = load_spec(task.xml)
    if model == "pruned":
        from goaljax.envs.fetch_pruned import prune

        prune(spec)
    m = spec.compile()
    # reset_mocap_welds (mujoco_utils.py:74-80): eq_data[:7] = [0,0,0, 0,0,0, 1] on welds,
    # i.e. identity relative pose (relquat becomes [1, 0, 0, 0]).
    for i in range(m.neq):
        if m.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
            m.eq_data[i, :7] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    return m


@dataclasses.dataclass(frozen=True)
class Setup:
    """Host-side results of the reference's one-time ``_env_setup`` (fetch_env.py:404-428)."""

    reset_row: np.ndarray  # float64 integration state after _reset_sim's restore, object at grip xy
    initial_gripper_xpos: np.ndarray
    height_offset: float


def _settle(m: mujoco.MjModel, task: FetchTask) -> mujoco.MjData:
    """The reference's ``_env_setup``: initial joints, mocap to the start pose, 10 steps."""
    d = mujoco.MjData(m)
    for name, value in task.initial_qpos.items():
        a = qpos_adr(m, name)
        v = np.atleast_1d(np.asarray(value, np.float64))
        d.qpos[a : a + v.size] = v
    mujoco.mj_forward(m, d)
    grip = d.site("robot0:grip").xpos
    d.mocap_pos[0] = np.array([-0.498, 0.005, -0.431 + task.gripper_extra_height]) + grip
    d.mocap_quat[0] = [1.0, 0.0, 1.0, 0.0]
    for _ in range(10):
        mujoco.mj_step(m, d, nstep=task.n_substeps)
    return d


def run_setup(m: mujoco.MjModel, task: FetchTask, model: Model = "reference") -> Setup:
    ref_m = m if model == "reference" else build_model(task, "reference")
    ref_d = _settle(ref_m, task)
    initial_gripper_xpos = ref_d.site("robot0:grip").xpos.copy()
    height_offset = float(ref_d.site("object0").xpos[2]) if task.has_object else 0.0
    if model == "reference":
        d = ref_d
    else:
        from goaljax.envs.fetch_pruned import map_settled_state

        d = mujoco.MjData(m)
        joints = FINGERS + ((OBJ_JOINT,) if task.has_object else ())
        map_settled_state(ref_m, ref_d, m, d, joints)
    t0, q0, v0 = d.time, d.qpos.copy(), d.qvel.copy()
    # _reset_sim (fetch_env.py:375-402): mj_resetData, restore time/qpos/qvel.
    mujoco.mj_resetData(m, d)
    d.time, d.qpos[:], d.qvel[:] = t0, q0, v0
    if task.has_object:
        a = qpos_adr(m, OBJ_JOINT)
        d.qpos[a : a + 2] = initial_gripper_xpos[:2]  # + the sampled offset, at reset
    row = np.empty(state_size(m))
    mujoco.mj_getState(m, d, row, STATE_SPEC)
    return Setup(row, initial_gripper_xpos, height_offset)


class FetchEnv(GoalEnv):
    def __init__(self, name: str, backend_cls, model: Model, **backend_kw):
        self.name, self.task = name, TASKS[name]
        self.model = model
        task = self.task
        self.mj_model = build_model(task, model)
        self.setup = run_setup(self.mj_model, task, model)
        m = self.mj_model
        sites = ("robot0:grip", "object0") if task.has_object else ("robot0:grip",)
        self.spec = PhysicsSpec(
            model=m,
            n_substeps=task.n_substeps,
            sites=sites,
            mocap_body="robot0:gripper_link",
            mocap_scale=(0.05, 0.05, 0.05, 1.0, 1.0, 1.0, 1.0),  # pos_ctrl *= 0.05
            ctrl_mode="relative",
            zero_qpos_after_step=tuple(qpos_adr(m, j) for j in FINGERS) if task.block_gripper else (),
        )
        if m.nu and any(m.actuator_biastype[i] == 0 for i in range(m.nu)):
            raise ValueError("Fetch actuators are expected to be position servos (biastype != 0)")
        self.backend = backend_cls(self.spec, **backend_kw)
        self.physics = self.backend.name
        self._finger_q = np.array([qpos_adr(m, j) for j in FINGERS])
        self._finger_v = np.array([dof_adr(m, j) for j in FINGERS])
        self._obj_q = qpos_adr(m, OBJ_JOINT) if task.has_object else -1
        self.dt = task.n_substeps * float(m.opt.timestep)  # 0.04 s
        self.action_size = 4
        self.observation_size = 25 if task.has_object else 10
        self.goal_size = 3
        self.episode_length = task.episode_length
        self.distance_threshold = task.distance_threshold
        self.initial_gripper_xpos = jnp.asarray(self.setup.initial_gripper_xpos, jnp.float32)

    # ----- sampling (fetch_env.py:153-166, 384-391) ----------------------------------
    def _sample_object_offset(self, key):
        r = self.task.obj_range

        def cond(c):
            return jnp.linalg.norm(c[1]) < 0.1

        def body(c):
            k, _ = c
            k, sub = jax.random.split(k)
            return k, jax.random.uniform(sub, (2,), minval=-r, maxval=r)

        # The reference starts from offset 0 (object at the gripper) and redraws until
        # the object is at least 0.1 from the gripper in xy.
        _, off = jax.lax.while_loop(cond, body, (key, jnp.zeros(2)))
        return off

    def _sample_goal(self, key):
        t = self.task
        k1, k2, k3 = jax.random.split(key, 3)
        goal = self.initial_gripper_xpos + jax.random.uniform(
            k1, (3,), minval=-t.target_range, maxval=t.target_range
        )
        if t.has_object:
            goal = goal + jnp.asarray(t.target_offset, jnp.float32)
            goal = goal.at[2].set(self.setup.height_offset)
            if t.target_in_the_air:
                lift = jax.random.uniform(k3, (), minval=0.0, maxval=0.45)
                goal = goal.at[2].add(jnp.where(jax.random.uniform(k2) < 0.5, lift, 0.0))
        return goal

    # ----- API -------------------------------------------------------------------------
    def reset(self, key: jax.Array) -> State:
        k_obj, k_goal = jax.random.split(key)
        offset = jnp.zeros(self.mj_model.nq, jnp.float32)
        if self.task.has_object:
            offset = offset.at[self._obj_q : self._obj_q + 2].set(self._sample_object_offset(k_obj))
        ps = self.backend.with_qpos_offset(self.setup.reset_row, offset)
        return self.reset_to(ps, self._sample_goal(k_goal))

    def reset_to(self, physics, goal: jax.Array) -> State:
        """Start an episode from a given (not yet forwarded) physics state and goal."""
        ps, rd = self.backend.forward(physics)
        obs, ag = self._obs(rd)
        goal = jnp.asarray(goal, jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        return State(
            physics=ps, init_physics=ps, obs=obs, achieved_goal=ag, desired_goal=goal,
            reward=zero, success=self.is_success(ag, goal), done=zero,
            t=jnp.zeros((), jnp.int32),
            metrics={"success": self.is_success(ag, goal)},
            info={"truncation": zero, "physics_ok": rd.ok},
        )

    def step(self, state: State, action: jax.Array) -> State:
        a = self._check_action(action)
        mocap_delta = jnp.concatenate([a[:3], jnp.array([1.0, 0.0, 1.0, 0.0])])  # scaled ×0.05
        nu = self.mj_model.nu
        grip = jnp.zeros(2) if self.task.block_gripper else jnp.stack([a[3], a[3]])
        ctrl = grip[:nu]  # Reach/Push/Slide have no actuators: the gripper action is inert
        ps, rd = self.backend.step(state.physics, mocap_delta, ctrl)
        obs, ag = self._obs(rd)
        g = state.desired_goal
        t = state.t + 1
        done = (t >= self.episode_length).astype(jnp.float32)
        success = self.is_success(ag, g)
        return state.replace(
            physics=ps, obs=obs, achieved_goal=ag, reward=self.compute_reward(ag, g),
            success=success, done=done, t=t,
            metrics={**state.metrics, "success": success},
            info={**state.info, "truncation": done, "physics_ok": rd.ok},
        )

    def _obs(self, rd):
        """fetch_env.py:107-143 and :312-360."""
        dt = self.dt
        grip_pos = rd.site_pos[0]
        grip_velp = rd.site_velp[0] * dt
        gripper_state = rd.qpos[self._finger_q]
        gripper_vel = rd.qvel[self._finger_v] * dt
        if not self.task.has_object:
            return jnp.concatenate([grip_pos, gripper_state, grip_velp, gripper_vel]), grip_pos
        object_pos = rd.site_pos[1]
        object_rot = mat2euler(rd.site_mat[1])
        object_velp = rd.site_velp[1] * dt - grip_velp
        object_velr = rd.site_velr[1] * dt
        obs = jnp.concatenate([
            grip_pos, object_pos, object_pos - grip_pos, gripper_state, object_rot,
            object_velp, object_velr, grip_velp, gripper_vel,
        ])
        return obs, object_pos
