"""GoAL's queries answered outside the graph: by a person (goaljax.teach) or by the
model-predictive planner (goaljax.mpc, ``--expert mpc``).

Inside the graph a query that triggers does not run a demonstrator: its initial physics
state and goal leave in the chunk's metrics and its place in the budget is reserved
(``GoalTrainer(host_queries=True)``). At each chunk's end the hook (``goaljax.train.run``'s
``hook``) takes the new queries (``new_queries``) and, once answered, applies them
(``HostAnswers.apply``: the demo enters Ω through ``GoalTrainer.answer``, a declined query
goes back to the budget), before the chunk's checkpoint is written; every answered or
declined query is a line of the run's queries.jsonl.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Optional


@dataclass
class Query:
    """One demonstration asked outside the graph: where the episode starts and its goal
    (the fields under "while driven" are a person's, on the teaching page)."""

    id: int
    seed: int  # the run's seed (teach record: the goal's index)
    chunk: int
    iteration: int
    env_steps: int
    goal: Any  # (goal,) numpy
    physics: Any  # the env's physics state (numpy pytree), the episode's first
    c: Optional[float]
    threshold: Optional[float]
    raised: float = dataclasses.field(default_factory=time.time)
    # while driven
    state: Any = None
    obs: list = dataclasses.field(default_factory=list)
    ag: list = dataclasses.field(default_factory=list)
    u: list = dataclasses.field(default_factory=list)
    started: Optional[float] = None
    driven: int = 0  # steps the person took (the rest of H is padding)


def jax_host(tree):
    """A pytree's leaves as numpy arrays."""
    import jax
    import numpy as np

    return jax.tree.map(np.asarray, tree)


def pick(tree, idx):
    """Every leaf of a pytree indexed by ``idx``."""
    import jax

    return jax.tree.map(lambda x: x[idx], tree)


def finite(x):
    """A float for the logs: rounded, or None where it is not finite."""
    x = float(x)
    return round(x, 6) if math.isfinite(x) else None


def fresh_line() -> str:
    """What starts a message on its own line after the progress bar (redrawn in place on a tty)."""
    return "\n" if sys.stderr.isatty() else ""


def new_queries(m, seeds, ci: int, every: int, per_iter: int):
    """The queries a chunk's metrics ``m`` hold (``query_mask`` (S, K, cap)): per query its
    index (member, iteration in the chunk, slot) and the fields of a ``Query`` but ``id``
    (``physics`` None unless the graph put it in: host queries)."""
    import numpy as np

    mask = np.asarray(m["query_mask"])
    goals, cs, thr = np.asarray(m["query_goals"]), np.asarray(m["query_c"]), np.asarray(m["query_threshold"])
    phys = jax_host(m["query_physics"]) if "query_physics" in m else None
    for i, s in enumerate(seeds):
        for k, j in zip(*np.nonzero(mask[i])):
            it = ci * every + int(k) + 1
            yield (i, int(k), int(j)), dict(
                seed=s, chunk=ci + 1, iteration=it, env_steps=it * per_iter, goal=goals[i, k, j],
                physics=None if phys is None else pick(phys, (i, k, j)), c=finite(cs[i, k, j]),
                threshold=finite(thr[i, k]))


class HostAnswers:
    """What a hook shares: its start, answers into the carry, each a line of
    queries.jsonl. Its subclass sets ``logdir`` and calls ``start`` first from its own."""

    SLOTS = 4  # answers applied per compiled call (more are applied in several calls)

    def start(self, tr, env, carry, seeds, per_iter):
        """The trainer's answer and decline, vmapped and jitted; the queries a stopped run
        left pending (asked, never answered) go back to the budget."""
        import jax
        import numpy as np

        self.tr, self.seeds, self.per_iter = tr, list(seeds), per_iter
        self.eval_every = tr.cfg.run.eval_every
        self._answer = jax.jit(jax.vmap(tr.answer))
        self._decline = jax.jit(jax.vmap(tr.decline))
        pend = np.asarray(carry.pending)
        if pend.any():
            carry = self._decline(carry, jax.numpy.asarray(pend))
        return carry

    def apply(self, carry, answers: list, chunk: int):
        """Each answer into its seed's carry: demos through ``GoalTrainer.answer``, declined
        or unanswered queries through ``decline``; each logged to queries.jsonl under the
        ``chunk`` whose checkpoint first holds it (a resume from an earlier one drops the
        line with the answer)."""
        import jax.numpy as jnp
        import numpy as np

        from goaljax import demofile, replay

        if not answers:
            return carry
        S, env = len(self.seeds), self.tr.base.env
        declines = np.zeros(S, np.int32)
        demos = [[] for _ in range(S)]
        for q, ep, who, secs in answers:
            i = self.seeds.index(q.seed)
            if ep is None:
                declines[i] += 1
            else:
                demos[i].append(ep)
            self._log(q, ep, who, secs, chunk)
        if declines.any():
            carry = self._decline(carry, jnp.asarray(declines))
        # an empty slot: one demo's arrays, zeros (its mask is off)
        blank = {k: np.zeros(shape[1:], np.float32) for k, shape in demofile.expected_shapes(env, 1).items()}
        while any(demos):
            batch = [[d.pop(0) if d else None for _ in range(self.SLOTS)] for d in demos]
            stack = lambda k: jnp.asarray(np.stack([np.stack([np.asarray((e or blank)[k], np.float32) for e in row])
                                                    for row in batch]))
            eps = replay.Episodes(obs=stack("obs"), ag=stack("ag"), g=stack("g"), u=stack("u"))
            mask = jnp.asarray(np.asarray([[e is not None for e in row] for row in batch]))
            carry = self._answer(carry, eps, stack("ok"), mask)
        return carry

    def _log(self, q: Query, ep, who: str, secs: float, chunk: int) -> None:
        from goaljax.rundir import QUERIES

        row = {"seed": q.seed, "chunk": chunk, "raised_in_chunk": q.chunk, "iteration": q.iteration,
               "env_steps": q.env_steps,
               "goal": [round(float(x), 5) for x in q.goal], "c": q.c, "threshold": q.threshold,
               "answered_by": None if ep is None else who, "declined": ep is None,
               "demo_success": None if ep is None else bool(ep["ok"] > 0.5),
               "seconds": round(secs, 2), "steps_driven": q.driven if who == "person" else None}
        with open(os.path.join(self.logdir, QUERIES), "a") as f:
            f.write(json.dumps(row) + "\n")
