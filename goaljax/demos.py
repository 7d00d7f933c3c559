"""What the algorithms with a demonstrator share: Ω (the demonstration buffer, relabeled
within a window at sample time), the Q-filter, the seed-axis cond, and ``AroundDDPG``
(the wrapped DDPG+HER trainer, demo rollouts and the chunk).

Ω holds whole demo episodes. A demo step i is an example for the demo's own goal (if the
demo reached it) and for the goals achieved at s_{i+1} … s_{min(i+N, H)} (Sec. 4.1.1,
Fig. 2): the relabel grid is sampled at train time, not materialized.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from goaljax import replay
from goaljax.config import number_or_off
from goaljax.trainer import SEED_AXIS, Trainer, knob


@struct.dataclass
class DemoBuffer:
    data: replay.Episodes  # leading axis: capacity
    ok: jax.Array  # (cap,) 1.0 if the demo reached its goal
    size: jax.Array  # () int32


def demo_init(cap, horizon, obs_size, goal_size, action_size) -> DemoBuffer:
    b = replay.init(cap, horizon, obs_size, goal_size, action_size)
    return DemoBuffer(b.data, jnp.zeros(cap, jnp.float32), jnp.zeros((), jnp.int32))


def demo_add(om: DemoBuffer, eps: replay.Episodes, ok, mask) -> DemoBuffer:
    """Append the episodes whose ``mask`` is set (masked triggers; the rest are dropped)."""
    cap = om.ok.shape[0]
    slot = jnp.where(mask, om.size + jnp.cumsum(mask.astype(jnp.int32)) - 1, cap)  # cap → dropped
    data = jax.tree.map(lambda a, b: a.at[slot].set(b, mode="drop"), om.data, eps)
    return DemoBuffer(data, om.ok.at[slot].set(ok, mode="drop"),
                      jnp.minimum(om.size + mask.sum().astype(jnp.int32), cap))


def as_replay(om: DemoBuffer) -> replay.Buffer:
    """Ω's demos as a replay buffer (baselines' demo buffer: HER-relabeled like R)."""
    return replay.Buffer(om.data, om.size, jnp.zeros((), jnp.int32))


def window_valid(horizon: int, window: int, ok):
    """Relabel grid of one demo (Fig. 2): cell (i, k) is step i with goal ag[i+k];
    k = 0 means the demo's own goal (valid iff the demo succeeded), k ≥ 1 valid iff
    i + k ≤ H, i.e. goals s_{i+1} … s_{min(i+N, H)}. Returns (H, N+1) float."""
    i = jnp.arange(horizon)[:, None]
    k = jnp.arange(window + 1)[None, :]
    return jnp.where(k == 0, ok, (i + k <= horizon).astype(jnp.float32))


def demo_entries(om: DemoBuffer, window: int, member_window=None):
    """Number of (s, a, g) examples in Ω (each filled demo's valid relabel cells).
    ``member_window``: a batched grid's N for this member (traced, ≤ ``window``), else None."""
    H = om.data.u.shape[1]
    if member_window is None:
        cells = jax.vmap(lambda ok: window_valid(H, window, ok).sum())(om.ok)
    else:  # the grid of the largest window, its columns beyond the member's masked off
        upto = (jnp.arange(window + 1) <= member_window).astype(jnp.float32)
        cells = jax.vmap(lambda ok: (window_valid(H, window, ok) * upto).sum())(om.ok)
    return jnp.sum(jnp.where(jnp.arange(om.ok.shape[0]) < om.size, cells, 0.0))


def window_steps(fraction: float, horizon: int) -> int:
    """The relabel window N in env steps for ``--relabel_window`` ``fraction`` (at least 1)."""
    return max(1, int(round(fraction * horizon)))


def window_cells(horizon: int, window: int):
    """The (i, k ≥ 1) cells of the relabel grid, a static (W, 2) table."""
    return np.asarray([(i, k) for i in range(horizon) for k in range(1, window + 1) if i + k <= horizon],
                      np.int32).reshape(-1, 2)


def demo_sample(om: DemoBuffer, key, batch: int, window: int, member_window=None):
    """``batch`` examples uniformly over Ω's valid relabel cells: (obs, goal, action).

    A demo is drawn with probability ∝ its number of cells (ok·H own-goal cells + W
    window cells; by inverse CDF, so Ω's unfilled capacity changes no draw), then one of
    its cells uniformly: an index < ok·H is step i with the demo's own goal, the rest
    index the window cells row by row, (0, 1) … (0, N), (1, 1) …: a static table (O(1)
    per sample), or for a batched grid's traced ``member_window`` (≤ ``window``) the same
    order from the rows' lengths min(N, H − i) (the same cells for the same index)."""
    H = om.data.u.shape[1]
    cap = om.ok.shape[0]
    own = om.ok * H  # (cap,) own-goal cells per demo (0 if it missed its goal)
    if member_window is None:
        table = jnp.asarray(window_cells(H, window))
        n_win = table.shape[0]
    else:
        row_len = jnp.clip(H - jnp.arange(H), 0, member_window).astype(jnp.int32)
        ends = jnp.cumsum(row_len)  # cells in rows 0..i
        n_win = ends[-1]
    n = jnp.where(jnp.arange(cap) < om.size, own + n_win, 0.0)
    k_d, k_c = jax.random.split(key)
    cdf = jnp.cumsum(n)
    d = jnp.minimum(jnp.searchsorted(cdf, jax.random.uniform(k_d, (batch,)) * cdf[-1], side="right"),
                    jnp.maximum(om.size, 1) - 1)
    idx = jnp.minimum(jnp.floor(jax.random.uniform(k_c, (batch,)) * n[d]), n[d] - 1).astype(jnp.int32)
    is_own = idx < own[d]
    j = jnp.clip(idx - own[d].astype(jnp.int32), 0, n_win - 1)
    if member_window is None:
        ci, ck = table[j, 0], table[j, 1]
    else:
        ci = jnp.searchsorted(ends, j, side="right")
        ck = j - (ends[ci] - row_len[ci]) + 1
    i = jnp.where(is_own, idx, ci)
    k = jnp.where(is_own, 0, ck)
    g = jnp.where(is_own[:, None], om.data.g[d], om.data.ag[d, jnp.minimum(i + k, H)])
    return om.data.obs[d, i], g, om.data.u[d, i]


def q_filter_mask(q_demo, q_pi, eta: float, form: str):
    """Sec. 4.1's Q-filter. ``form`` "text": keep iff Q(s,f,g) > Q(s,π,g) + η|Q(s,π,g)|, the
    demo significantly better (the sign Sec. 4.1's and 5.4.2's words give); "printed":
    keep iff Q(s,f,g) > Q(s,π,g) − η|Q(s,π,g)|, the formula as printed (and Sec. 2's "filter
    transitions where the agent action is significantly better"; ``--q_filter_form``'s
    default). See docs/goal.md."""
    margin = eta * jnp.abs(q_pi)
    return q_demo > (q_pi + margin if form == "text" else q_pi - margin)


def q_filter(nets, critic_params, eta, o, g, u_demo, u_pi, form: str):
    """``q_filter_mask`` on normalized inputs; all rows kept when ``eta`` is None (off)."""
    if eta is None:
        return jnp.ones(o.shape[0], bool)
    return q_filter_mask(nets.critic.apply(critic_params, o, g, u_demo), nets.critic.apply(critic_params, o, g, u_pi),
                         eta, form)


def any_across_seeds(x: jax.Array) -> jax.Array:
    """``x`` (bool) reduced with OR over the seeds of a ``vmap(..., axis_name=SEED_AXIS)``.

    Outside such a vmap it is ``x`` itself (a ``lax.cond`` on it then runs as a select
    under a plain vmap: the same result, both branches paid)."""
    try:
        return jax.lax.pmax(x.astype(jnp.int32), SEED_AXIS) > 0
    except NameError:  # not under the named seed vmap
        return x


@dataclasses.dataclass(frozen=True)
class AroundDDPG:
    """What GoAL and DDPG+Demo share: the DDPG+HER ``Trainer`` they wrap (their carry
    holds its carry as ``base``), the frozen demonstrator, and the chunk."""

    base: Trainer
    demonstrator: Callable  # (obs, goal, key) -> action, single example

    @property
    def cfg(self):
        return self.base.cfg

    @property
    def gc(self):
        """The GoAL / demonstration settings (``cfg.goal``)."""
        return self.base.cfg.goal

    @property
    def window(self) -> int:
        """Ω's relabel window N in steps (``--relabel_window`` × H, at least 1); with the
        window in a batched grid, the grid's largest (the static bound of the shapes)."""
        return window_steps(self.gc.relabel_window, self.base.env.episode_length)

    def member_window(self, b):
        """This member's N in steps when a batched grid varies it (a traced scalar), else
        None: the static ``window``. ``b``: the DDPG+HER carry (its knobs)."""
        return knob(b, "window_steps", None)

    @property
    def eta(self) -> Optional[float]:
        """The Q-filter's margin η; None: no Q-filter (``--q_filter_eta off``)."""
        return number_or_off(self.gc.q_filter_eta, "q_filter_eta")

    def demo_rollout(self, s, key, knobs=None):
        """The demonstrator from env states ``s`` (batched), H steps: Episodes and final success.
        With ``knobs`` holding a batched grid's demo noise, the (clean) demonstrator's actions
        get that member's noise here, with the key ``expert.noisy`` would have used."""
        from goaljax.expert import add_noise

        def one(o, g, k):
            u = self.demonstrator(o, g, k)
            if knobs and "demo_noise_prob" in knobs:
                u = add_noise(u, k, knobs["demo_noise_prob"], knobs["demo_noise_std"])
            return u

        pol = jax.vmap(one)
        eps, s_T = self.base.rollout_from(s, key, lambda o, g, k: pol(o, g, jax.random.split(k, o.shape[0])))
        return eps, s_T.success

    def chunk_of(self, c, extra: Callable):
        """``eval_every`` iterations, then the deterministic evaluation, plus ``extra(c)`` metrics."""
        c, m = jax.lax.scan(self.iteration, c, None, self.cfg.run.eval_every)
        b = c.base
        key, k_eval = jax.random.split(b.key)
        m = {**m, **self.base.evaluations(b, k_eval), **extra(c)}
        return c.replace(base=b.replace(key=key)), m
