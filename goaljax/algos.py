"""The algorithms, by ``--algo`` name: how to build each trainer around DDPG+HER.

Every trainer has the same interface: ``init(key) -> carry`` and
``chunk(carry) -> (carry, metrics)`` (``eval_every`` iterations and one evaluation),
both pure and vmappable over seeds. ``her`` and ``ddpg`` are the ``Trainer`` itself
(``ddpg``: no relabeling); ``goal``, ``ddpg_demo``, ``goalgail`` and ``dqfd`` wrap it and
need a demonstrator.
"""

from __future__ import annotations

from typing import Callable, Optional

from goaljax.config import Config
from goaljax.trainer import make_trainer

WITH_DEMONSTRATOR = ("goal", "ddpg_demo", "goalgail", "dqfd")


def needs_demonstrator(algo: str) -> bool:
    return algo in WITH_DEMONSTRATOR


def demonstrator_for(cfg: Config, env) -> Callable:
    """``--expert`` resolved for the task, with the imperfect-demonstrator noise (Sec. 5.4.4)."""
    from goaljax import expert

    g = cfg.goal
    return expert.noisy(expert.resolve(cfg.env.task, g.expert, env=env), g.demo_noise_prob, g.demo_noise_std)


def file_demos(cfg: Config, env):
    """The ``--demos`` file's demonstrator (goaljax.demofile.FileDemos), or None; its
    arrays are checked against ``env`` here, before anything compiles (DemoFileError)."""
    from goaljax import demofile

    if cfg.goal.demos is None:
        return None
    return demofile.FileDemos(demofile.load(cfg.goal.demos, env)[0], cfg.goal.demos)


def build_trainer(cfg: Config, env, demonstrator: Optional[Callable] = None, host_queries: bool = False):
    """The trainer ``cfg.run.algo`` names; for those with demonstrations, ``demonstrator``
    (``(obs, goal, key) -> action``) defaults to ``demonstrator_for(cfg, env)``, or to the
    ``--demos`` file's episodes for those that collect demos up front; ``host_queries``:
    GoAL's queries are answered outside the graph (goaljax.teach)."""
    base = make_trainer(cfg, env)
    cfg, env = base.cfg, base.env  # defaults resolved; with --goal_split, the training half's goals
    algo = cfg.run.algo
    if not needs_demonstrator(algo):
        return base
    given = file_demos(cfg, env)
    if demonstrator is None:
        demonstrator = given if given is not None and algo != "goal" else demonstrator_for(cfg, env)
    if algo == "goal":
        from goaljax.goal import make_goal_trainer

        return make_goal_trainer(env, base, demonstrator, host_queries, given)
    if algo == "goalgail":
        from goaljax.goalgail import make_goalgail_trainer

        return make_goalgail_trainer(env, base, demonstrator)
    if algo == "dqfd":
        from goaljax.dqfd import make_dqfd_trainer

        return make_dqfd_trainer(env, base, demonstrator)
    from goaljax.ddpg_demo import make_ddpg_demo_trainer

    return make_ddpg_demo_trainer(env, base, demonstrator)
