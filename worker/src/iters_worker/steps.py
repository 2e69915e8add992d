"""The real core steps for the pipeline: :mod:`iters.core.loop` over ``artifacts_dir/run_<id>``.

Imported only inside a task (the loop imports torch and stable-baselines3), never in the worker's
parent process before it forks.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

from iters.core.spec import TaskSpec, Trajectory
from iters.store.models import Run
from iters_worker.config import get_worker_settings


def run_params(run: Run) -> dict[str, Any]:
    """The parameters stored on the run (``runs.params``); the parameter columns for what is not there
    (a run written without them)."""
    from iters.store.runs import PARAM_COLUMNS

    stored = dict(getattr(run, "params", None) or {})
    return {**{k: getattr(run, k) for k in PARAM_COLUMNS if hasattr(run, k)}, **stored}


class LoopSteps:
    """Adapter: store Run -> ``RunConfig``; stored marks -> the loop's ``(traj, start, end, expl)``."""

    def __init__(self) -> None:
        from iters.core import loop  # torch + SB3 from here on

        self.loop = loop

    def task(self, env: str) -> TaskSpec:
        from iters.core.envs.registry import get_task

        return get_task(env)

    def make_config(self, run: Run, workdir: Path) -> Any:
        """The run's stored parameters (nothing of this worker's environment but where files go and the
        threads) as the core's ``RunConfig``."""
        s = get_worker_settings()
        return self.loop.RunConfig(**run_params(run), workdir=str(workdir), artifacts=str(Path(s.artifacts_dir)),
                                   threads=s.torch_threads)

    def init_run(self, cfg: Any, progress: Callable[[str, int, int], Any] | None = None) -> dict[str, Any]:
        return self.loop.init_run(cfg, progress)

    def baselines(self, cfg: Any, artifacts: Path, progress: Callable[[str, int, int], Any] | None = None) -> dict[str, dict]:
        """M_env (and M_true when the task has R_true) trained k·n steps, cached under artifacts:
        ``{"m_env": {env_return, true_return, <metrics>..., "curve": [per iteration]}, "m_true": ...}``."""
        from iters.core.baselines import train_baseline

        c = cfg.resolved()
        task = self.task(c.env)
        out: dict[str, dict] = {}
        kinds = [(k, sk) for k, sk in (("env", "m_env"), ("true", "m_true")) if k == "env" or task.has_true_reward]
        for j, (kind, store_kind) in enumerate(kinds):
            # both baselines as one count of training steps
            report = None if progress is None else (
                lambda d, t, j=j: progress("baselines", j * t + int(d), len(kinds) * t))
            curve = train_baseline(task, kind, c.env_kwargs, c.seed, c.k, c.n, str(artifacts), c.dqn,
                                   c.eval_episodes, progress=report)
            # the final evaluation at the top (what the UI draws as reference lines), the curve beside
            out[store_kind] = {**(curve[-1] if curve else {}), "curve": curve}
        return out

    def train_chunk(self, cfg: Any, i: int, progress_cb: Callable[..., Any]) -> dict[str, Any]:
        return self.loop.train_chunk(cfg, i, progress_cb, progress_every=get_worker_settings().progress_every)

    def summarize(self, cfg: Any, i: int, progress: Callable[[str, int, int], Any] | None = None) -> list[Trajectory]:
        return self.loop.summarize(cfg, i, progress)

    def evaluate(self, cfg: Any, i: int, progress: Callable[[str, int, int], Any] | None = None) -> dict[str, Any]:
        return self.loop.evaluate(cfg, i, progress)

    def apply_feedback(self, cfg: Any, i: int, marks: list[Any],
                       progress: Callable[[str, int, int], Any] | None = None) -> dict[str, Any]:
        return self.loop.apply_feedback(cfg, i, marks, progress)

    def shaping(self, cfg: Any, i: int, trajs: Sequence[Trajectory]) -> list[list[float]] | None:
        """λ·Σ_L R_s per step of ``trajs`` under the R_s in force after iteration i's feedback (None if
        no R_s exists yet): what R_s learned, shown on the trajectories the user reviewed."""
        return self._shaping_under(cfg, self.loop.reward_model_in_force(cfg, i + 1), trajs)

    def shaping_in_force(self, cfg: Any, i: int, trajs: Sequence[Trajectory]) -> list[list[float]] | None:
        """λ·Σ_L R_s per step of ``trajs`` under the R_s chunk i trained with (None before any feedback
        was learned): the penalty the user sees while marking iteration i."""
        return self._shaping_under(cfg, self.loop.reward_model_in_force(cfg, i), trajs)

    def _shaping_under(self, cfg: Any, rs: Any, trajs: Sequence[Trajectory]) -> list[list[float]] | None:
        # the same padding draws (seed) for every R_s, so two R_s compare on the same windows
        from iters.core.shaping import trajectory_shaping

        if rs is None:
            return None
        c = cfg.resolved()
        task = self.task(c.env)
        return [[float(v) for v in trajectory_shaping(task, c.l, rs, c.lmbda, t.states, t.actions, seed=c.seed)]
                for t in trajs]
