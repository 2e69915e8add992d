"""The envs an unroll steps side by side: in this process, or spread over env processes.

``unroll`` (summary.py) keeps n env *slots* and, per round, steps every active slot once with the actions
of one batched policy call, then resets the slots whose episode ended. ``LocalSlots`` holds the slots in
this process (one core); ``ProcessSlots`` spreads them over P processes (slot i in process i mod P), so a
round costs the slowest process's share instead of all n env steps, and the policy stays in this process.
Each slot is the same env in either (built by the same factory, reset with the same seeds, stepped with
the same actions in the same order), so an unroll gives the same trajectories with any P
(tests/core/test_unroll_envs.py). What comes back of ``info`` is what a Trajectory records
(``INFO_KEYS``).

The processes start like a chunk's env processes (training.py: forkserver with the env's package
preloaded, ``as_process_parent`` inside a Celery pool child), about a third of a second each.
"""
from __future__ import annotations

import multiprocessing
from multiprocessing.connection import Connection
from typing import Any, Callable, Protocol, Sequence

from iters.core.env_processes import as_process_parent, join_or_kill

__all__ = ["INFO_KEYS", "EnvSlots", "LocalSlots", "ProcessSlots", "make_slots"]

#: the info keys an unrolled Trajectory records (summary.py)
INFO_KEYS = ("r_env", "r_true", "frame")

Reset = tuple[Any, dict[str, Any]]
Step = tuple[Any, float, bool, bool, dict[str, Any]]


def _kept(info: dict[str, Any]) -> dict[str, Any]:
    return {k: info[k] for k in INFO_KEYS if k in info}


class EnvSlots(Protocol):
    """n envs addressed by slot index; the answers come back in the order asked."""

    def reset_many(self, requests: Sequence[tuple[int, int]]) -> list[Reset]:
        """Reset slot i with seed s for each (i, s)."""

    def step_many(self, requests: Sequence[tuple[int, int]]) -> list[Step]:
        """Step slot i with action a for each (i, a)."""

    def close(self) -> None:
        """Close every env (and stop the processes)."""


class LocalSlots:
    """The slots in this process, stepped one after the other."""

    def __init__(self, factories: Sequence[Callable[[], Any]]) -> None:
        self.envs = [f() for f in factories]

    def reset_many(self, requests: Sequence[tuple[int, int]]) -> list[Reset]:
        out = []
        for i, seed in requests:
            obs, info = self.envs[i].reset(seed=seed)
            out.append((obs, _kept(info)))
        return out

    def step_many(self, requests: Sequence[tuple[int, int]]) -> list[Step]:
        out = []
        for i, action in requests:
            obs, r, term, trunc, info = self.envs[i].step(action)
            out.append((obs, float(r), bool(term), bool(trunc), _kept(info)))
        return out

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _serve(conn: Connection, factories: dict[int, Callable[[], Any]]) -> None:
    """An env process: build its slots, then answer ("reset" | "step", [(slot, value), ...]) until "close"."""
    slots = LocalSlots(list(factories.values()))
    index = {slot: j for j, slot in enumerate(factories)}
    try:
        while True:
            cmd, requests = conn.recv()
            if cmd == "close":
                break
            local = [(index[i], v) for i, v in requests]
            conn.send(slots.reset_many(local) if cmd == "reset" else slots.step_many(local))
    except (EOFError, KeyboardInterrupt):  # the parent died, or Ctrl-C reached the process group
        pass
    finally:
        slots.close()
        conn.close()


class ProcessSlots:
    """The slots spread over ``processes`` env processes (slot i in process i mod P)."""

    def __init__(self, factories: Sequence[Callable[[], Any]], processes: int, start_method: str) -> None:
        self.n = max(1, min(int(processes), len(factories)))
        ctx = multiprocessing.get_context(start_method)
        self.conns: list[Connection] = []
        self.procs: list[Any] = []
        with as_process_parent():  # a Celery pool child is daemonic (env_processes.py)
            for p in range(self.n):
                ours, theirs = ctx.Pipe()
                owned = {i: f for i, f in enumerate(factories) if i % self.n == p}
                proc = ctx.Process(target=_serve, args=(theirs, owned), daemon=True, name=f"unroll-env-{p}")
                proc.start()
                theirs.close()
                self.conns.append(ours)
                self.procs.append(proc)

    def _ask(self, cmd: str, requests: Sequence[tuple[int, Any]]) -> list[Any]:
        by_proc: list[list[tuple[int, Any]]] = [[] for _ in range(self.n)]
        for i, v in requests:
            by_proc[i % self.n].append((i, v))
        for conn, mine in zip(self.conns, by_proc):
            if mine:
                conn.send((cmd, mine))
        answers = [iter(conn.recv()) if mine else iter(()) for conn, mine in zip(self.conns, by_proc)]
        return [next(answers[i % self.n]) for i, _ in requests]

    def reset_many(self, requests: Sequence[tuple[int, int]]) -> list[Reset]:
        return self._ask("reset", requests)

    def step_many(self, requests: Sequence[tuple[int, int]]) -> list[Step]:
        return self._ask("step", requests)

    def close(self) -> None:
        for conn in self.conns:
            try:
                conn.send(("close", []))
            except (BrokenPipeError, EOFError, OSError):
                pass
        join_or_kill(self.procs, self.conns, timeout=10)


def make_slots(factories: Sequence[Callable[[], Any]], processes: int = 1,
               prepare: Callable[[], None] | None = None, start_method: str = "forkserver") -> EnvSlots:
    """``LocalSlots`` for one process (or one slot), else ``ProcessSlots``; ``prepare`` runs first when
    processes start (training.py's forkserver preload)."""
    if int(processes) <= 1 or len(factories) <= 1:
        return LocalSlots(factories)
    if prepare is not None:
        prepare()
    return ProcessSlots(factories, processes, start_method)
