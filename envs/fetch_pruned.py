"""The ``pruned`` Fetch model: the mocap-driven gripper without the arm.

Why: MJX cannot load the shipped model (mesh geoms with margins) and its CPU cost
explodes with kinematic-chain depth; the Fetch arm is a 10-deep chain (docs/envs.md, "MJX on CPU"). In
the reference, the arm is dragged by the weld between ``robot0:mocap`` and
``robot0:gripper_link``; here the gripper subtree (gripper link, both fingers, the
``robot0:grip`` site) becomes a free body pulled by the same weld, so the chain is at
most 2 deep. What changes, and is measured (docs/envs.md, benchmarks/fetch_models.py):

* no arm inertia, joint damping or joint limits behind the gripper: the weld alone
  carries the gripper's weight (the fingers weigh 4 kg each) and its motion;
* collisions: every mesh geom stops colliding (the arm is gone; the gripper link and
  base meshes are visual only). What remains collides as in the reference, with the
  reference's own contact parameters: fingers–object, fingers–table, object–table,
  and fingers/object–floor; the finger–finger exclude is kept;
* solver: Newton, ``iterations = 20``, ``ls_iterations = 10`` instead of 100 / 50
  (the constraint set is small; measured tracking in docs/envs.md).

Initial state: the reference's settled state mapped onto the pruned model (gripper
pose and velocity, finger and object joints), so paired episodes start identically.
"""

from __future__ import annotations

import mujoco
import numpy as np

GRIPPER = "robot0:gripper_link"
ROBOT_ROOT = "robot0:base_link"
SOLVER_ITERATIONS = 20
SOLVER_LS_ITERATIONS = 10
_TMP = "pruned__"
CYLINDER_SIDES = 16  # 20 and 32 let the resting puck tilt and creep in MJX; 12-16 did not


def prune(spec: mujoco.MjSpec) -> None:
    """Edit a Fetch MjSpec in place into the gripper-only model."""
    (weld,) = [e for e in spec.equalities if e.type == mujoco.mjtEq.mjEQ_WELD]
    weld_kw = dict(type=weld.type, objtype=weld.objtype, name1=weld.name1, name2=weld.name2,
                   data=np.array(weld.data), solref=np.array(weld.solref),
                   solimp=np.array(weld.solimp), active=weld.active)
    spec.copy_during_attach = True
    frame = spec.worldbody.add_frame()
    grip = frame.attach_body(spec.body(GRIPPER), _TMP, "")
    spec.delete(spec.body(ROBOT_ROOT))  # the arm, base, head (and their excludes)
    for kind in (spec.bodies, spec.geoms, spec.joints, spec.sites, spec.cameras):
        for el in kind:
            if el.name.startswith(_TMP):
                el.name = el.name[len(_TMP):]
    for act in spec.actuators:
        act.target = act.target.removeprefix(_TMP)
    for ex in spec.excludes:
        ex.bodyname1 = ex.bodyname1.removeprefix(_TMP)
        ex.bodyname2 = ex.bodyname2.removeprefix(_TMP)
    grip.add_freejoint(name="robot0:gripper_free")
    spec.add_equality(**weld_kw)  # deleting the arm deleted the weld that referenced it
    for g in spec.geoms:
        if g.type == mujoco.mjtGeom.mjGEOM_MESH:
            g.contype, g.conaffinity = 0, 0
    for g in spec.geoms:
        if g.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
            _cylinder_to_mesh(spec, g)
    spec.option.iterations = SOLVER_ITERATIONS
    spec.option.ls_iterations = SOLVER_LS_ITERATIONS


def _cylinder_to_mesh(spec: mujoco.MjSpec, g) -> None:
    """MJX has no cylinder–box collision: a 16-sided convex prism of the cylinder's area,
    height, mass and inertia stands in (Slide's puck). Mesh pairs with a margin are not
    implemented in MJX either, so geoms that can touch it get margin 0 (the fingers'
    is 0.001 in the reference)."""
    r, h = g.size[0], g.size[1]
    n = CYLINDER_SIDES
    rv = r * np.sqrt(2 * np.pi / (n * np.sin(2 * np.pi / n)))  # polygon area = pi r^2
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([rv * np.cos(ang), rv * np.sin(ang)], -1)
    verts = np.concatenate([np.c_[ring, np.full(len(ang), -h)], np.c_[ring, np.full(len(ang), h)]])
    mesh = spec.add_mesh(name=g.name + "_prism", uservert=verts.ravel().tolist())
    body = g.parent
    mass = g.mass
    body.mass = mass  # solid cylinder inertia, as the reference computes from the geom
    body.inertia = [mass * (3 * r * r + 4 * h * h) / 12] * 2 + [mass * r * r / 2]
    body.ipos, body.explicitinertial = g.pos, True
    g.type, g.meshname = mujoco.mjtGeom.mjGEOM_MESH, mesh.name
    g.contype = g.conaffinity = 1
    for other in spec.geoms:
        if other.contype or other.conaffinity:
            other.margin = 0.0


def map_settled_state(ref_m, ref_d, m, d, joints) -> None:
    """Copy the reference's settled state onto the pruned model's data ``d``."""
    b_ref = ref_m.body(GRIPPER).id
    adr = m.jnt_qposadr[m.joint("robot0:gripper_free").id]
    vadr = m.jnt_dofadr[m.joint("robot0:gripper_free").id]
    d.qpos[adr : adr + 3] = ref_d.xpos[b_ref]
    d.qpos[adr + 3 : adr + 7] = ref_d.xquat[b_ref]
    vel = np.zeros(6)  # [angular, linear] at the body origin, world frame
    mujoco.mj_objectVelocity(ref_m, ref_d, mujoco.mjtObj.mjOBJ_BODY, b_ref, vel, 0)
    rot = ref_d.xmat[b_ref].reshape(3, 3)
    d.qvel[vadr : vadr + 3] = vel[3:]  # free joint: world linear velocity ...
    d.qvel[vadr + 3 : vadr + 6] = rot.T @ vel[:3]  # ... and body-frame angular velocity
    for j in joints:
        ja, jb = ref_m.joint(j), m.joint(j)
        nq = 7 if ref_m.jnt_type[ja.id] == mujoco.mjtJoint.mjJNT_FREE else 1
        nv = 6 if nq == 7 else 1
        d.qpos[m.jnt_qposadr[jb.id] : m.jnt_qposadr[jb.id] + nq] = ref_d.qpos[
            ref_m.jnt_qposadr[ja.id] : ref_m.jnt_qposadr[ja.id] + nq]
        d.qvel[m.jnt_dofadr[jb.id] : m.jnt_dofadr[jb.id] + nv] = ref_d.qvel[
            ref_m.jnt_dofadr[ja.id] : ref_m.jnt_dofadr[ja.id] + nv]
    d.time = ref_d.time
