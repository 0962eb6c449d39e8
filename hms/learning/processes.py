"""Training processes: each model trains in a fresh process of its own, a few at a time.

Why a process per model, not one process for the stage:

- **Memory.** A model's data (the featurised graphs, their start crops) lives and dies with its
  process, so nothing of one model's training stays behind for the next, or for the stages that
  run after training in ``hms run``'s process (the search inherited 6.2 GB on ``paper`` when the
  seven models trained in that process: docs/BENCHMARKS.md).
- **Speed without losing determinism.** Training is bit-reproducible on one torch thread
  (:mod:`hms.learning.train`); two such processes side by side use both cores of a laptop and
  stay reproducible, where two threads in one process do not.
- **Load.** A process on one thread that loses its core to another program waits for it alone;
  it holds no other thread up at a barrier (docs/BENCHMARKS.md, "Training throughput").

A task is a module-level function ``fn(task, emit)``; ``emit(event)`` sends a picklable event
(progress) back to the parent, which hands it to ``on_event`` in its own thread (the Dagster
log and the terminal's bars are the parent's). Processes come from the fork server
(:mod:`hms.core.forkserver`): torch and MLflow already imported, no inherited Dagster or MLflow
state. A child whose parent is gone (killed with kill -9) exits instead of training on unseen: it
looks for its parent twice a second.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import threading
import time
from concurrent.futures import FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Hashable, TypeVar

Task = TypeVar("Task", bound=Hashable)

#: the parent's queue of events, set in each child by the pool's initializer
_EVENTS: "mp.Queue | None" = None


def _watch_parent(parent: int) -> None:
    """Exit when the parent is gone: the process that started the pool no longer exists, or the
    fork server that forked us is gone (it exits with the parent: we are handed to init)."""
    from hms.core.forkserver import pid_exists

    server = os.getppid()
    while True:
        if os.getppid() != server or not pid_exists(parent):
            os._exit(1)
        time.sleep(0.5)


def _child_init(events: "mp.Queue", parent: int) -> None:
    global _EVENTS
    _EVENTS = events
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _emit(event) -> None:
    if _EVENTS is not None:
        _EVENTS.put(event)


def _run_task(fn: Callable, task):
    return fn(task, _emit)


def run_in_processes(tasks: list[Task], fn: Callable[[Task, Callable], object], processes: int,
                     on_event: Callable[[object], None] | None = None, what: str = "task") -> dict[Task, object]:
    """``{task: fn(task, emit)}``, each task in a fresh process, ``processes`` at a time,
    started in the order given. A task that raises stops the others from starting and its error
    is raised here (a running sibling finishes first: its files stay valid); a process that dies
    (killed, out of memory) raises a RuntimeError naming the ``what`` in flight."""
    if not tasks:
        return {}
    from hms.core.forkserver import process_pool, worker_context

    events = worker_context().Queue()
    results: dict[Task, object] = {}

    def drain(block: float) -> None:
        try:
            event = events.get(timeout=block) if block else events.get_nowait()
            while True:
                if on_event is not None:
                    on_event(event)
                event = events.get_nowait()
        except queue.Empty:
            pass

    with process_pool(max(1, min(processes, len(tasks))), initializer=_child_init, initargs=(events, os.getpid()),
                      max_tasks_per_child=1) as pool:
        futures = {pool.submit(_run_task, fn, t): t for t in tasks}
        pending = set(futures)
        try:
            while pending:
                drain(0.2)
                done, pending = wait(pending, timeout=0, return_when=FIRST_COMPLETED)
                for fut in done:
                    task = futures[fut]
                    try:
                        results[task] = fut.result()
                    except BrokenProcessPool:
                        flight = [str(futures[f]) for f in futures if not f.done() or f is fut]
                        raise RuntimeError(f"a {what} process died (killed, or out of memory?) while running "
                                           f"{', '.join(flight) or str(task)}") from None
        except BaseException:
            for f in pending:
                f.cancel()
            raise
        finally:
            drain(0)
    events.close()
    events.join_thread()
    return results
