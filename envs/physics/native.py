"""Native backend: MuJoCo C on a thread pool (``mujoco.batch``), called from the graph.

Each call ships the full float64 integration state (mjSTATE_INTEGRATION: time, qpos,
qvel, act, warm start, ctrl, applied forces, mocap, ...) in and out as opaque uint32
bits, so a result depends only on its inputs, never on call history, and the physics
stays bit-exact without turning on JAX's x64 mode. One ``jax.pure_callback`` per
forward/step with ``vmap_method="expand_dims"``: under any number of nested vmaps the
callback sees all simulations at once and steps them in one ``mujoco.batch`` call.
"""

from __future__ import annotations

import threading

import jax
import jax.numpy as jnp
import mujoco
import mujoco.batch
import numpy as np
from flax import struct

from goaljax.envs.physics.base import (
    Backend,
    PhysicsSpec,
    Readings,
    bits_to_f64,
    check_ctrl_shapes,
    f64_to_bits,
    state_size,
)


@struct.dataclass
class NativeState:
    row: jax.Array  # uint32 (2 * nstate,): float64 mjSTATE_INTEGRATION bits
    mocap_base: jax.Array  # uint32 (14,) or (0,): float64 xpos(3)+xquat(4) of the welded body


class NativeBackend(Backend):
    name = "native"

    def __init__(self, spec: PhysicsSpec, num_threads: int = 0):
        if num_threads < 0:
            raise ValueError(f"num_threads must be >= 0 (0 = all CPUs), got {num_threads}")
        self.spec = spec
        self.num_threads = num_threads
        m = spec.model
        self._nstate = state_size(m)
        self._site_ids = spec.site_ids
        self._site_bodies = spec.site_body_ids
        self._mocap_body = spec.mocap_body_id if spec.mocap_body is not None else -1
        self._nbase = 14 if self._mocap_body >= 0 else 0  # uint32 words of xpos+xquat (float64)
        self._ctrl_adr = spec.ctrl_qpos_adr
        self._mocap_scale = np.asarray(spec.mocap_scale, np.float64)
        self._zero = np.asarray(spec.zero_qpos_after_step, np.int64)
        self._batches: dict[int, _Sim] = {}
        self._lock = threading.Lock()

    # ----- host side ---------------------------------------------------------------
    def _sim(self, n: int) -> "_Sim":
        sim = self._batches.get(n)
        if sim is None:
            sim = self._batches[n] = _Sim(self.spec.model, n, self.num_threads)
        return sim

    def from_state_row(self, row: np.ndarray) -> NativeState:
        row = np.asarray(row, np.float64)
        if row.shape[-1] != self._nstate:
            raise ValueError(f"state row must have {self._nstate} entries, got {row.shape[-1]}")
        return NativeState(jnp.asarray(f64_to_bits(row)), jnp.zeros(row.shape[:-1] + (self._nbase,), jnp.uint32))

    def to_state_row(self, ps: NativeState) -> np.ndarray:
        return bits_to_f64(np.asarray(ps.row))

    def _out_shapes(self, lead=()):
        ns = len(self._site_ids)
        m = self.spec.model
        f32 = jnp.float32
        sds = jax.ShapeDtypeStruct
        return (
            sds(lead + (2 * self._nstate,), jnp.uint32),
            sds(lead + (self._nbase,), jnp.uint32),
            sds(lead + (ns, 3), f32),
            sds(lead + (ns, 9), f32),
            sds(lead + (ns, 3), f32),
            sds(lead + (ns, 3), f32),
            sds(lead + (m.nq,), f32),
            sds(lead + (m.nv,), f32),
            sds(lead, jnp.bool_),
        )

    def _pack(self, outs) -> tuple[NativeState, Readings]:
        row, base, sp, sm, vp, vr, qp, qv, ok = outs
        return NativeState(row, base), Readings(sp, sm, vp, vr, qp, qv, ok)

    # ----- graph side --------------------------------------------------------------
    def with_qpos_offset(self, row: np.ndarray, offset: jax.Array) -> NativeState:
        nq = self.spec.model.nq
        if offset.shape != (nq,):
            raise ValueError(f"qpos offset must have shape ({nq},), got {offset.shape}")
        base_row = np.asarray(row, np.float64)

        def host(off):
            off = np.asarray(off, np.float64)
            lead = off.shape[:-1]
            rows = np.broadcast_to(base_row, lead + base_row.shape).copy()
            rows[..., 1 : 1 + nq] += off  # row layout: time, qpos, qvel, ...
            return f64_to_bits(rows)

        bits = jax.pure_callback(
            host,
            jax.ShapeDtypeStruct((2 * self._nstate,), jnp.uint32),
            offset.astype(jnp.float32),
            vmap_method="expand_dims",
        )
        return NativeState(bits, jnp.zeros((self._nbase,), jnp.uint32))

    def forward(self, ps: NativeState) -> tuple[NativeState, Readings]:
        outs = jax.pure_callback(
            self._host_forward, self._out_shapes(), ps.row, vmap_method="expand_dims"
        )
        return self._pack(outs)

    def step(self, ps: NativeState, mocap_delta: jax.Array, ctrl: jax.Array):
        check_ctrl_shapes(self.spec, mocap_delta, ctrl)
        outs = jax.pure_callback(
            self._host_step,
            self._out_shapes(),
            ps.row,
            ps.mocap_base,
            mocap_delta.astype(jnp.float32),
            ctrl.astype(jnp.float32),
            vmap_method="expand_dims",
        )
        return self._pack(outs)

    # ----- callbacks -----------------------------------------------------------------
    def _host_forward(self, row_bits):
        row_bits = np.asarray(row_bits)
        lead = row_bits.shape[:-1]
        rows = bits_to_f64(row_bits).reshape(-1, self._nstate)
        with self._lock:
            sim = self._sim(rows.shape[0])
            sim.state[:] = rows
            ok = sim.run(lambda: sim.batch.forward())
            return self._readout(sim, None, ok, lead)

    def _host_step(self, row_bits, base_bits, mocap_delta, ctrl):
        row_bits, base_bits = np.asarray(row_bits), np.asarray(base_bits)
        mocap_delta, ctrl = np.asarray(mocap_delta), np.asarray(ctrl)
        lead = np.broadcast_shapes(
            row_bits.shape[:-1], base_bits.shape[:-1], mocap_delta.shape[:-1], ctrl.shape[:-1]
        )
        flat = lambda a: np.broadcast_to(a, lead + a.shape[-1:]).reshape(-1, a.shape[-1])
        rows = bits_to_f64(flat(row_bits)).reshape(-1, self._nstate)
        n = rows.shape[0]
        spec, m = self.spec, self.spec.model
        with self._lock:
            sim = self._sim(n)
            sim.state[:] = rows
            if self._mocap_body >= 0:
                # mocap_set_action: re-seat on the welded body's (pre-step) pose, add delta.
                base = bits_to_f64(flat(base_bits)).reshape(n, 7)
                d = flat(mocap_delta).astype(np.float64) * self._mocap_scale
                sim.mocap_pos[:, 0] = base[:, :3] + d[:, :3]
                sim.mocap_quat[:, 0] = base[:, 3:] + d[:, 3:]
            if m.nu:
                u = flat(ctrl).astype(np.float64)
                if spec.ctrl_mode == "relative":  # ctrl_set_action, biastype != 0
                    u = sim.qpos[:, self._ctrl_adr] + u
                elif spec.ctrl_mode == "actuation":  # hand_env._set_action (float64)
                    u = spec.actuation(u)
                sim.ctrl[:] = u
            if len(self._zero):
                # Fetch _step_callback: substeps, pin finger qpos, mj_forward.
                def go():
                    sim.batch.step(nstep=spec.n_substeps)
                    sim.qpos[:, self._zero] = 0.0
                    sim.batch.forward()

                ok = sim.run(go)
                kin_rows = None
            else:
                # Derived fields (and the reference's mj_jacSite) describe the state before
                # the last substep: keep that state to evaluate the Jacobians on it.
                holder = {}

                def go():
                    if spec.n_substeps > 1:
                        sim.batch.step(nstep=spec.n_substeps - 1)
                    holder["kin"] = sim.state.copy()
                    sim.batch.step(nstep=1)

                ok = sim.run(go)
                kin_rows = holder.get("kin")
            # MuJoCo resets a simulation whose state is or goes bad (NaN/Inf/huge qpos, qvel
            # or qacc: a warning, not an error) and steps on from qpos0, so the result is
            # finite: flag a bad input row, and a reset mid-step by its clock, which then
            # did not advance by exactly n_substeps timesteps (a reset on the very first
            # substep of an episode at t = 0 is the one case this cannot see)
            advanced = sim.state[:, 0] - rows[:, 0]
            ok = ok & np.isfinite(rows).all(-1) & (np.abs(advanced - spec.n_substeps * m.opt.timestep) < 1e-8)
            return self._readout(sim, kin_rows, ok, lead)

    def _readout(self, sim: "_Sim", kin_rows, ok, lead):
        """Readings from the batch's derived fields; Jacobians on ``kin_rows`` if given."""
        n = sim.n
        final = sim.state.copy()
        qvel = sim.qvel.copy()
        site_pos = sim.site_xpos[:, self._site_ids].copy()
        site_mat = sim.site_xmat[:, self._site_ids].copy()
        if self._mocap_body >= 0:
            base = np.concatenate(
                [sim.xpos[:, self._mocap_body], sim.xquat[:, self._mocap_body]], axis=-1
            )
        else:
            base = np.zeros((n, 0))
        velp = np.zeros((n, len(self._site_ids), 3))
        velr = np.zeros_like(velp)
        if len(self._site_ids):
            if kin_rows is not None:
                sim.state[:] = kin_rows
            for k, body in enumerate(self._site_bodies):
                jp, jr = sim.batch.jac(int(body), site_pos[:, k])
                velp[:, k] = np.einsum("nij,nj->ni", jp, qvel)
                velr[:, k] = np.einsum("nij,nj->ni", jr, qvel)
            if kin_rows is not None:
                sim.state[:] = final
        qpos = final[:, 1 : 1 + sim.nq]
        ok = ok & np.isfinite(final).all(-1)
        r = lambda a: a.reshape(lead + a.shape[1:])
        f32 = lambda a: r(a.astype(np.float32))
        return (
            r(f64_to_bits(final)),
            r(f64_to_bits(base)),
            f32(site_pos),
            f32(site_mat),
            f32(velp),
            f32(velr),
            f32(qpos),
            f32(qvel),
            r(ok),
        )


class _Sim:
    """One ``mujoco.batch.Batch`` of n simulations with its bound fields."""

    def __init__(self, model: mujoco.MjModel, n: int, nthread: int):
        self.n, self.nq = n, model.nq
        self.batch = b = mujoco.batch.Batch(model, n, nthread=nthread)
        self.state = b.state
        self.qpos, self.qvel, self.ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self.mocap_pos, self.mocap_quat = b.bind("mocap_pos"), b.bind("mocap_quat")
        self.site_xpos, self.site_xmat = b.bind("site_xpos"), b.bind("site_xmat")
        self.xpos, self.xquat = b.bind("xpos"), b.bind("xquat")

    def run(self, fn) -> np.ndarray:
        """Run batch calls; never raise (raising inside a pure_callback is undefined).
        Per simulation, False where MuJoCo raised (e.g. its arena full of contacts or
        constraints: an error since MuJoCo 3, not a warning); all False if it cannot say."""
        try:
            fn()
        except Exception:  # noqa: BLE001 - mujoco.batch.SimulationError and friends
            ok = np.asarray(self.batch.status) == 0
            return ok if not ok.all() else np.zeros(self.n, bool)
        return np.asarray(self.batch.status) == 0
