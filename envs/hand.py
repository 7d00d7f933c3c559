"""ShadowHand goal tasks (gymnasium-robotics 1.4.2): ``hand_reach`` (HandReach-v3) and
``hand_block`` / ``hand_egg`` / ``hand_pen`` (HandManipulate{Block,Egg,Pen}-v1).

The reference's step (file:line refer to gymnasium_robotics 1.4.2): the action is
clipped to [−1, 1] (robot_env.py:132), mapped to the 20 position actuators with the
absolute mapping ``clip(center + a·(hi−lo)/2, lo, hi)`` of their ctrlrange
(hand_env.py:43-61; computed in float64 on the host by the native backend), then 20
substeps of 0.002 s (``mj_step(nstep=20)``, no ``mj_forward`` after it). Quirk kept
because it changes numbers: the fingertip positions read after a step are MuJoCo's
derived fields, i.e. the kinematics of the state *before the last substep*, while the
joint qpos/qvel in the observation are current.

Relative control (``relative_control=True``) is broken in the reference under the
mujoco bindings (hand_env.py:47-57 calls ``data.get_joint_qpos`` and
``model.actuator_names``, which mujoco.MjData/MjModel do not have) and is not offered.

Reset (robot_env.py:305-316): the state saved after ``_env_setup`` (joints set to
DEFAULT_INITIAL_QPOS, ``mj_forward``; qvel 0, ctrl 0), then ``mj_forward``. Goal
(reach.py:99-126): a meeting point above the palm, N(0, 0.005²) jitter, the thumb and
one random finger moved 5 mm short of it; with probability 0.1 all fingertips' initial
positions instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from goaljax.envs.assets import load_spec
from goaljax.envs.base import GoalEnv, State
from goaljax.envs.physics.base import STATE_SPEC, PhysicsSpec, dof_adr, qpos_adr, state_size

FINGERTIPS = ("robot0:S_fftip", "robot0:S_mftip", "robot0:S_rftip", "robot0:S_lftip", "robot0:S_thtip")
THUMB = 4

# reach.py:18-43 (HandReach's DEFAULT_INITIAL_QPOS)
REACH_INITIAL_QPOS = {
    "robot0:WRJ1": -0.16514339750464327, "robot0:WRJ0": -0.31973286565062153,
    "robot0:FFJ3": 0.14340512546557435, "robot0:FFJ2": 0.32028208333591573,
    "robot0:FFJ1": 0.7126053607727917, "robot0:FFJ0": 0.6705281001412586,
    "robot0:MFJ3": 0.000246444303701037, "robot0:MFJ2": 0.3152655251085491,
    "robot0:MFJ1": 0.7659800313729842, "robot0:MFJ0": 0.7323156897425923,
    "robot0:RFJ3": 0.00038520700007378114, "robot0:RFJ2": 0.36743546201985233,
    "robot0:RFJ1": 0.7119514095008576, "robot0:RFJ0": 0.6699446327514138,
    "robot0:LFJ4": 0.0525442258033891, "robot0:LFJ3": -0.13615534724474673,
    "robot0:LFJ2": 0.39872030433433003, "robot0:LFJ1": 0.7415570009679252,
    "robot0:LFJ0": 0.704096378652974, "robot0:THJ4": 0.003673823825070126,
    "robot0:THJ3": 0.5506291436028695, "robot0:THJ2": -0.014515151997119306,
    "robot0:THJ1": -0.0015229223564485414, "robot0:THJ0": -0.7894883021600622,
}


def reach_goal_family(goal, initial_goal):
    """A HandReach goal's family (one example): -1 if every fingertip target is its initial
    position, else the finger (0-3: ff, mf, rf, lf) whose target left it to meet the thumb."""
    G, init = jnp.reshape(goal, (5, 3)), jnp.reshape(jnp.asarray(initial_goal, jnp.float32), (5, 3))
    moved = jnp.linalg.norm(G[:4] - init[:4], axis=-1)
    return jnp.where(moved.max() < 1e-4, -1, jnp.argmax(moved))


def robot_joints(m: mujoco.MjModel) -> list[str]:
    """robot_get_obs order: the model's joints whose names start with 'robot'."""
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
    return [n for n in names if n and n.startswith("robot")]


