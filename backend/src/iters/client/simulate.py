"""``iters simulate``: play an environment's built-in simulated user against a run, over REST only.

For every iteration the run reaches: wait until its summary awaits feedback, fetch the trajectories,
turn them back into :class:`iters.core.spec.Trajectory` (:mod:`iters.core.trajectory_record`), ask
the task's simulated user for marks, post them with their explanations, submit, and repeat until the
run is done (or stopped/failed).
Restartable: marks already posted by this client for an iteration are not posted again.
"""
from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from iters.client.rest import ItersClient
from iters.core.explanations import explanation_to_dict
from iters.core.spec import MarkSpec, Trajectory
from iters.core.trajectory_record import trajectory_from_record

log = logging.getLogger("iters.simulate")

UserFn = Callable[[Sequence[Trajectory], int], list[MarkSpec]]


@dataclass
class SimulationResult:
    run_id: int
    final_status: str
    iterations: list[int] = field(default_factory=list)
    marks_posted: dict[int, int] = field(default_factory=dict)


def simulate_run(
    client: ItersClient,
    run_id: int,
    *,
    user: UserFn | None = None,
    user_name: str = "default",
    max_iterations: int | None = None,
    timeout_s: float = 3600.0,
    poll_s: float = 0.5,
) -> SimulationResult:
    """Drive ``run_id`` to its end with ``user`` (default: the run's env's simulated user ``user_name``)."""
    run = client.run(run_id)
    env = client.env(run["env"])
    names = [f["name"] for f in env["features"]]
    l = int(run["l"])  # noqa: E741
    if user is None:
        from iters.core.envs.registry import get_task

        try:
            user = get_task(run["env"]).user(user_name)
        except ValueError as exc:
            raise SystemExit(str(exc)) from None
    result = SimulationResult(run_id=run_id, final_status=str(run.get("status")))
    done_upto = 0
    while max_iterations is None or len(result.iterations) < max_iterations:
        run, it = client.wait_for(run_id, ["awaiting_feedback"], after=done_upto,
                                  timeout_s=timeout_s, poll_s=poll_s)
        if it is None:
            break
        i = int(it["index"])
        rows = client.trajectories(run_id, i)
        trajs = [trajectory_from_record(t, names) for t in rows]
        posted = 0
        if not client.marks(run_id, i):
            for mk in user(trajs, l):
                client.add_mark(run_id, i, int(rows[mk.trajectory]["id"]), mk.start_step, mk.end_step,
                                explanation_to_dict(mk.explanation))
                posted += 1
        client.submit(run_id, i)
        log.info("run %s iteration %s: %d marks, submitted", run_id, i, posted)
        result.iterations.append(i)
        result.marks_posted[i] = posted
        done_upto = i
    result.final_status = str(client.run(run_id).get("status"))
    return result


def _cmd(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    with ItersClient(args.api, token=args.token) as client:
        res = simulate_run(client, args.run, user_name=args.user, max_iterations=args.max_iterations,
                           timeout_s=args.timeout)
    print(f"run {res.run_id}: {res.final_status}; iterations {res.iterations}; "
          f"marks {sum(res.marks_posted.values())}")
    return 0 if res.final_status in ("done", "stopped", "running", "awaiting_feedback") else 1


def register(subparsers: Any) -> None:
    """Add ``iters simulate`` to the CLI."""
    p = subparsers.add_parser("simulate", help="play the env's simulated user against a run over REST")
    p.add_argument("--api", default="http://127.0.0.1:8000", help="server URL (default %(default)s)")
    p.add_argument("--run", type=int, required=True, help="run id")
    p.add_argument("--token", default=None, help="bearer token (not needed in local mode)")
    p.add_argument("--user", default="default",
                   help="which of the env's simulated users marks (GET /envs lists them; default %(default)s)")
    p.add_argument("--max-iterations", type=int, default=None)
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds to wait per iteration")
    p.set_defaults(func=_cmd)


if __name__ == "__main__":  # pragma: no cover
    parser = argparse.ArgumentParser(prog="iters")
    register(parser.add_subparsers(dest="command", required=True))
    a = parser.parse_args(sys.argv[1:])
    sys.exit(a.func(a))
