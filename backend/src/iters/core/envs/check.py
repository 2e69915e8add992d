"""Whether an environment can be built with a run's env kwargs: the API asks before it stores a run, the
worker again before the run starts (an environment the API process cannot import is checked only there).

Only gymnasium and the environment's own package are imported (no torch).
"""
from __future__ import annotations

import json
import logging
from typing import Any

from iters.core.spec import TaskSpec

__all__ = ["env_kwargs_problem"]

log = logging.getLogger("iters.core")


def env_kwargs_problem(task: TaskSpec, env_kwargs: dict[str, Any]) -> str | None:
    """Why the environment cannot be built (and reset and stepped once) with ``env_kwargs``.

    An environment whose packages this process lacks (the API image has no training stack) is not
    checked here (None); the worker, which has them, checks it before the run starts.
    """
    shown = json.dumps(env_kwargs, sort_keys=True, default=str)
    env = None
    try:
        env = task.make_env(**env_kwargs)
        env.reset(seed=0)
        env.step(0)
    except ImportError:
        log.info("environment %s cannot be built in this process; its env_kwargs are checked where it can be",
                 task.name)
        return None
    except (ValueError, TypeError, ArithmeticError) as exc:
        return f"environment {task.name!r} rejects env_kwargs {shown}: {exc}"
    except Exception:  # a plug-in's own failure: log it, tell the user which values to look at
        log.exception("environment %s failed to build with env_kwargs %s", task.name, shown)
        return f"environment {task.name!r} could not be built with env_kwargs {shown}; check these values"
    finally:
        if env is not None:
            try:
                env.close()
            except Exception:  # pragma: no cover - closing is best effort
                log.debug("closing %s failed", task.name, exc_info=True)
    return None
