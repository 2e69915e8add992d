"""Feedback turnaround a person sees, through the public REST API of a running app.

Starts the app as ``make run`` does (``scripts/run_local.py``: SQLite, the embedded broker, one API
process and one worker, on a throw-away directory), creates one run per environment with the
environment's defaults (B⁽⁰⁾ as the product builds it; only ``k`` and ``n`` may be lowered, and the
table says so), and plays the environment's built-in simulated user over REST: for every iteration it
waits for ``awaiting_feedback``, fetches the trajectories, posts the user's marks, submits, and times

* **submit → training**: from ``POST …/submit`` until iteration i+1 reports training steps
  (``steps_done > 0``), polled every 50 ms;
* **whole iteration**: from that submit until iteration i+1 awaits feedback (feedback + chunk +
  summary + evaluation + store), and each phase's share, from the iteration's recorded timings.

Each whole iteration has a chunk of a plain ``DQN.learn(k)`` of the same environment beside it (same DQN
settings, no shaping, no ITERS; one model continued chunk after chunk, in a process of its own). With
``--plain concurrent`` (the default) the plain chunk starts when the worker's chunk reports its first
steps and runs on the other core at the same time, so both see the same speed of the shared host, which
drifts by up to 2.5× within an hour; the worker's chunk then has a busy second core beside it where a
user's would have an idle one (GridWorld and Inventory step one env, so the chunk uses one core). With
``--plain before`` the plain chunk runs while the iteration awaits feedback (the worker idle) and a
second process polls the API as the bench does while the worker trains (:class:`Poller`).

    python bench/turnaround.py                                  # GridWorld + Inventory at their defaults
    python bench/turnaround.py --envs highway --k 1000 --n 4    # Highway, k and n lowered (labelled)
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import bench_args, bench_command, machine_info, write_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NAME = "turnaround"
POLL_S = 0.05
PHASES = (("feedback", "feedback_s"), ("train", "train_s"), ("unroll", "unroll_s"), ("evaluate", "evaluate_s"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class App:
    """``scripts/run_local.py`` on a temporary directory; stopped (SIGTERM to its group) on exit."""

    def __init__(self, port: int, log_path: Path) -> None:
        self.port, self.log = port, open(log_path, "w")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "run_local.py"), "--temp",
                                      "--port", str(port)], cwd=ROOT, env=env, stdout=self.log,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        self.url = f"http://127.0.0.1:{port}"

    def wait_ready(self, timeout_s: float = 180) -> None:
        import httpx

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the app exited with {self.proc.returncode}; see {self.log.name}")
            try:
                if httpx.get(f"{self.url}/api/v1/healthz", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.3)
        raise TimeoutError(f"the app did not answer /healthz within {timeout_s:.0f} s")

    def __enter__(self) -> "App":
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(timeout=30)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.log.close()


def wait_iteration(client: Any, run_id: int, i: int, until: str, timeout_s: float) -> dict[str, Any]:
    """Poll iteration i until ``until`` holds ("steps" = it reports training steps, or a status)."""
    deadline = time.monotonic() + timeout_s
    while True:
        its = {int(it["index"]): it for it in client.iterations(run_id)}
        it = its.get(i)
        if it is not None and ((until == "steps" and int(it.get("steps_done") or 0) > 0)
                               or it.get("status") == until
                               or (until == "steps" and it.get("status") not in ("training", None))):
            return it
        run = client.run(run_id)
        if run["status"] in ("failed", "stopped", "done"):
            raise RuntimeError(f"run {run_id} is {run['status']} while waiting for iteration {i} ({until}): "
                               f"{run.get('error')}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"run {run_id} iteration {i}: not {until} after {timeout_s:.0f} s")
        time.sleep(POLL_S)


def drive(client: Any, url: str, env: str, params: dict[str, Any], timeout_s: float,
          plain_mode: str = "concurrent") -> dict[str, Any]:
    """One run played by the env's simulated user over REST; per-submit timings, each with a plain chunk
    timed beside the worker's (``plain_mode`` ``concurrent``) or just before the submit (``before``)."""
    from iters.core.trajectory_record import trajectory_from_record
    from iters.core.envs.registry import get_task
    from iters.core.explanations import explanation_to_dict

    run = client.create_run(env, **params)
    run_id, n, l = int(run["id"]), int(run["n"]), int(run["l"])
    names = [f["name"] for f in client.env(env)["features"]]
    user = get_task(env).user("default")
    rows = []
    plain = PlainProcess(env, int(run["k"]))
    t_start = time.monotonic()
    it = wait_iteration(client, run_id, 1, "awaiting_feedback", timeout_s)
    first_review_s = time.monotonic() - t_start
    for i in range(1, n + 1):
        trajs_json = client.trajectories(run_id, i)
        trajs = [trajectory_from_record(t, names) for t in trajs_json]
        marks = user(trajs, l)
        for mk in marks:
            client.add_mark(run_id, i, int(trajs_json[mk.trajectory]["id"]), mk.start_step, mk.end_step,
                            explanation_to_dict(mk.explanation))
        if i == n:
            client.submit(run_id, i)
            break
        if plain_mode == "before":
            with Poller(url, run_id):  # the worker is idle while the iteration awaits feedback
                plain.start()
                plain_s, plain_cpu_s, plain_ru = plain.result()
        t0 = time.monotonic()
        client.submit(run_id, i)
        nxt = wait_iteration(client, run_id, i + 1, "steps", timeout_s)
        t_training = time.monotonic() - t0
        if plain_mode == "concurrent":
            plain.start()
        nxt = wait_iteration(client, run_id, i + 1, "awaiting_feedback", timeout_s)
        t_iteration = time.monotonic() - t0
        if plain_mode == "concurrent":
            plain_s, plain_cpu_s, plain_ru = plain.result()
        done = client.iteration(run_id, i)
        fb_t = (done.get("timings") or {}).get("feedback", {})
        tr_t = (nxt.get("timings") or {}).get("train", {})
        fb_m = (done.get("metrics") or {}).get("feedback", {})
        rows.append({"iteration": i, "marks": len(marks), "submit_to_training_s": t_training,
                     "iteration_s": t_iteration, "plain_chunk_s": plain_s, "ratio": t_iteration / plain_s,
                     "plain_cpu_s": plain_cpu_s, "cpu_ratio": iteration_cpu(fb_t, tr_t) / plain_cpu_s,
                     "chunk_cpu_s": {"worker": tr_t.get("train_cpu_s"), "plain": plain_cpu_s},
                     **{f"chunk_{k}": {"worker": tr_t.get(f"train_{k}"), "plain": v} for k, v in plain_ru.items()},
                     "feedback_s": fb_t.get("feedback_s"),
                     "fit_s": fb_m.get("fit_seconds"), "fit_epochs": fb_m.get("epochs"),
                     "fit_threads": fb_m.get("fit_threads"), "buffer": fb_m.get("buffer_size"),
                     "train_s": tr_t.get("train_s"), "unroll_s": tr_t.get("unroll_s"),
                     "evaluate_s": tr_t.get("evaluate_s"),
                     "rs_marked": fb_m.get("rs_marked_mean"), "rs_unmarked": fb_m.get("rs_unmarked_mean")})
        print(env, rows[-1], flush=True)
    plain.close()
    return {"run_id": run_id, "params": {k: run[k] for k in ("k", "n", "m", "l", "p", "lmbda")},
            "first_review_s": first_review_s, "rows": rows}


