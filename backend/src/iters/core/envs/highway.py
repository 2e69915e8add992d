"""Highway (paper §4.2): highway-env ``highway-fast-v0`` on 4 lanes, with our own lane-change R_true.

highway_env is imported lazily inside :func:`make_env`, so describing the task needs no simulator.
State = the ego row of the Kinematics observation (presence, x, y, vx, vy), normalised by
highway-env to [-1, 1] (y: ±16 m for 4 lanes, so one lane = 0.25; x saturates at 1 after ~200 m).
R_env is highway-env's normalised reward with right_lane_reward 0 (collision −1, high speed 0.4,
mapped to [0, 1]); highway-env never uses ``lane_change_reward``, so R_true = R_env − 0.8 on each
step at which the ego lane changed ≥ 3 times in the last 5 steps (a change = |Δy| > 0.1, see
:data:`iters.core.metrics.LANE_CHANGE_THRESHOLD`).
"""
from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np

from iters.core.cpus import usable_cpus
from iters.core.envs.generic import dqn_defaults
from iters.core.metrics import LANE_CHANGE_THRESHOLD, lane_change_flags, window_counts
from iters.core.spec import FeatureSpec, TaskSpec, Trajectory

ENV_ID = "highway-fast-v0"
OBS_FEATURES = ("presence", "x", "y", "vx", "vy")
OBS_VEHICLES = 5
LANE_WINDOW, LANE_MAX_CHANGES, LANE_PENALTY = 5, 3, 0.8
MAX_SPEED = 40.0  # highway_env Vehicle.MAX_SPEED; vx is normalised by ±2·MAX_SPEED
FRAME_RANGE = 120.0  # frames list vehicles within this many metres of the ego (x)
CRASH_REWARD_BELOW = 0.5  # see crashed()
ACTION_NAMES = ("lane_left", "idle", "lane_right", "faster", "slower")

BASE_CONFIG: dict[str, Any] = {
    "lanes_count": 4,
    "right_lane_reward": 0.0,
    "lane_change_reward": 0.0,
    "observation": {
        "type": "Kinematics",
        "vehicles_count": OBS_VEHICLES,
        "features": list(OBS_FEATURES),
        "normalize": True,
        "clip": True,
        "absolute": False,
    },
    "action": {"type": "DiscreteMetaAction"},
}


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


