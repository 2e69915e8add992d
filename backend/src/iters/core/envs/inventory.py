"""Inventory management (paper §4.3): two weeks, buy 0/10/20/30/40 items a day, sell to Poisson demand.

Each day: the order arrives (stock capped at ``max_stock``; every ordered item is paid, overflow is
lost), then ``min(stock, demand)`` items are sold. R_env = 2·sold − bought − unmet demand. R_true =
R_env − 10 on each day on which more than 5 orders (action > 0) fall in the last 7 days, today
included. Demand mean: the paper says 30, the reference code that produced the figures uses 10;
``demand_mean`` defaults to 10. The agent observes only its stock (start of the day).

Episode length: the paper says 14 days, but the reference env checks ``steps >= 14`` before counting
the step, so its episodes have 15 days; its figures show it (≈150 items demanded per episode at mean
10; M_env has 9.11 "frequent order" days on average, more than the 9 possible in 14 days).
``days`` therefore defaults to 15, like GridWorld's 51 steps.

Stock carry-over: the reference env's ``reset()`` keeps the stock, so an episode starts with what
the previous one left. That is what produces the published figures (ordering 10 every day ≈ 41
true reward, ordering 20 every other day ≈ 139; with a fresh empty stock they would be ≈ 26 and
≈ 119). With ``carry_stock=True`` (default) a reset after a *finished* episode keeps its final
stock; the first reset, a reset mid-episode, or ``reset(options={"stock": s})`` start from
``initial_stock`` (or ``s``), so seeded resets stay deterministic.
"""
from __future__ import annotations

import math
import numbers
from typing import Any

import gymnasium as gym
import numpy as np

from iters.core.envs.generic import dqn_defaults, flat_state
from iters.core.metrics import trailing_count
from iters.core.spec import FeatureSpec, TaskSpec, Trajectory

MAX_STOCK = 50
ORDER_SIZES = (0, 10, 20, 30, 40)
DAYS = 15  # reference: 14 + 1 (see module docstring)
DEMAND_MEAN = 10.0
MAX_DEMAND_MEAN = 10_000.0  # 200 times the largest stock: anything above is not an inventory to manage
PRICE, COST, UNMET_COST = 2.0, 1.0, 1.0
WEEK, MAX_ORDERS, ORDER_PENALTY = 7, 5, 10.0


