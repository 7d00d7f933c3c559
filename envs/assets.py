"""gymnasium-robotics' MJCF assets, loaded from the installed package (never copied into
goaljax), or from the folder ``$GOALJAX_ASSETS`` names: a copy of the package's
``envs/assets`` for a machine where it is not installed (``experiments/device_prep.sh``)."""

from __future__ import annotations

import functools
import os

import mujoco


ASSET_ENV = "GOALJAX_ASSETS"  # a copy of gymnasium-robotics' envs/assets (a machine without the package)


@functools.lru_cache(maxsize=None)
def asset_dir() -> str:
    d = os.environ.get(ASSET_ENV)
    if d:
        if not os.path.isdir(os.path.join(d, "hand")) or not os.path.isdir(os.path.join(d, "fetch")):
            raise FileNotFoundError(f"{ASSET_ENV}={d}: not a copy of gymnasium-robotics' envs/assets "
                                    "(needs its fetch/ and hand/ folders)")
        return d
    try:
        import gymnasium_robotics  # noqa: F401  (only its files are used)
    except ImportError as e:  # pragma: no cover - a declared dependency
        raise ImportError(
            "goaljax loads the benchmark's MJCF models from gymnasium-robotics: "
            "pip install 'gymnasium-robotics==1.4.2'"
        ) from e
    return os.path.join(os.path.dirname(gymnasium_robotics.__file__), "envs", "assets")


def load_spec(relpath: str) -> mujoco.MjSpec:
    path = os.path.join(asset_dir(), relpath)
    if not os.path.exists(path):
        raise FileNotFoundError(f"gymnasium-robotics asset missing: {path}")
    return mujoco.MjSpec.from_file(path)
