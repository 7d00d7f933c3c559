"""The physics interface shared by both backends.

An env above this layer never touches MuJoCo or MJX directly: it asks a backend to
``forward`` a physics state (reset) or to ``step`` it with mocap deltas and controls,
and reads the returned :class:`Readings`. Both backends implement the same semantics,
including gymnasium-robotics' conventions:

* the mocap is re-seated on the body it is welded to (``reset_mocap2body_xpos``) and
  then moved by the delta (``mocap_set_action``), using the body pose MuJoCo's data
  held *before* the step (derived fields lag one substep after ``mj_step``);
* controls are absolute, or relative to the actuated joint's qpos
  (``ctrl_set_action`` with ``biastype != 0``), or the hand's actuation mapping
  ``clip(center + a·halfrange, ctrlrange)`` of the actuators' ctrlrange
  (hand_env.py:43-61, absolute control), computed in float64 like the reference;
* after the substeps, listed qpos entries may be pinned to zero followed by
  ``mj_forward`` (Fetch's ``_step_callback`` for a blocked gripper);
* site velocities are ``mj_jacSite @ qvel``: the Jacobian from the kinematics the data
  holds (lagged unless ``mj_forward`` ran) times the current qvel.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import mujoco
import numpy as np
from flax import struct

CtrlMode = Literal["absolute", "relative", "actuation"]


@struct.dataclass
class Readings:
    """What an env may read after a forward/step, all float32.

    ``site_*`` follow :attr:`PhysicsSpec.sites` order. ``qpos``/``qvel`` are current;
    site poses and velocities follow MuJoCo's lag rules (module docstring).
    """

    site_pos: jax.Array  # (nsite, 3)
    site_mat: jax.Array  # (nsite, 9)
    site_velp: jax.Array  # (nsite, 3)
    site_velr: jax.Array  # (nsite, 3)
    qpos: jax.Array  # (nq,)
    qvel: jax.Array  # (nv,)
    ok: jax.Array  # () bool: False when the simulation raised an error or went non-finite


@dataclasses.dataclass(frozen=True)
class PhysicsSpec:
    """A compiled model plus the env-facing conventions both backends follow."""

    model: mujoco.MjModel
    n_substeps: int
    sites: tuple[str, ...]
    mocap_body: str | None = None  # body welded to the (single) mocap
    # mocap target = welded body pose + mocap_scale * delta, computed in float64 on the
    # host (the reference scales the float64 action: 0.05 · a)
    mocap_scale: tuple[float, ...] = (1.0,) * 7
    ctrl_mode: CtrlMode = "absolute"
    zero_qpos_after_step: tuple[int, ...] = ()  # qpos addresses pinned to 0, then mj_forward

    @property
    def site_ids(self) -> np.ndarray:
        return np.array([_id(self.model, mujoco.mjtObj.mjOBJ_SITE, s) for s in self.sites], np.int32)

    @property
    def site_body_ids(self) -> np.ndarray:
        return np.asarray(self.model.site_bodyid[self.site_ids], np.int32)

    @property
    def mocap_body_id(self) -> int:
        return _id(self.model, mujoco.mjtObj.mjOBJ_BODY, self.mocap_body)

    def actuation(self, a: np.ndarray) -> np.ndarray:
        """hand_env.py's absolute mapping: center + a·(hi−lo)/2, clipped to [lo, hi]."""
        r = np.asarray(self.model.actuator_ctrlrange, np.float64)
        center, half = (r[:, 1] + r[:, 0]) / 2.0, (r[:, 1] - r[:, 0]) / 2.0
        return np.clip(center + a * half, r[:, 0], r[:, 1])

    @property
    def ctrl_qpos_adr(self) -> np.ndarray:
        m = self.model
        return np.asarray(m.jnt_qposadr[m.actuator_trnid[:, 0]], np.int32) if m.nu else np.zeros(0, np.int32)

    @property
    def nmocap_delta(self) -> int:
        return 7 if self.mocap_body is not None else 0


def _id(model: mujoco.MjModel, kind, name: str) -> int:
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise ValueError(f"model has no {kind.name[6:].lower()} named {name!r}")
    return i


def qpos_adr(model: mujoco.MjModel, joint: str) -> int:
    return int(model.jnt_qposadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)])


def dof_adr(model: mujoco.MjModel, joint: str) -> int:
    return int(model.jnt_dofadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)])


class Backend:
    """Interface: ``forward(ps)``, ``step(ps, mocap_delta, ctrl)``, host-side constructors."""

    name: str
    spec: PhysicsSpec

    def from_state_row(self, row: np.ndarray):
        """PhysState from a float64 mjSTATE_INTEGRATION row (host side), not yet forwarded."""
        raise NotImplementedError

    def with_qpos_offset(self, row: np.ndarray, offset: jax.Array):
        """PhysState of ``row`` with ``offset`` added to qpos (the add is done in float64)."""
        raise NotImplementedError

    def forward(self, ps) -> tuple[object, Readings]:
        raise NotImplementedError

    def step(self, ps, mocap_delta: jax.Array, ctrl: jax.Array) -> tuple[object, Readings]:
        raise NotImplementedError

    def to_state_row(self, ps) -> np.ndarray:
        """Host side: the float64 integration-state row(s) of a PhysState (any batch shape)."""
        raise NotImplementedError


STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def state_size(model: mujoco.MjModel) -> int:
    return mujoco.mj_stateSize(model, STATE_SPEC)


def f64_to_bits(x: np.ndarray) -> np.ndarray:
    """float64 (..., n) → uint32 (..., 2n): carries exact doubles through float32 JAX."""
    x = np.ascontiguousarray(x, np.float64)
    return x.view(np.uint32)


def bits_to_f64(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, np.uint32).view(np.float64)


def check_ctrl_shapes(spec: PhysicsSpec, mocap_delta: jax.Array, ctrl: jax.Array) -> None:
    if mocap_delta.shape != (spec.nmocap_delta,):
        raise ValueError(f"mocap_delta must have shape ({spec.nmocap_delta},), got {mocap_delta.shape}")
    if ctrl.shape != (spec.model.nu,):
        raise ValueError(f"ctrl must have shape ({spec.model.nu},), got {ctrl.shape}")


def row_fields(m: mujoco.MjModel) -> dict:
    """Offsets of each component inside an mjSTATE_INTEGRATION row."""
    order = [
        ("time", mujoco.mjtState.mjSTATE_TIME), ("qpos", mujoco.mjtState.mjSTATE_QPOS),
        ("qvel", mujoco.mjtState.mjSTATE_QVEL), ("act", mujoco.mjtState.mjSTATE_ACT),
        ("qacc_warmstart", mujoco.mjtState.mjSTATE_WARMSTART), ("ctrl", mujoco.mjtState.mjSTATE_CTRL),
        ("qfrc_applied", mujoco.mjtState.mjSTATE_QFRC_APPLIED),
        ("xfrc_applied", mujoco.mjtState.mjSTATE_XFRC_APPLIED),
        ("eq_active", mujoco.mjtState.mjSTATE_EQ_ACTIVE), ("mocap_pos", mujoco.mjtState.mjSTATE_MOCAP_POS),
        ("mocap_quat", mujoco.mjtState.mjSTATE_MOCAP_QUAT),
    ]
    out, a = {}, 0
    for k, bit in order:
        n = mujoco.mj_stateSize(m, bit)
        out[k] = (a, a + n)
        a += n
    return out
