"""goaljax goal environments: ``make(name, physics, model)`` and ``list_tasks()``.

``physics``: ``"native"`` (MuJoCo C on a thread pool, called from the jitted graph; the
right choice on CPU), ``"mjx"`` (pure JAX; the right choice on GPU/TPU) or ``"auto"``
(native on CPU, mjx on an accelerator). ``model``: ``"reference"`` (the shipped MJCF,
native only) or ``"pruned"`` (the fast variant both backends run); ``None`` picks
reference where the backend can run it, else pruned. ``env.physics`` and
``env.model`` record what was chosen.

Tasks live in a registry (``TASKS``, ``register``): each names its builder, family and
episode length, so a new task needs no edit here (its training recipe:
``goaljax.recipes``).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax

from goaljax.envs.base import GoalEnv, State

PHYSICS = ("auto", "mjx", "native")
MODELS = ("reference", "pruned")


@dataclasses.dataclass(frozen=True)
class Task:
    """One registered task: how to build it and what a trainer needs before building it.

    ``build(backend_cls, model, **kw) -> GoalEnv``; ``family`` groups tasks that share a
    training recipe (``goaljax.recipes``)."""

    name: str
    family: str  # "fetch" | "hand" | "point2d", or a new one
    episode_length: int
    build: Callable[..., GoalEnv]
    physical: bool = True  # False: analytic (no physics backend, no model)


TASKS: dict[str, Task] = {}


def register(task: Task) -> Task:
    """Add a task to ``make`` and ``list_tasks`` (a user's own task, too)."""
    if task.name in TASKS:
        raise ValueError(f"task {task.name!r} is already registered")
    TASKS[task.name] = task
    return task


def _fetch(name):
    def build(cls, model, **kw):
        from goaljax.envs.fetch import FetchEnv

        return FetchEnv(name, cls, model, **kw)

    return build


def _hand_reach(cls, model, **kw):
    from goaljax.envs.hand import HandReachEnv

    kw.pop("rotation_symmetric", None)
    return HandReachEnv(cls, model, **kw)


def _hand_manipulate(name):
    def build(cls, model, **kw):
        from goaljax.envs.hand import HandManipulateEnv

        return HandManipulateEnv(name, cls, model, **kw)

    return build


def _point2d(cls=None, model=None, **kw):
    from goaljax.envs.point2d import Point2D

    return Point2D()


for _n in ("fetch_reach", "fetch_push", "fetch_pick_place", "fetch_slide"):
    register(Task(_n, "fetch", 50, _fetch(_n)))
register(Task("hand_reach", "hand", 50, _hand_reach))
for _n in ("hand_block", "hand_egg", "hand_pen"):
    register(Task(_n, "hand", 100, _hand_manipulate(_n)))
register(Task("point2d", "point2d", 50, _point2d, physical=False))


def list_tasks() -> list[str]:
    return list(TASKS)


def task(name: str) -> Task:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[name]


def resolve_physics(physics: str) -> str:
    if physics not in PHYSICS:
        raise ValueError(f"unknown physics {physics!r}; valid: {', '.join(PHYSICS)}")
    if physics == "auto":
        return "native" if jax.default_backend() == "cpu" else "mjx"
    return physics


def make(name: str, physics: str = "auto", model: str | None = None, num_threads: int = 0,
         rotation_symmetric: bool = False) -> GoalEnv:
    """Build one single-instance env; batch with ``jax.vmap(env.reset)``/``jax.vmap(env.step)``.

    ``num_threads`` sets the native backend's thread pool (0: all CPUs).
    ``rotation_symmetric`` (hand_block/egg/pen): treat q and −q as the same rotation
    (the reference does not; default False reproduces it).
    """
    t = task(name)
    backend = resolve_physics(physics)
    if model is not None and model not in MODELS:
        raise ValueError(f"unknown model {model!r}; valid: {', '.join(MODELS)} (or None)")
    if not t.physical:
        return t.build()
    if model is None:
        model = "reference" if backend == "native" else "pruned"
    if backend == "mjx" and model == "reference":
        raise ValueError(
            f"{name}: MJX cannot load the reference model (mesh geoms with margins); "
            "use model='pruned' or physics='native'"
        )
    if backend == "native":
        from goaljax.envs.physics.native import NativeBackend as cls

        kw = {"num_threads": num_threads}
    else:
        from goaljax.envs.physics.mjx_backend import MjxBackend as cls

        kw = {}
    if t.family == "hand":
        kw["rotation_symmetric"] = rotation_symmetric
    return t.build(cls, model, **kw)


__all__ = ["make", "list_tasks", "task", "register", "Task", "TASKS", "GoalEnv", "State", "PHYSICS", "MODELS"]