def _plain_server(env: str, k: int, conn: Any) -> None:
    """:class:`PlainProcess`'s process: one plain chunk per request, its timings sent back."""
    chunks = PlainChunks(env, k)
    conn.send("ready")
    while conn.recv() == "chunk":
        conn.send(chunks.next())


class PlainProcess:
    """:class:`PlainChunks` in a process of its own: ``start()`` begins a chunk, ``result()`` waits for its
    timings, so the bench can time a plain chunk while it polls the app."""

    def __init__(self, env: str, k: int) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_plain_server, args=(env, k, child), daemon=True)
        self.proc.start()
        if self.conn.recv() != "ready":
            raise RuntimeError("the plain-chunk process did not start")

    def start(self) -> None:
        self.conn.send("chunk")

    def result(self) -> tuple[float, float, dict[str, float]]:
        return self.conn.recv()

    def close(self) -> None:
        try:
            self.conn.send("stop")
        except OSError:
            pass
        self.proc.join(timeout=30)
        if self.proc.is_alive():
            self.proc.kill()


class PlainChunks:
    """A plain SB3 DQN on the env (its DQN settings, SB3's replay buffer, no shaping) trained chunk after
    chunk with the same per-chunk ε schedule; ``next()`` trains one chunk of k and returns its seconds."""

    def __init__(self, env: str, k: int) -> None:
        from iters.core import training
        from iters.core.envs.registry import get_task
        from stable_baselines3.common.monitor import Monitor

        task = get_task(env)
        self.training, self.k, self.i = training, k, 0
        self.model = training.build_model(task, Monitor(task.make_env(**(task.env_kwargs or {}))), seed=0,
                                          relabelling=False)

    def next(self) -> tuple[float, float, dict[str, float]]:
        """Seconds of one chunk of k: wall clock, this process's CPU time, and what
        :func:`~iters.core.process_stats.process_stats` records (as the worker records it for its chunk)."""
        from iters.core.process_stats import process_stats

        self.i += 1
        with process_stats() as ru:
            t0, c0 = time.perf_counter(), time.process_time()
            self.training.train_chunk(self.model, self.k, self.i)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        return wall, cpu, ru


