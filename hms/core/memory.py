"""Giving freed memory back to the operating system.

Definitions:

- *freed memory*: heap that Python has released (objects collected) but that the C allocator
  keeps mapped for later use: it still counts in the process's resident memory.
- *trim*: glibc's ``malloc_trim(0)``, which returns the free pages of every heap arena to the
  kernel.

Why: a long-lived process (``hms run``'s main process, a search worker) that read something
large and let it go keeps that memory resident until it exits. On ``paper`` the scene graphs of
both splits read as Python objects and let go left ~440 MB of freed memory behind in one
process (docs/BENCHMARKS.md); the main process lives through every stage, so what one stage
leaves, the next ones carry. Trimming after such a step costs milliseconds. The same holds
inside a step: a pool's worker runs many shards (:func:`hms.core.shards.run_shards` trims after
each), and a loop whose batches free buffers of other sizes each time grows a heap it cannot
reuse (Table I's scoring: 0.5 GB more in one training process, docs/BENCHMARKS.md). Elsewhere
than on glibc (macOS, musl) it does nothing.

- *frozen*: objects :func:`gc.freeze` moved out of the cyclic collector's sight. A process made to
  run shards holds, from its start, what the fork server imported for it (torch, MLflow, pybullet,
  the library: ~450,000 objects) and never lets it go; a full collection walked them all, 0.25 s
  each here, and :func:`release_memory` collects after every shard: 18.7 s of the ci run's
  140 s of CPU (py-spy, 2026-12-21). Frozen at the worker's start (:func:`freeze_long_lived`), a
  collection walks what the worker made since: 0.015-0.02 s. Reference counting still frees a
  frozen object; only a cycle among frozen objects is never collected.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
from functools import lru_cache


@lru_cache(maxsize=1)
def _malloc_trim():
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):
        return None


def trim_heap() -> bool:
    """Give the allocator's free pages back to the kernel, without a garbage collection (for a
    loop's every batch: the pages given back are faulted in again by the next one, a cost in
    time to weigh against the memory); True where the allocator could be asked (glibc)."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


def release_memory() -> bool:
    """Collect garbage and give the allocator's free pages back to the kernel; True where the
    allocator could be asked (glibc)."""
    gc.collect()
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


def freeze_long_lived() -> None:
    """Freeze every object alive now (:func:`gc.freeze`): what a process imported before its
    work, which lives as long as it does, is no longer walked by each garbage collection (see
    *frozen* above). Called where a worker starts and before ``hms run`` executes its job."""
    gc.freeze()

