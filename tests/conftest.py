import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # benchmarks.gymref

FETCH = ["fetch_reach", "fetch_push", "fetch_pick_place", "fetch_slide"]


@pytest.fixture(scope="session")
def native_envs():
    from goaljax.envs import make

    cache = {}

    def get(task, num_threads=0):
        key = (task, num_threads)
        if key not in cache:
            cache[key] = make(task, "native", num_threads=num_threads)
        return cache[key]

    return get