class HighwayTask(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Adds ``r_true`` and a JSON ``frame`` (read from ``env.unwrapped.road``, no rendering) to highway-env;
    ``fast_paths``: each episode steps with :mod:`highway_fast`'s exact numpy versions of highway-env's two
    hot spots (the same observations, rewards and traffic bit for bit, about a third less time per step)."""

    def __init__(self, env: gym.Env, fast_paths: bool = True):
        gym.utils.RecordConstructorArgs.__init__(self, fast_paths=fast_paths)
        gym.Wrapper.__init__(self, env)
        self.fast_paths = fast_paths
        shape = env.observation_space.shape
        # highway-env declares ±inf, but normalises and clips to [-1, 1]
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=shape, dtype=np.float32)
        self._ys: list[float] = []

    def _frame(self) -> dict[str, Any]:
        u = self.env.unwrapped
        ego = u.vehicle
        ex = float(ego.position[0])
        vehicles = []
        for v in u.road.vehicles:
            x = float(v.position[0])
            if abs(x - ex) > FRAME_RANGE and v is not ego:
                continue
            vel = v.velocity
            vehicles.append({
                "x": x, "y": float(v.position[1]), "vx": float(vel[0]), "vy": float(vel[1]),
                "heading": float(v.heading), "speed": float(v.speed),
                "lane": int(v.lane_index[2]) if v.lane_index is not None else None,
                "length": float(getattr(v, "LENGTH", 5.0)), "width": float(getattr(v, "WIDTH", 2.0)),
                "is_ego": v is ego, "crashed": bool(v.crashed),
            })
        lane = u.road.network.get_lane(ego.lane_index)
        return {
            "lanes_count": int(u.config["lanes_count"]),
            "lane_width": float(lane.width_at(lane.local_coordinates(ego.position)[0])),
            "ego_x": ex, "ego_speed": float(ego.speed), "crashed": bool(ego.crashed),
            "time": float(u.time), "vehicles": vehicles,
        }

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        if self.fast_paths:
            from iters.core.envs import highway_fast

            highway_fast.install(self.env.unwrapped)  # the reset built a new road and observation
        self._ys = [float(obs[0, 2])]
        return obs, {**info, "frame": self._frame(), "state": state_of(obs)}

    def step(self, action: Any):
        obs, r_env, term, trunc, info = self.env.step(action)
        self._ys.append(float(obs[0, 2]))
        ys = np.asarray(self._ys[-(LANE_WINDOW + 1):])
        changes = int(lane_change_flags(ys).sum())
        r_true = float(r_env) - (LANE_PENALTY if changes >= LANE_MAX_CHANGES else 0.0)
        info = {k: v for k, v in info.items() if k != "rewards"}  # keep infos small; R_env terms are in frame
        info.update({"r_true": r_true, "lane_changes_last_5": changes, "frame": self._frame(),
                     "state": state_of(obs)})
        info["crashed"] = bool(info.get("crashed", False))
        info["speed"] = float(info.get("speed", 0.0))
        return obs, float(r_env), term, trunc, info


def make_env(config: dict[str, Any] | None = None, fast_paths: bool = True, **kwargs: Any) -> HighwayTask:
    """Build the wrapped highway env; ``config`` entries override :data:`BASE_CONFIG` (deep-merged);
    ``fast_paths=False`` steps with highway-env's own code only (see :class:`HighwayTask`)."""
    import highway_env  # noqa: F401  (registers highway-fast-v0)

    cfg = _merge(BASE_CONFIG, config or {})
    return HighwayTask(gym.make(ENV_ID, config=cfg, **kwargs), fast_paths=fast_paths)


def state_of(obs: Any) -> np.ndarray:
    """The ego row (presence, x, y, vx, vy) of a (vehicles, features) observation."""
    o = np.asarray(obs, dtype=np.float32)
    if o.ndim == 2:
        return o[0].copy()
    if o.ndim == 1 and o.shape[0] == len(OBS_FEATURES):
        return o.copy()
    if o.ndim == 1 and o.shape[0] % len(OBS_FEATURES) == 0:  # a flattened observation
        return o[: len(OBS_FEATURES)].copy()
    raise ValueError(f"highway observation must be (vehicles, {len(OBS_FEATURES)}) or ({len(OBS_FEATURES)},), got {o.shape}")


def crashed(traj: Trajectory) -> bool:
    """Whether the ego crashed: from the frames when recorded, else from R_env.

    With the default reward config (collision −1, high speed 0.4, right lane 0, normalised) a step
    without a crash earns ≥ 0.714 and a crash step ≤ 0.286, so a final R_env < 0.5 means a crash.
    """
    if traj.frames and "crashed" in traj.frames[-1]:
        return bool(traj.frames[-1]["crashed"])
    if "crashed" in traj.info:
        return bool(traj.info["crashed"])
    r = np.asarray(traj.env_rewards, dtype=np.float64)
    return bool(r.size and r[-1] < CRASH_REWARD_BELOW)


def highway_metrics(traj: Trajectory) -> dict[str, float]:
    """lane_changes_per_window (mean over 5-step windows), lane_changes, collision, mean_speed (m/s)."""
    s = np.asarray(traj.states, dtype=np.float64)
    flags = lane_change_flags(s[:, 2])
    per_window = float(window_counts(flags, LANE_WINDOW).mean()) if flags.size else 0.0
    speeds = [f["ego_speed"] for f in traj.frames[1:] if "ego_speed" in f] if traj.frames else []
    if speeds:
        speed = float(np.mean(speeds))
    else:
        speed = float(np.mean(s[1:, 3]) * 2 * MAX_SPEED) if s.shape[0] > 1 else 0.0
    return {"lane_changes_per_window": per_window, "lane_changes": float(flags.sum()),
            "collision": float(crashed(traj)), "mean_speed": speed}


def default_env_processes(cap: int = 4) -> int:
    """Env processes per chunk by default: twice the CPUs this process may use, at most ``cap``; 1 on one CPU.

    A vec-step waits for its slowest env process, and the main process runs its gradient steps meanwhile, so
    with one process per core a core idles whenever its env has finished first; twice as many processes fill
    those gaps (2 cores: 4 processes 1.40× one env, 2 processes 1.15× in the same run,
    bench/results/vec_env_chunk.json). Past ``cap`` the serial gradient steps dominate."""
    cpus = usable_cpus()
    return 1 if cpus <= 1 else max(1, min(int(cap), 2 * cpus))


def build_task() -> TaskSpec:
    from iters.core.simulated_users import highway_user

    return TaskSpec(
        name="highway",
        title="Highway",
        description=(
            "highway-env highway-fast-v0 on 4 lanes: drive fast without crashing. R_env does not "
            "penalise lane changes, so the agent weaves; R_true charges 0.8 when the lane changed ≥ 3 "
            "times in the last 5 steps."
        ),
        features=(
            FeatureSpec("presence", 0, 1, "continuous", "ego presence (always 1)"),
            FeatureSpec("x", -1, 1, "continuous", "ego x, normalised by ±200 m (saturates)"),
            FeatureSpec("y", -1, 1, "continuous", f"ego y, normalised by ±16 m; lane = 0.25, change > {LANE_CHANGE_THRESHOLD}"),
            FeatureSpec("vx", -1, 1, "continuous", "ego longitudinal speed, normalised by ±80 m/s"),
            FeatureSpec("vy", -1, 1, "continuous", "ego lateral speed, normalised by ±80 m/s"),
        ),
        actions=ACTION_NAMES,
        make_env=make_env,
        state_of=state_of,
        metrics=highway_metrics,
        defaults={
            "k": 10000, "n": 50, "m": 10, "l": 5, "p": 10000, "lmbda": 2.0,
            "lambdas": [0.5, 1.0, 2.0], "gamma": 0.8, "noise_std": 0.001,
            "b0_episodes": 1000, "b0_policy": "m_env", "dqn": dqn_defaults(0.8), "env_kwargs": {},
            # highway-env's step dominates a chunk (bench/vec_env_chunk.py): step it in several processes
            "n_envs": default_env_processes(),
        },
        explanation_kinds=("feature", "action", "rule"),
        has_true_reward=True,
        primary_metric="lane_changes_per_window",
        simulated_user=highway_user,
        simulated_user_description=(
            "Marks every 5-step window with ≥ 3 lane changes (|Δy| > 0.1), greedily and without "
            "overlap, with a feature explanation on y."
        ),
        env_kwargs={},
        renderer="highway",
    )
