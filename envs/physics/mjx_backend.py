"""MJX backend: the same step semantics as the native backend, in pure JAX.

The carried physics state is the integration state (float32 here: MJX runs in JAX's
default precision) plus the welded body's pose of the last forward, mirroring
:class:`NativeState`. ``mjx.Data`` is rebuilt from it at each call, so states stay
small in buffers and ``init_physics`` copies. Derived fields lag one substep after
``mjx.step`` exactly as in MuJoCo C, so the site Jacobians are taken from the data the
last substep left (kinematics before it, current qvel), as ``mj_jacSite`` does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from goaljax.envs.physics.base import Backend, PhysicsSpec, Readings, check_ctrl_shapes, row_fields


@struct.dataclass
class MjxState:
    time: jax.Array
    qpos: jax.Array
    qvel: jax.Array
    act: jax.Array
    qacc_warmstart: jax.Array
    ctrl: jax.Array
    mocap_pos: jax.Array
    mocap_quat: jax.Array
    mocap_base: jax.Array  # (7,) or (0,): xpos + xquat of the welded body


class MjxBackend(Backend):
    name = "mjx"

    def __init__(self, spec: PhysicsSpec):
        self.spec = spec
        m = spec.model
        self.mx = mjx.put_model(m)
        self._site_ids = jnp.asarray(spec.site_ids)
        self._site_bodies = jnp.asarray(spec.site_body_ids)
        self._mocap_body = spec.mocap_body_id if spec.mocap_body is not None else -1
        self._ctrl_adr = jnp.asarray(spec.ctrl_qpos_adr)
        self._zero = jnp.asarray(np.asarray(spec.zero_qpos_after_step, np.int32))
        self._scale = jnp.asarray(spec.mocap_scale, jnp.float32)
        self._fields = row_fields(m)

    # ----- host side -----------------------------------------------------------------
    def from_state_row(self, row: np.ndarray) -> MjxState:
        row = np.asarray(row, np.float64)
        parts = {k: jnp.asarray(row[..., a:b], jnp.float32) for k, (a, b) in self._fields.items()}
        nb = 7 if self._mocap_body >= 0 else 0
        return MjxState(
            time=parts["time"][..., 0], qpos=parts["qpos"], qvel=parts["qvel"], act=parts["act"],
            qacc_warmstart=parts["qacc_warmstart"], ctrl=parts["ctrl"],
            mocap_pos=parts["mocap_pos"].reshape(row.shape[:-1] + (-1, 3)),
            mocap_quat=parts["mocap_quat"].reshape(row.shape[:-1] + (-1, 4)),
            mocap_base=jnp.zeros(row.shape[:-1] + (nb,), jnp.float32),
        )

    def to_state_row(self, ps: MjxState) -> np.ndarray:
        m = self.spec.model
        lead = np.shape(ps.qpos)[:-1]
        row = np.zeros(lead + (mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION),))
        vals = {"time": np.asarray(ps.time)[..., None], "qpos": ps.qpos, "qvel": ps.qvel, "act": ps.act,
                "qacc_warmstart": ps.qacc_warmstart, "ctrl": ps.ctrl,
                "mocap_pos": np.asarray(ps.mocap_pos).reshape(lead + (-1,)),
                "mocap_quat": np.asarray(ps.mocap_quat).reshape(lead + (-1,)),
                "eq_active": np.broadcast_to(m.eq_active0.astype(np.float64), lead + (m.neq,))}
        for k, (a, b) in self._fields.items():
            if k in vals:
                row[..., a:b] = np.asarray(vals[k])
        return row

    def with_qpos_offset(self, row: np.ndarray, offset: jax.Array) -> MjxState:
        nq = self.spec.model.nq
        if offset.shape != (nq,):
            raise ValueError(f"qpos offset must have shape ({nq},), got {offset.shape}")
        ps = self.from_state_row(row)
        return ps.replace(qpos=ps.qpos + offset)

    # ----- graph side ----------------------------------------------------------------
    def _data(self, ps: MjxState) -> mjx.Data:
        d = mjx.make_data(self.mx)
        return d.replace(
            time=ps.time, qpos=ps.qpos, qvel=ps.qvel, act=ps.act, qacc_warmstart=ps.qacc_warmstart,
            ctrl=ps.ctrl, mocap_pos=ps.mocap_pos, mocap_quat=ps.mocap_quat,
        )

    def _pack(self, d: mjx.Data) -> tuple[MjxState, Readings]:
        b = self._mocap_body
        base = jnp.concatenate([d.xpos[b], d.xquat[b]]) if b >= 0 else jnp.zeros(0)
        ps = MjxState(d.time, d.qpos, d.qvel, d.act, d.qacc_warmstart, d.ctrl, d.mocap_pos, d.mocap_quat, base)
        site_pos = d.site_xpos[self._site_ids]

        def vel(point, body):
            jp, jr = mjx.jac(self.mx, d, point, body)  # (nv, 3) each
            return jp.T @ d.qvel, jr.T @ d.qvel

        velp, velr = jax.vmap(vel)(site_pos, self._site_bodies)
        ok = jnp.isfinite(d.qpos).all() & jnp.isfinite(d.qvel).all()
        rd = Readings(site_pos, d.site_xmat[self._site_ids].reshape(-1, 9), velp, velr, d.qpos, d.qvel, ok)
        return ps, rd

    def forward(self, ps: MjxState):
        return self._pack(mjx.forward(self.mx, self._data(ps)))

    def step(self, ps: MjxState, mocap_delta: jax.Array, ctrl: jax.Array):
        check_ctrl_shapes(self.spec, mocap_delta, ctrl)
        spec, m = self.spec, self.spec.model
        d = self._data(ps)
        if self._mocap_body >= 0:
            target = ps.mocap_base + self._scale * mocap_delta
            d = d.replace(mocap_pos=d.mocap_pos.at[0].set(target[:3]),
                          mocap_quat=d.mocap_quat.at[0].set(target[3:]))
        if m.nu:
            if spec.ctrl_mode == "actuation":
                r = jnp.asarray(spec.model.actuator_ctrlrange, jnp.float32)
                u = jnp.clip((r[:, 1] + r[:, 0]) / 2 + ctrl * (r[:, 1] - r[:, 0]) / 2, r[:, 0], r[:, 1])
            else:
                u = ctrl + (d.qpos[self._ctrl_adr] if spec.ctrl_mode == "relative" else 0.0)
            d = d.replace(ctrl=u)
        d = jax.lax.fori_loop(0, spec.n_substeps, lambda _, d: mjx.step(self.mx, d), d)
        if len(spec.zero_qpos_after_step):
            d = mjx.forward(self.mx, d.replace(qpos=d.qpos.at[self._zero].set(0.0)))
        return self._pack(d)
