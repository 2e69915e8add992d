"""highway_fast: the numpy neighbour search and observation give highway-env's own results bit for bit."""
from __future__ import annotations

from types import MethodType

import numpy as np
import pytest

pytest.importorskip("highway_env")

from highway_env.envs.common.observation import KinematicObservation  # noqa: E402
from highway_env.road.road import Road  # noqa: E402

from iters.core.envs import highway_fast  # noqa: E402
from iters.core.envs.highway import make_env  # noqa: E402


def _episode(env, seed: int, rng: np.random.Generator) -> list[tuple]:
    obs, info = env.reset(seed=seed)
    out = [(obs.copy(), info["frame"])]
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(int(rng.integers(0, 5)))
        out.append((obs.copy(), r, info["r_true"], term, trunc, info["frame"], info["crashed"]))
        done = term or trunc
    return out


def test_every_call_answers_as_highway_env_does() -> None:
    env = make_env()
    rng = np.random.default_rng(5)
    calls = {"neighbours": 0, "observe": 0}
    try:
        for ep in range(4):
            env.reset(seed=40 + ep)
            u = env.unwrapped
            road, fast_nv = u.road, u.road.neighbour_vehicles
            assert isinstance(fast_nv.__self__, highway_fast.NeighbourIndex)
            fast_obs = u.observation_type.observe

            def neighbours(vehicle, lane_index=None, road=road, fast_nv=fast_nv):
                want = Road.neighbour_vehicles(road, vehicle, lane_index)
                got = fast_nv(vehicle, lane_index)
                assert got[0] is want[0] and got[1] is want[1]
                calls["neighbours"] += 1
                return want

            def observe(obs_type=u.observation_type, fast_obs=fast_obs):
                want = KinematicObservation.observe(obs_type)
                got = fast_obs()
                assert got.dtype == want.dtype and np.array_equal(got, want)
                calls["observe"] += 1
                return want

            road.neighbour_vehicles = neighbours
            u.observation_type.observe = observe
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(int(rng.integers(0, 5)))
                done = term or trunc
    finally:
        env.close()
    assert calls["neighbours"] > 1000 and calls["observe"] > 20


def test_whole_episodes_are_the_same_with_and_without_the_fast_paths() -> None:
    runs = []
    for fast in (False, True):
        env = make_env(fast_paths=fast)
        rng = np.random.default_rng(11)
        try:
            runs.append([step for ep in range(3) for step in _episode(env, 7 + ep, rng)])
        finally:
            env.close()
        assert isinstance(env.unwrapped.road.neighbour_vehicles.__self__, highway_fast.NeighbourIndex) == fast
    plain, fast = runs
    assert len(plain) == len(fast) > 30
    for a, b in zip(plain, fast):
        assert np.array_equal(a[0], b[0]) and a[1:] == b[1:]


def test_other_observations_keep_highway_envs_own_code() -> None:
    env = make_env({"observation": {"features": ["presence", "x", "y", "vx", "vy", "heading"]}})
    try:
        env.reset(seed=0)
        obs_type = env.unwrapped.observation_type
        assert "observe" not in obs_type.__dict__  # the class's observe
        assert isinstance(env.unwrapped.road.neighbour_vehicles.__self__, highway_fast.NeighbourIndex)
        env.step(1)
    finally:
        env.close()