class InventoryEnv(gym.Env):
    """obs = (stock,) float32 in [0, max_stock]; action i buys ``ORDER_SIZES[i]`` items."""

    metadata = {"render_modes": []}

    def __init__(self, demand_mean: float = DEMAND_MEAN, days: int = DAYS, max_stock: int = MAX_STOCK,
                 initial_stock: int = MAX_STOCK, carry_stock: bool = True):
        if not isinstance(demand_mean, numbers.Real) or isinstance(demand_mean, bool):
            raise TypeError(f"demand_mean must be a number, got {type(demand_mean).__name__}")
        if demand_mean < 0:
            raise ValueError(f"demand_mean must be >= 0, got {demand_mean}")
        if not math.isfinite(demand_mean) or demand_mean > MAX_DEMAND_MEAN:
            raise ValueError(f"demand_mean must be a finite number of at most {MAX_DEMAND_MEAN:g} items per day, "
                             f"got {demand_mean:g}")
        if days < 1:
            raise ValueError(f"days must be >= 1, got {days}")
        if not 0 <= initial_stock <= max_stock:
            raise ValueError(f"initial_stock must be in [0, {max_stock}], got {initial_stock}")
        self.demand_mean, self.days, self.max_stock = float(demand_mean), int(days), int(max_stock)
        self.initial_stock, self.carry_stock = int(initial_stock), bool(carry_stock)
        self.observation_space = gym.spaces.Box(0.0, float(max_stock), shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(len(ORDER_SIZES))
        self._stock = self.initial_stock
        self._day = 0
        self._orders: list[int] = []

    def _obs(self) -> np.ndarray:
        return np.array([self._stock], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        finished = self._day >= self.days
        if options and options.get("stock") is not None:
            stock = int(options["stock"])
            if not 0 <= stock <= self.max_stock:
                raise ValueError(f"options['stock'] must be in [0, {self.max_stock}], got {stock}")
            self._stock = stock
        elif not (self.carry_stock and finished):
            self._stock = self.initial_stock
        self._day, self._orders = 0, []
        frame = {"day": 0, "days": self.days, "stock": self._stock, "max_stock": self.max_stock,
                 "bought": 0, "demand": None, "sold": 0, "unmet": 0, "orders_last_week": 0}
        return self._obs(), {"frame": frame, "state": self._obs()}

    def step(self, action: Any):
        a = int(action)
        if not self.action_space.contains(a):
            raise ValueError(f"inventory action must be in 0..{len(ORDER_SIZES) - 1}, got {action!r}")
        bought = ORDER_SIZES[a]
        demand = int(self.np_random.poisson(self.demand_mean))
        stock_in = min(self._stock + bought, self.max_stock)
        sold = min(stock_in, demand)
        unmet = demand - sold
        self._stock = stock_in - sold
        self._orders.append(int(a > 0))
        self._day += 1
        r_env = PRICE * sold - COST * bought - UNMET_COST * unmet
        recent = int(sum(self._orders[-WEEK:]))
        r_true = r_env - (ORDER_PENALTY if recent > MAX_ORDERS else 0.0)
        frame = {"day": self._day, "days": self.days, "stock": self._stock, "max_stock": self.max_stock,
                 "bought": bought, "demand": demand, "sold": sold, "unmet": unmet, "orders_last_week": recent}
        truncated = self._day >= self.days
        info = {"r_true": float(r_true), "frame": frame, "state": self._obs()}
        return self._obs(), float(r_env), False, truncated, info


def inventory_metrics(traj: Trajectory) -> dict[str, float]:
    """frequent_orders (days with > 5 orders in the last 7), orders, sold, bought, unmet.

    Derived from the arrays alone: sold from the stock change, unmet from R_env = 2·sold − bought − unmet.
    """
    a = np.asarray(traj.actions, dtype=np.int64)
    s = np.asarray(traj.states, dtype=np.float64)[:, 0]
    bought = np.asarray(ORDER_SIZES, dtype=np.float64)[a]
    stock_in = np.minimum(s[:-1] + bought, MAX_STOCK)
    sold = stock_in - s[1:]
    unmet = PRICE * sold - COST * bought - np.asarray(traj.env_rewards, dtype=np.float64)
    frequent = trailing_count(a > 0, WEEK) > MAX_ORDERS
    return {"frequent_orders": float(frequent.sum()), "orders": float((a > 0).sum()),
            "sold": float(sold.sum()), "bought": float(bought.sum()), "unmet": float(np.round(unmet.sum(), 6))}


def make_env(**kwargs: Any) -> InventoryEnv:
    return InventoryEnv(**kwargs)


def build_task() -> TaskSpec:
    from iters.core.simulated_users import inventory_user, inventory_user_summary

    return TaskSpec(
        name="inventory",
        title="Inventory management",
        description=(
            "Two weeks (15 days, as in the reference) of buying stock (0–40 items a day) and selling to Poisson demand. R_env ignores "
            "delivery costs, so the agent orders almost every day; R_true charges 10 on each day with "
            "more than 5 orders in the last 7 days."
        ),
        features=(FeatureSpec("stock", 0, MAX_STOCK, "discrete", "items in stock at the start of the day"),),
        actions=tuple(f"buy_{n}" for n in ORDER_SIZES),
        make_env=make_env,
        state_of=flat_state,
        metrics=inventory_metrics,
        defaults={
            "k": 10000, "n": 30, "m": 10, "l": 7, "p": 10000, "lmbda": 0.5,
            "lambdas": [0.01, 0.1, 0.2, 0.5], "gamma": 0.8, "noise_std": 0.001,
            "b0_episodes": 2000, "b0_policy": "random", "dqn": dqn_defaults(0.8),
            # rules read every slot of a window, as the reference's rule check does: R_s then also
            # penalises weeks on their way to too many orders (bench/results/rs_rule_scope.json)
            "rule_scope": "window",
            "env_kwargs": {"demand_mean": DEMAND_MEAN},
        },
        explanation_kinds=("feature", "action", "rule"),
        has_true_reward=True,
        primary_metric="frequent_orders",
        simulated_user=inventory_user,
        simulated_user_description=(
            "Marks the first 7-day window with more than 5 orders in the best-ranked summary trajectory "
            "(as the reference implementation's user does) with the rule COUNT(action > 0) > 5."
        ),
        user_variants={"summary": inventory_user_summary},
        env_kwargs={"demand_mean": DEMAND_MEAN},
        env_kwargs_schema={"demand_mean": {"minimum": 0, "maximum": MAX_DEMAND_MEAN}},
        renderer="inventory",
    )
