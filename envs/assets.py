"""gymnasium-robotics' MJCF assets, loaded from the installed package (never copied into
goaljax), or from the folder ``$GOALJAX_ASSETS`` names: a copy of the package's
``envs/assets`` for a machine where it is not installed (``experiments/device_prep.sh``)."""

from __future__ import annotations

import functools
import importlib.util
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
    # found, not imported: importing gymnasium_robotics registers its envs and prints a
    # reward-version warning on every run; only its files are used
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(
            "goaljax loads the benchmark's MJCF models from gymnasium-robotics: "
            "pip install 'gymnasium-robotics==1.4.2'"
        )
    return os.path.join(list(spec.submodule_search_locations)[0], "envs", "assets")


def load_spec(relpath: str) -> mujoco.MjSpec:
    path = os.path.join(asset_dir(), relpath)
    if not os.path.exists(path):
        raise FileNotFoundError(f"gymnasium-robotics asset missing: {path}")
    return mujoco.MjSpec.from_file(path)
