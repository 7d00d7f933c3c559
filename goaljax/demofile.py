"""Demonstrations in a file: what ``python -m goaljax.teach record`` writes and
``--demos FILE`` reads (DDPG+Demo, goalGAIL and DQfD replay them instead of the expert's;
GoAL starts Ω with them).

One ``.npz`` holds n whole episodes of one task: ``obs`` (n, H+1, obs), ``ag`` (n, H+1,
goal), ``g`` (n, goal), ``u`` (n, H, action), ``ok`` (n,) 1.0 where the episode reached
its goal, and ``meta``, a JSON string (task, who demonstrated, seconds per demo). Every
array is checked against the task's env before anything is compiled; a file that does
not fit is refused with one line naming what is wrong.
"""

from __future__ import annotations

import json
import os

import numpy as np

FIELDS = ("obs", "ag", "g", "u", "ok")


class DemoFileError(ValueError):
    pass


def expected_shapes(env, n: int) -> dict:
    H, o, g, a = env.episode_length, env.observation_size, env.goal_size, env.action_size
    return {"obs": (n, H + 1, o), "ag": (n, H + 1, g), "g": (n, g), "u": (n, H, a), "ok": (n,)}


def save(path: str, demos: dict, meta: dict) -> None:
    """Write ``demos`` (the FIELDS, numpy arrays) and ``meta`` to ``path`` atomically (a
    temporary file renamed over it: an interrupted write leaves the old file whole)."""
    arrays = {k: np.asarray(demos[k], np.float32) for k in FIELDS}
    tmp = f"{path}.tmp-{os.getpid()}.npz"
    with open(tmp, "wb") as f:
        np.savez(f, **arrays, meta=np.asarray(json.dumps(meta)))
    os.replace(tmp, path)


def episodes(arrays: dict) -> list:
    """A file's arrays as one dict of FIELDS per episode (to append to and ``save_episodes``)."""
    return [{k: arrays[k][i] for k in FIELDS} for i in range(arrays["ok"].shape[0])]


def save_episodes(path: str, eps: list, meta: dict) -> None:
    """``save`` of a list of per-episode dicts (each with the FIELDS)."""
    save(path, {k: np.stack([e[k] for e in eps]) for k in FIELDS}, meta)


def load(path: str, env) -> tuple[dict, dict]:
    """(arrays, meta) of a demo file for ``env``'s task; DemoFileError if it does not fit."""
    if not os.path.isfile(path):
        raise DemoFileError(f"--demos {path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in FIELDS + ("meta",) if k not in z.files]
            if missing:
                raise DemoFileError(f"--demos {path}: missing {', '.join(missing)} (a demo file has "
                                    f"{', '.join(FIELDS)} and meta)")
            arrays = {k: np.asarray(z[k], np.float32) for k in FIELDS}
            meta = json.loads(str(z["meta"]))
    except DemoFileError:
        raise
    except (OSError, ValueError, EOFError) as e:  # not an npz, truncated, bad JSON
        raise DemoFileError(f"--demos {path}: not a readable demo file ({type(e).__name__})")
    if meta.get("task") != env.name:
        raise DemoFileError(f"--demos {path}: demos of {meta.get('task')!r}, the run's task is {env.name!r}")
    n = arrays["ok"].shape[0] if arrays["ok"].ndim == 1 else -1
    if n <= 0:
        raise DemoFileError(f"--demos {path}: no demos in it")
    for k, shape in expected_shapes(env, n).items():
        if arrays[k].shape != shape:
            raise DemoFileError(f"--demos {path}: {k} has shape {arrays[k].shape}, {env.name} needs {shape}")
        if not np.isfinite(arrays[k]).all():
            raise DemoFileError(f"--demos {path}: {k} holds non-finite values")
    if not np.isin(arrays["ok"], (0.0, 1.0)).all():
        raise DemoFileError(f"--demos {path}: ok must be 0 or 1 for each demo")
    if np.abs(arrays["u"]).max() > 1.0 + 1e-6:
        raise DemoFileError(f"--demos {path}: actions outside the action space [-1, 1]")
    return arrays, meta


class FileDemos:
    """The demonstrator of a run given ``--demos FILE``: the file's episodes, replayed
    instead of an expert's (DDPG+Demo, goalGAIL, DQfD collect nothing up front). Called
    as a policy it fails: the file answers no query."""

    def __init__(self, arrays: dict, path: str):
        self.arrays, self.path = arrays, path

    @property
    def n(self) -> int:
        return int(self.arrays["ok"].shape[0])

    def episodes(self):
        """(replay.Episodes, ok) as device arrays."""
        import jax.numpy as jnp

        from goaljax import replay

        a = {k: jnp.asarray(v) for k, v in self.arrays.items()}
        return replay.Episodes(obs=a["obs"], ag=a["ag"], g=a["g"], u=a["u"]), a["ok"]

    def __call__(self, o, g, key):
        raise TypeError(f"the demos of {self.path} answer no query: this algorithm needs an expert (--expert)")