def iteration_cpu(feedback: dict[str, Any], train: dict[str, Any]) -> float:
    """The worker's CPU seconds of one whole iteration, from its recorded timings: the feedback phase and
    the chunk as CPU time, the summary and evaluation (single-threaded, short) as wall clock."""
    return sum(float(t.get(key) or 0.0) for t, key in ((feedback, "feedback_cpu_s"), (train, "train_cpu_s"),
                                                         (train, "unroll_s"), (train, "evaluate_s")))


_POLL_LOOP = """
import sys, time
from iters.client.rest import ItersClient
url, run_id, poll_s = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
with ItersClient(url) as client:
    while True:
        client.iterations(run_id)
        client.run(run_id)
        time.sleep(poll_s)
"""


class Poller:
    """While it is open, another process polls the run's iterations and the run every ``POLL_S``, as
    ``wait_iteration`` does while the worker trains: the plain chunk then runs under the same load on the
    app (the API answering, the other core busy as much) as the worker's chunk it is compared with."""

    def __init__(self, url: str, run_id: int) -> None:
        self.args = [sys.executable, "-c", _POLL_LOOP, url, str(run_id), str(POLL_S)]
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> "Poller":
        self.proc = subprocess.Popen(self.args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        return self

    def __exit__(self, *exc: object) -> None:
        assert self.proc is not None
        if self.proc.poll() is not None:  # it must have polled the whole time
            raise RuntimeError(f"the poller stopped: {self.proc.stderr.read().decode()[-2000:] if self.proc.stderr else ''}")
        self.proc.terminate()
        self.proc.wait(timeout=10)


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def stop_on_sigterm() -> None:
    """Let SIGTERM end the bench through its ``finally`` and ``__exit__`` blocks, so that the app it started
    (in a session of its own, which the signal does not reach) stops with it."""
    signal.signal(signal.SIGTERM, lambda signum, _frame: sys.exit(128 + signum))


def main() -> None:
    stop_on_sigterm()

    def extra(ap: Any) -> None:
        ap.add_argument("--envs", nargs="+", default=["gridworld", "inventory"])
        ap.add_argument("--k", type=int, default=None, help="steps per iteration (default: the env's)")
        ap.add_argument("--n", type=int, default=None, help="iterations (default by budget)")
        ap.add_argument("--timeout", type=float, default=3600.0)
        ap.add_argument("--plain", choices=("concurrent", "before"), default="concurrent",
                        help="when the plain chunk runs: beside the worker's chunk, or before the submit")
    a = bench_args(__doc__.splitlines()[0], extra=extra)
    n_default = {"smoke": 2, "reduced": 6, "full": 12}[a.budget]
    start_machine = machine_info()
    t_all = time.perf_counter()
    from iters.client.rest import ItersClient
    from iters.core.envs.registry import get_task

    results: dict[str, Any] = {}
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp, App(port, Path(tmp) / "app.log") as app:
        app.wait_ready()
        with ItersClient(app.url) as client:
            for env in a.envs:
                params = {"n": a.n or n_default}
                if a.k:
                    params["k"] = a.k
                results[env] = drive(client, app.url, env, params, a.timeout, a.plain)

    tables, targets = [], []
    for env, res in results.items():
        rows, d = res["rows"], get_task(env).defaults
        differs = [f"{key} = {res['params'][key]:,} (default {d[key]:,})" for key in ("k", "n")
                   if res["params"][key] != d[key]]
        label = "env defaults" + (f" except {', '.join(differs)}" if differs else "")
        marked = [r for r in rows if r["marks"]]
        tt = [r["submit_to_training_s"] for r in rows]
        tt_marked = [r["submit_to_training_s"] for r in marked]
        ratio = [r["ratio"] for r in marked] or [r["ratio"] for r in rows]
        ratio_all = [r["ratio"] for r in rows]
        cpu_ratio = [r["cpu_ratio"] for r in (marked or rows)]
        tables.append({
            "title": f"{env}: {label}; first review {res['first_review_s']:.0f} s after POST /runs",
            "columns": ["iteration", "marks", "submit → training s", "whole iteration s", "plain chunk s",
                        "whole / plain", "CPU whole / plain",
                        "feedback s", "R_s fit s", "fit epochs", "fit threads", "|B|", "train s", "unroll s",
                        "evaluate s", "R_s(marked)", "R_s(unmarked)"],
            "rows": [[r["iteration"], r["marks"], r["submit_to_training_s"], r["iteration_s"],
                      r["plain_chunk_s"], r["ratio"], r.get("cpu_ratio"), r["feedback_s"], r["fit_s"], r["fit_epochs"], r["fit_threads"],
                      r["buffer"], r["train_s"], r["unroll_s"], r["evaluate_s"], r["rs_marked"],
                      r["rs_unmarked"]] for r in rows]})
        total = {ph: sum(float(r.get(key) or 0) for r in rows) for ph, key in PHASES}
        whole = sum(r["iteration_s"] for r in rows) or 1.0
        share = ", ".join(f"{ph} {100 * v / whole:.1f} %" for ph, v in total.items())
        share += f", other (queue, store, polling) {100 * (1 - sum(total.values()) / whole):.1f} %"
        sample = tt_marked or tt
        targets.append({"item": f"{env}: submit → training, p50 / p95 over {len(sample)} submits "
                                f"{'with marks' if tt_marked else '(none had marks)'} ({label})",
                        "target": "p50 ≤ 5 s, p95 ≤ 10 s", "measured": f"{pct(sample, 50):.2f} / {pct(sample, 95):.2f}",
                        "met": bool(sample) and pct(sample, 50) <= 5 and pct(sample, 95) <= 10,
                        "note": f"all {len(tt)} submits: {pct(tt, 50):.2f} / {pct(tt, 95):.2f} s; phase shares: {share}"})
        targets.append({"item": f"{env}: whole iteration with marks / plain DQN.learn(k) ({label})",
                        "target": "≤ 1.15", "measured": round(pct(ratio, 50), 3),
                        "met": bool(ratio) and pct(ratio, 50) <= 1.15,
                        "note": f"median over {len(ratio)} iterations (range {min(ratio):.3f}–{max(ratio):.3f}); "
                                f"all {len(ratio_all)} iterations {pct(ratio_all, 50):.3f}; in CPU time "
                                f"(the worker's recorded CPU seconds / the plain chunk's) {pct(cpu_ratio, 50):.3f} "
                                f"(range {min(cpu_ratio):.3f}–{max(cpu_ratio):.3f})"})
    write_result(NAME, {
        "title": "Feedback turnaround through the REST API of a running app (make run's configuration)",
        "budget": a.budget, "seconds": time.perf_counter() - t_all, "machine": start_machine,
        "command": bench_command("bench/turnaround.py"),
        "config": {"envs": a.envs, "k": a.k, "n": a.n or n_default, "app": "scripts/run_local.py --temp "
                   "(SQLite, embedded broker, 1 API process, 1 worker)", "poll_s": POLL_S, "plain": a.plain},
        "envs": results, "tables": tables, "targets": targets,
        "notes": ["Marks come from each environment's default simulated user, posted over REST; an iteration "
                  "without marks skips the R_s refit.",
                  ("Each plain chunk is SB3 DQN.learn(k) with the env's DQN settings, in a process of its own, started "
                   "when the worker's chunk reported its first steps and run beside it on the other core (both arms "
                   "see the same host speed; the worker's chunk has a busy second core beside it)."
                   if a.plain == "concurrent" else
                   "Each plain chunk is SB3 DQN.learn(k) with the env's DQN settings, in a process of its own, while "
                   "the iteration before it awaited feedback (the worker idle), while another process polled the API "
                   "every 50 ms as the bench does while the worker trains."),
                  "CPU whole / plain: the worker's CPU seconds of the iteration (feedback and chunk CPU time, summary "
                  "and evaluation wall clock) over the plain chunk's CPU seconds."],
    }, a.out)


if __name__ == "__main__":
    main()
