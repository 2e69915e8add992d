"""Exact faster paths for the two hot spots of a highway-env step, installed per episode.

A ``highway-fast-v0`` step (5 simulation frames of ~20 vehicles) spends most of its time in pure Python:

* ``Road.neighbour_vehicles`` (the IDM and MOBIL models call it ~140 times per step) projects every other
  vehicle on a lane, one ``local_coordinates`` and ``on_lane`` call each;
* ``KinematicObservation.observe`` builds pandas DataFrames from ``Vehicle.to_dict`` (13 features, of
  which 5 are observed) to normalise and pad 5 rows.

:func:`install` replaces both on one episode's road and observation object with numpy versions that give
the same results bit for bit: the same float64 operations in the same order (a lane coordinate is
``dx·d₀ + dy·d₁``, as ``np.dot`` of two 2-vectors computes it), the same ties (the last of equally near
vehicles in front, the first behind). Lane projections are computed once per simulation frame and lane
(positions change only in ``Road.step``). Anything outside what they cover (lanes that are not straight,
connected-lane search, road objects, other observation features or options) goes to highway-env's own
code. ``tests/core/test_highway_fast.py`` checks every call and whole episodes against highway-env.
"""
from __future__ import annotations

from types import MethodType
from typing import Any

import numpy as np

__all__ = ["FastObserve", "NeighbourIndex", "fast_observe", "install"]

_KINEMATIC = ("presence", "x", "y", "vx", "vy")


