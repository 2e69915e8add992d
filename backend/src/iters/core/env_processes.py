"""Env processes started from a daemonic process (a Celery prefork pool child).

``multiprocessing`` refuses to start children from a daemonic process, because a daemon is killed
without cleaning up after itself and would orphan them. Celery's pool children are daemonic, so a worker
could not step a run's envs in processes of their own (SB3's ``SubprocVecEnv``). The env processes are
safe to start anyway: each blocks on its pipe to this process and exits at EOF when this process dies,
however it dies, and so does the forkserver they come from. ``as_process_parent`` lets this process start
them: for the ``with`` block only, ``multiprocessing`` sees a non-daemonic stand-in of the current
process (same name and authentication key; billiard, Celery's multiprocessing fork, installs its own
process object there, whose key the standard library cannot pickle).

A process forked from one that ran a forkserver inherits that server's record but is not its parent,
and the standard library then fails to check on it (``ChildProcessError``); ``as_process_parent`` drops
such an inherited record, so that this process starts a forkserver of its own.
"""
from __future__ import annotations

import multiprocessing.forkserver as mp_forkserver
import multiprocessing.process as mp_process
import os
from contextlib import contextmanager
from typing import Any, Iterable, Iterator

__all__ = ["as_process_parent", "is_daemonic", "join_or_kill"]

_stand_ins: dict[int, mp_process.BaseProcess] = {}


def is_daemonic() -> bool:
    """Whether this process is a daemon (for ``multiprocessing``: it may not start children)."""
    return bool(mp_process.current_process().daemon)


class _StandIn(mp_process.BaseProcess):
    """A plain, non-daemonic process object (what the standard library has for its main process)."""

    def __init__(self, current: mp_process.BaseProcess) -> None:  # noqa: D107 - no BaseProcess.__init__
        self._identity = tuple(getattr(current, "_identity", ()))
        self._name = current.name
        self._parent_pid = None
        self._popen = None
        self._closed = False
        self._config = {"authkey": mp_process.AuthenticationString(bytes(current.authkey)),
                        "semprefix": current._config.get("semprefix", "/mp")}

    def close(self) -> None:
        pass


def _stand_in(current: mp_process.BaseProcess) -> mp_process.BaseProcess:
    key = id(current)
    if key not in _stand_ins:  # one per process object: the same key for every chunk's env processes
        _stand_ins[key] = _StandIn(current)
    return _stand_ins[key]


def _forget_inherited_forkserver() -> None:
    server = mp_forkserver._forkserver
    pid = getattr(server, "_forkserver_pid", None)
    if pid is None:
        return
    try:
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:  # started by the process this one was forked from
        with server._lock:
            os.close(server._forkserver_alive_fd)
            server._forkserver_pid = server._forkserver_address = server._forkserver_alive_fd = None


@contextmanager
def as_process_parent() -> Iterator[None]:
    """Inside the block, this process may start child processes even if it is daemonic or was forked
    from a process that ran a forkserver."""
    _forget_inherited_forkserver()
    current = mp_process.current_process()
    if not current.daemon:
        yield
        return
    mp_process._current_process = _stand_in(current)
    try:
        yield
    finally:
        mp_process._current_process = current


def join_or_kill(procs: Iterable[Any], pipes: Iterable[Any], timeout: float) -> None:
    """Wait up to ``timeout`` seconds for each of ``procs`` to exit, kill those still running, then close
    ``pipes`` (this process's ends of their connections)."""
    for proc in procs:
        proc.join(timeout=timeout)
        if proc.is_alive():
            proc.kill()
            proc.join()
    for pipe in pipes:
        pipe.close()