class _HandEnv(GoalEnv):
    """What every hand task shares: the actuation step and starting from a physics state."""

    def reset_to(self, physics, goal: jax.Array) -> State:
        ps, rd = self.backend.forward(physics)
        obs, ag = self._obs(rd)
        goal = jnp.asarray(goal, jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        success = self.is_success(ag, goal)
        return State(physics=ps, init_physics=ps, obs=obs, achieved_goal=ag, desired_goal=goal, reward=zero,
                     success=success, done=zero, t=jnp.zeros((), jnp.int32), metrics={"success": success},
                     info={"truncation": zero, "physics_ok": rd.ok})

    def step(self, state: State, action: jax.Array) -> State:
        a = self._check_action(action)
        ps, rd = self.backend.step(state.physics, jnp.zeros(0, jnp.float32), a)
        obs, ag = self._obs(rd)
        g = state.desired_goal
        t = state.t + 1
        done = (t >= self.episode_length).astype(jnp.float32)
        success = self.is_success(ag, g)
        return state.replace(physics=ps, obs=obs, achieved_goal=ag, reward=self.compute_reward(ag, g),
                             success=success, done=done, t=t, metrics={**state.metrics, "success": success},
                             info={**state.info, "truncation": done, "physics_ok": rd.ok})


class HandReachEnv(_HandEnv):
    name = "hand_reach"
    action_size = 20
    goal_size = 15
    episode_length = 50  # __init__.py:90-95
    distance_threshold = 0.01
    n_substeps = 20

    def __init__(self, backend_cls, model: str = "reference", **backend_kw):
        self.model = model
        spec = load_spec("hand/reach.xml")
        if model == "pruned":
            from goaljax.envs.hand_pruned import prune_reach

            prune_reach(spec)
        m = spec.compile()
        self.mj_model = m
        d = mujoco.MjData(m)
        for name, v in REACH_INITIAL_QPOS.items():  # _env_setup (reach.py:408-416)
            d.qpos[qpos_adr(m, name)] = v
        mujoco.mj_forward(m, d)
        self.initial_goal = np.concatenate([d.site(s).xpos for s in FINGERTIPS]).astype(np.float64)
        self.palm_xpos = d.body("robot0:palm").xpos.copy()
        t0, q0, v0 = d.time, d.qpos.copy(), d.qvel.copy()
        mujoco.mj_resetData(m, d)  # _reset_sim
        d.time, d.qpos[:], d.qvel[:] = t0, q0, v0
        self.reset_row = np.empty(state_size(m))
        mujoco.mj_getState(m, d, self.reset_row, STATE_SPEC)
        self.spec = PhysicsSpec(model=m, n_substeps=self.n_substeps, sites=FINGERTIPS, ctrl_mode="actuation")
        self.backend = backend_cls(self.spec, **backend_kw)
        self.physics = self.backend.name
        joints = robot_joints(m)
        self._q = np.array([qpos_adr(m, j) for j in joints])
        self._v = np.array([dof_adr(m, j) for j in joints])
        self.observation_size = 2 * len(joints) + 15  # 63

    def sample_goal(self, key):
        """A HandReach goal (one example): the reference's _sample_goal."""
        k_f, k_n, k_u = jax.random.split(key, 3)
        finger = jax.random.randint(k_f, (), 0, 4)
        meeting = jnp.asarray(self.palm_xpos + np.array([0.0, -0.09, 0.05]), jnp.float32)
        meeting = meeting + 0.005 * jax.random.normal(k_n, (3,))
        init = jnp.asarray(self.initial_goal, jnp.float32).reshape(5, 3)
        g = init
        for idx in (THUMB, finger):
            off = meeting - init[idx]
            g = g.at[idx].set(meeting - 0.005 * off / jnp.linalg.norm(off))
        g = jnp.where(jax.random.uniform(k_u) < 0.1, init, g)
        return g.reshape(15)

    def reset(self, key: jax.Array) -> State:
        ps = self.backend.with_qpos_offset(self.reset_row, jnp.zeros(self.mj_model.nq, jnp.float32))
        return self.reset_to(ps, self.sample_goal(key))

    def _obs(self, rd):
        """reach.py:418-428: robot qpos (24), qvel (24, rad/s), fingertip positions (15)."""
        ag = rd.site_pos.reshape(15)
        return jnp.concatenate([rd.qpos[self._q], rd.qvel[self._v], ag]), ag


# ----- HandManipulate Block / Egg / Pen --------------------------------------------------------
MANIPULATE = {
    # task: (xml, randomize_initial_rotation, ignore_z_target_rotation, distance_threshold)
    # manipulate_block.py:214-230, manipulate_egg.py:218-234, manipulate_pen.py:216-235
    "hand_block": ("hand/manipulate_block.xml", True, False, 0.01),
    "hand_egg": ("hand/manipulate_egg.xml", True, False, 0.01),
    "hand_pen": ("hand/manipulate_pen.xml", False, True, 0.05),
}
TARGET_POSITION_RANGE = np.array([(-0.04, 0.04), (-0.06, 0.02), (0.0, 0.06)])  # manipulate.py
ROTATION_THRESHOLD = 0.1


class HandManipulateEnv(_HandEnv):
    """HandManipulate{Block,Egg,Pen}-v1: target position 'random', rotation 'xyz'.

    Reset (manipulate.py:154-224): object quat ← quat0 · q(angle ~ U(−π, π), axis ~
    U(−1, 1)³) (not for Pen), position += N(0, 0.005²), then 10 × (ctrl at the
    actuators' centres, 20 substeps) to settle; retried until the object's centre is
    above z = 0.04. Goal: object position after settling + U(range), an absolute random
    'xyz' orientation. Success: ‖Δpos‖ < threshold and the rotation angle
    2·arccos(clip(q_diff_w, −1, 1)) < 0.1, q_diff = q_a·conj(q_b); Pen first copies the
    goal's z Euler angle into the achieved one (ignore_z_target_rotation).

    Quirks: the reference treats q and −q as different rotations (no abs in the
    arccos): kept by default; ``rotation_symmetric=True`` uses |q_diff_w| instead. The
    reference's reset does not call mj_resetData, so the solver warm start of the
    previous episode leaks into the next one's settling: not reproducible by a pure
    reset (ours always starts from the first episode's zero warm start). The target
    body free-falls every episode (it only matters for rendering): kept, it is part of
    the state.
    """

    action_size = 20
    goal_size = 7
    episode_length = 100  # __init__.py registrations (docstrings say 50)
    n_substeps = 20
    max_reset_tries = 20

    def __init__(self, name: str, backend_cls, model: str = "reference", rotation_symmetric: bool = False,
                 **backend_kw):
        xml, self.randomize_rotation, self.ignore_z, self.distance_threshold = MANIPULATE[name]
        self.name, self.model, self.rotation_symmetric = name, model, rotation_symmetric
        spec = load_spec(xml)
        if model == "pruned":
            from goaljax.envs.hand_pruned import prune

            prune(spec)
        m = spec.compile()
        self.mj_model = m
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)  # _env_setup with no initial_qpos
        self.reset_row = np.empty(state_size(m))
        mujoco.mj_getState(m, d, self.reset_row, STATE_SPEC)
        self._obj_q, self._obj_v = qpos_adr(m, "object:joint"), dof_adr(m, "object:joint")
        self._obj_qpos0 = d.qpos[self._obj_q : self._obj_q + 7].copy()
        self.spec = PhysicsSpec(model=m, n_substeps=self.n_substeps, sites=("object:center",), ctrl_mode="actuation")
        self.backend = backend_cls(self.spec, **backend_kw)
        self.physics = self.backend.name
        joints = robot_joints(m)
        self._q = np.array([qpos_adr(m, j) for j in joints])
        self._v = np.array([dof_adr(m, j) for j in joints])
        self.observation_size = 2 * len(joints) + 6 + 7  # 61

    # ----- distance, reward, success (manipulate.py:87-138) ------------------------------
    def _distance_one(self, a, b):
        from goaljax.envs import rotations as R

        d_pos = jnp.linalg.norm(a[:3] - b[:3])
        qa, qb = a[3:], b[3:]
        if self.ignore_z:
            ea = R.quat2euler(qa).at[2].set(R.quat2euler(qb)[2])
            qa = R.euler2quat(ea)
        w = R.quat_mul(qa, R.quat_conjugate(qb))[0]
        if self.rotation_symmetric:
            w = jnp.abs(w)
        return d_pos, 2.0 * jnp.arccos(jnp.clip(w, -1.0, 1.0))

    def goal_distances(self, achieved_goal, goal):
        """(d_pos, d_rot) per example; any leading batch shape."""
        return jnp.vectorize(self._distance_one, signature="(7),(7)->(),()")(achieved_goal, goal)

    def is_success(self, achieved_goal, goal):
        d_pos, d_rot = self.goal_distances(achieved_goal, goal)
        return ((d_pos < self.distance_threshold) & (d_rot < ROTATION_THRESHOLD)).astype(jnp.float32)

    def compute_reward(self, achieved_goal, goal):
        return self.is_success(achieved_goal, goal) - 1.0

    # ----- reset -----------------------------------------------------------------------------
    def _attempt(self, key):
        from goaljax.envs import rotations as R

        k_a, k_x, k_p = jax.random.split(key, 3)
        q0 = jnp.asarray(self._obj_qpos0, jnp.float32)
        quat = q0[3:]
        if self.randomize_rotation:
            off = R.quat_from_angle_and_axis(jax.random.uniform(k_a, (), minval=-jnp.pi, maxval=jnp.pi),
                                             jax.random.uniform(k_x, (3,), minval=-1.0, maxval=1.0))
            quat = R.quat_mul(quat, off)
        pos = q0[:3] + 0.005 * jax.random.normal(k_p, (3,))
        quat = quat / jnp.linalg.norm(quat)
        offset = jnp.zeros(self.mj_model.nq, jnp.float32).at[self._obj_q : self._obj_q + 7].set(
            jnp.concatenate([pos, quat]) - q0)
        ps = self.backend.with_qpos_offset(self.reset_row, offset)
        # settle 10 env steps with ctrl at the centres (_set_action(zeros)); a fori_loop, not
        # an unrolled loop, so that MJX compiles one copy of the step (compile time)
        ps = jax.lax.fori_loop(0, 10, lambda _, ps: self.backend.step(
            ps, jnp.zeros(0, jnp.float32), jnp.zeros(20, jnp.float32))[0], ps)
        _, rd = self.backend.forward(ps)
        return ps, (rd.site_pos[0, 2] > 0.04) & rd.ok, rd.qpos[self._obj_q : self._obj_q + 3]

    def reset(self, key: jax.Array) -> State:
        k_first, k_goal, k_retry = jax.random.split(key, 3)
        # do-while: the first attempt uses k_first, retry i the i-th split of k_retry;
        # one traced attempt (MJX compile time), up to 1 + max_reset_tries attempts
        dummy = self.backend.with_qpos_offset(self.reset_row, jnp.zeros(self.mj_model.nq, jnp.float32))

        def cond(c):
            return (~c[2]) & (c[4] <= self.max_reset_tries)

        def body(c):
            k, _, _, _, n = c
            k_next, sub = jax.random.split(k)
            first = n == 0
            ps, ok, obj_pos = self._attempt(jnp.where(first, k_first, sub))
            return jnp.where(first, k, k_next), ps, ok, obj_pos, n + 1

        _, ps, ok, obj_pos, _ = jax.lax.while_loop(
            cond, body, (k_retry, dummy, jnp.zeros((), bool), jnp.zeros(3, jnp.float32), jnp.zeros((), jnp.int32)))
        return self.reset_to(ps, self._sample_goal(k_goal, obj_pos))

    def _sample_goal(self, key, obj_pos):
        """Goal around the settled object position (read by the on-palm check's forward)."""
        from goaljax.envs import rotations as R

        k_p, k_a, k_x = jax.random.split(key, 3)
        r = jnp.asarray(TARGET_POSITION_RANGE, jnp.float32)
        pos = obj_pos + jax.random.uniform(k_p, (3,), minval=r[:, 0], maxval=r[:, 1])
        quat = R.quat_from_angle_and_axis(jax.random.uniform(k_a, (), minval=-jnp.pi, maxval=jnp.pi),
                                          jax.random.uniform(k_x, (3,), minval=-1.0, maxval=1.0))
        return jnp.concatenate([pos, quat])

    def _obs(self, rd):
        """manipulate.py:298-314: robot qpos, qvel, object qvel (6), object qpos (7)."""
        ag = rd.qpos[self._obj_q : self._obj_q + 7]
        obj_v = rd.qvel[self._obj_v : self._obj_v + 6]
        return jnp.concatenate([rd.qpos[self._q], rd.qvel[self._v], obj_v, ag]), ag