class NeighbourIndex:
    """``road.neighbour_vehicles`` from the vehicles' lane coordinates, projected once per frame and lane."""

    def __init__(self, road: Any) -> None:
        from highway_env.road.road import Road

        self.road, self.frame, self.key = road, 0, None
        self.lanes: dict[int, tuple[Any, np.ndarray, np.ndarray]] = {}
        self.vehicles: list[Any] = []
        self.index: dict[int, int] = {}
        self.pos = np.empty((0, 2))
        self._road_step = road.step
        self._original = MethodType(Road.neighbour_vehicles, road)
        road.step = self._step
        road.neighbour_vehicles = self.neighbour_vehicles

    def __getstate__(self) -> dict[str, Any]:
        # A pickled env (a mid-chunk checkpoint of an env process) keeps the index installed, but not its
        # per-frame caches (keyed by ``id()``, which unpickling changes) nor the road's own methods: pickle
        # would look those up by name on the road, where they are this index's now.
        return {"road": self.road, "frame": self.frame}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.road, self.frame, self.key = state["road"], state["frame"], None
        self.lanes, self.vehicles, self.index, self.pos = {}, [], {}, np.empty((0, 2))
        self._road_step = MethodType(type(self.road).step, self.road)
        self._original = MethodType(type(self.road).neighbour_vehicles, self.road)

    def _step(self, dt: float) -> None:
        self.frame += 1  # positions move only here
        self._road_step(dt)

    def _projection(self, lane: Any) -> tuple[np.ndarray, np.ndarray]:
        key = (self.frame, len(self.road.vehicles))
        if key != self.key:
            self.key, self.lanes = key, {}
            self.vehicles = list(self.road.vehicles)
            self.index = {id(v): i for i, v in enumerate(self.vehicles)}
            self.pos = np.array([v.position for v in self.vehicles], dtype=np.float64).reshape(-1, 2)
        got = self.lanes.get(id(lane))
        if got is None:
            d, dl = lane.direction, lane.direction_lateral
            dx, dy = self.pos[:, 0] - lane.start[0], self.pos[:, 1] - lane.start[1]
            s = dx * d[0] + dy * d[1]
            lat = dx * dl[0] + dy * dl[1]
            length = lane.VEHICLE_LENGTH
            on = (np.abs(lat) <= lane.width / 2 + 1) & (-length <= s) & (s < lane.length + length)
            got = self.lanes[id(lane)] = (lane, s, on)  # the lane is kept so that its id stays unique
        return got[1], got[2]

    def neighbour_vehicles(self, vehicle: Any, lane_index: Any = None) -> tuple[Any, Any]:
        """The preceding and following vehicle of ``vehicle`` on ``lane_index`` (default: its own lane)."""
        from highway_env.road.lane import StraightLane

        road = self.road
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = road.network.get_lane(lane_index)
        if road.neighbour_vehicles_connected_lanes or road.objects or type(lane) is not StraightLane:
            return self._original(vehicle, lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        s_v, on = self._projection(lane)
        me = self.index.get(id(vehicle))
        if me is not None and self.vehicles[me] is vehicle:
            on = on.copy()
            on[me] = False
        front, rear = on & (s_v >= s), on & (s_v < s)
        v_front = v_rear = None
        if front.any():
            v_front = self.vehicles[int(np.flatnonzero(front & (s_v == s_v[front].min()))[-1])]
        if rear.any():
            v_rear = self.vehicles[int(np.flatnonzero(rear & (s_v == s_v[rear].max()))[0])]
        return v_front, v_rear


def _covered(obs_type: Any) -> bool:
    from highway_env.envs.common.observation import KinematicObservation

    return (type(obs_type) is KinematicObservation and tuple(obs_type.features) == _KINEMATIC
            and obs_type.order == "sorted")


def _row(v: Any, origin: Any | None) -> list[Any]:
    """``Vehicle.to_dict(origin)``'s observed features, by the same float operations."""
    vel = v.velocity
    x, y, vx, vy = v.position[0], v.position[1], vel[0], vel[1]
    if origin is not None:
        o_vel = origin.velocity
        x, y, vx, vy = x - origin.position[0], y - origin.position[1], vx - o_vel[0], vy - o_vel[1]
    return [1, x, y, vx, vy]


def fast_observe(obs_type: Any) -> np.ndarray:
    """``KinematicObservation.observe`` for the features presence, x, y, vx, vy without pandas."""
    from highway_env import utils
    from highway_env.road.lane import AbstractLane
    from highway_env.vehicle.kinematics import Vehicle

    env = obs_type.env
    if not env.road:
        return np.zeros(obs_type.space().shape)
    ego = obs_type.observer_vehicle
    rows = [_row(ego, None)]
    close = env.road.close_objects_to(ego, env.PERCEPTION_DISTANCE, count=obs_type.vehicles_count - 1,
                                      see_behind=obs_type.see_behind, sort=True,
                                      vehicles_only=not obs_type.include_obstacles)
    if close:
        origin = ego if not obs_type.absolute else None
        rows += [_row(v, origin) for v in close[-obs_type.vehicles_count + 1:]]
    obs = np.array(rows, dtype=np.float64)
    if obs_type.normalize:
        if not obs_type.features_range:
            side_lanes = env.road.network.all_side_lanes(ego.lane_index)
            obs_type.features_range = {
                "x": [-5.0 * Vehicle.MAX_SPEED, 5.0 * Vehicle.MAX_SPEED],
                "y": [-AbstractLane.DEFAULT_WIDTH * len(side_lanes), AbstractLane.DEFAULT_WIDTH * len(side_lanes)],
                "vx": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED],
                "vy": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED],
            }
        for feature, f_range in obs_type.features_range.items():
            if feature in _KINEMATIC:
                j = _KINEMATIC.index(feature)
                obs[:, j] = utils.lmap(obs[:, j], [f_range[0], f_range[1]], [-1, 1])
                if obs_type.clip:
                    obs[:, j] = np.clip(obs[:, j], -1, 1)
    if obs.shape[0] < obs_type.vehicles_count:
        obs = np.concatenate([obs, np.zeros((obs_type.vehicles_count - obs.shape[0], len(_KINEMATIC)))])
    return obs.astype(obs_type.space().dtype)


class FastObserve:
    """``fast_observe`` bound to one observation object; unlike a bound method (pickled as a lookup of
    ``observe`` by name) it pickles with the env."""

    def __init__(self, obs_type: Any) -> None:
        self.obs_type = obs_type

    def __call__(self) -> np.ndarray:
        return fast_observe(self.obs_type)


def install(env: Any) -> None:
    """Put the fast paths on ``env`` (a highway-env env, unwrapped) for its current episode: call after
    every ``reset``, which builds a new road and observation object."""
    road = getattr(env, "road", None)
    if road is not None and not isinstance(getattr(road.neighbour_vehicles, "__self__", None), NeighbourIndex):
        NeighbourIndex(road)
    obs_type = getattr(env, "observation_type", None)
    if obs_type is not None and _covered(obs_type):
        obs_type.observe = FastObserve(obs_type)
