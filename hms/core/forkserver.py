"""Worker processes forked from a clean server that has imported the heavy libraries once.

Definitions:

- *spawned* process: a fresh interpreter that imports everything it needs itself.
- *fork server*: one clean process, started by the first pool that needs it, that imports
  :data:`PRELOAD` and then forks every worker process asked for (multiprocessing's
  ``forkserver`` start method). A worker starts with those modules already imported, and with
  nothing else of the parent's: no Dagster, MLflow or pybullet state, as with a spawned process.
- *preload*: the modules the server imports before its first fork.

Why: a spawned training process spends ~8 s importing before its first step (measured on this
2-core VM, ci profile, 2026-12-21: torch 1.9 s, ``torch._dynamo`` 1.8 s at the optimizer's
construction, MLflow and its store 4.6 s, against ~1 s of training), and every stage's shard
workers pay their own imports again. A forked worker pays none of it, and the pages of the
libraries it did not change stay shared with the server and its siblings.

What a worker still needs from the parent, it is given at the pool's start (:func:`process_pool`):
the parent's environment *now* (the server was started with the environment of its first use,
and ``HMS_RUNS`` or the tests' settings may have changed since); the working directory and
``sys.path`` come with multiprocessing's own preparation data, as for spawned processes.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Callable

#: what every kind of worker imports: the generation's shards and the checks' shelf pools
GENERATION_PRELOAD = (
    "numpy",
    "pybullet",
    "hms.houses.workers",
    "hms.physics.stage",
    "hms.vision.stage",
)
#: what the training processes and the search workers import besides
LEARNING_PRELOAD = (
    "torch",
    "torch._dynamo",  # imported by the optimizer's first construction: 1.8 s
    "mlflow",
    "mlflow.store.tracking.sqlalchemy_store",  # each training process opens the store: 1.3 s of imports
    "hms.learning.train",
    "hms.learning.tracking",
    "hms.search.evaluate",
    "hms.search.policies",
)
#: what the server imports before its first fork, unless :func:`start` said otherwise; a module
#: that fails to import is skipped by multiprocessing (the worker imports it itself)
PRELOAD = GENERATION_PRELOAD + LEARNING_PRELOAD


def start(learning: bool = True) -> None:
    """Start the fork server now, in the background: it imports its preload while the caller
    goes on (``hms run`` calls this before its first stage), so the first pool finds it ready.
    With ``learning`` False (a run of the generation stages only) it leaves torch and MLflow
    out: 6 s of imports that no worker of such a run needs. Once started, the server keeps its
    preload for the life of this process."""
    from multiprocessing import forkserver

    worker_context(GENERATION_PRELOAD + (LEARNING_PRELOAD if learning else ()))
    forkserver.ensure_running()


def pid_exists(pid: int) -> bool:
    """Whether a process ``pid`` exists (one of another user's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


#: True in a process of :func:`in_worker`: its own pools fork it (see there)
_FORK_HERE = False


def worker_context(preload: tuple[str, ...] = PRELOAD):
    """The multiprocessing context of every worker pool: the fork server, importing ``preload``
    if this call is the one that starts it; in a process of :func:`in_worker`, plain fork."""
    if _FORK_HERE:
        return mp.get_context("fork")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(preload))  # read when the server starts (its first use), else ignored
    return ctx


def _start_worker(env: dict[str, str], initializer: Callable | None, initargs: tuple) -> None:
    from hms.core.memory import freeze_long_lived

    freeze_long_lived()  # the server's preload, never garbage: no collection walks it again
    os.environ.clear()
    os.environ.update(env)
    if initializer is not None:
        initializer(*initargs)


def process_pool(max_workers: int, initializer: Callable | None = None, initargs: tuple = (),
                 max_tasks_per_child: int | None = None) -> ProcessPoolExecutor:
    """A ProcessPoolExecutor whose workers come from the fork server, each with the caller's
    environment of now, then ``initializer(*initargs)``."""
    return ProcessPoolExecutor(max_workers=max_workers, mp_context=worker_context(), initializer=_start_worker,
                               initargs=(dict(os.environ), initializer, initargs),
                               max_tasks_per_child=max_tasks_per_child)


def _fork_here() -> None:
    global _FORK_HERE
    _FORK_HERE = True


def in_worker(fn: Callable, *args):
    """``fn(*args)`` in a process of its own, forked from the fork server, and its result: what
    ``fn`` reads and lets go is the operating system's again when that process exits.

    Why: a process that reads many small Python objects (a split's houses) and lets them go keeps
    most of pymalloc's arenas they filled (an arena is returned only when every object in it is
    freed, and the few long-lived objects made meanwhile pin them), and ``hms run``'s process lives
    through every stage (docs/BENCHMARKS.md). Pools that ``fn`` starts fork this process instead
    of asking the server (a child of the server has its address but not its pid, and starts a
    second server, which imports everything again): it has no threads of its own to lose."""
    with process_pool(1, initializer=_fork_here) as pool:
        return pool.submit(fn, *args).result()
