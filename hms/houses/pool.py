"""Worker processes (:mod:`hms.core.forkserver`) that share the per-shelf work of the asset checks.

A :class:`ShelfPool` is started once for a library and profile and passed to every check that
rebuilds or reads shelves (placements, supports, rest, observations); ``pool_map`` gives exactly
what one process would, in the same order.
"""

from __future__ import annotations

from hms.core.config import Profile
from hms.objects.library import ObjectLibrary

#: chunks per process, so that processes finish together
CHUNKS_PER_WORKER = 4

_POOL_SHARED: dict = {}


def _pool_init(library: ObjectLibrary, profile: Profile) -> None:
    _POOL_SHARED.update(library=library, profile=profile)


def _pool_ready() -> None:
    """A no-op task: submitted once per process to start them all at once."""


def _pool_call(fn, chunk):
    return fn(chunk, _POOL_SHARED["library"], _POOL_SHARED["profile"])


class ShelfPool:
    """Worker processes that do the per-shelf work of the checks (``check_placements``,
    ``check_supports``, ``check_at_rest``, ``check_observations``) for one library and profile,
    started at once (they start while the caller reads the houses) and shared by every check it is
    passed to. ``map`` gives exactly what one process would, in the same order: the shelves are
    cut into contiguous chunks and the chunks' results are merged in order. With ``workers`` <= 1
    everything runs in this process."""

    def __init__(self, workers: int, library: ObjectLibrary, profile: Profile) -> None:
        self.workers, self.library, self.profile = workers, library, profile
        self._executor = None
        if workers > 1:
            from hms.core.forkserver import process_pool

            self._executor = process_pool(workers, initializer=_pool_init, initargs=(library, profile))
            for _ in range(workers):  # spawns every process now (they are started on demand)
                self._executor.submit(_pool_ready)

    def map(self, fn, items: list) -> list:
        """``fn(chunk, library, profile)`` over contiguous chunks of ``items``: the list of results, in order."""
        if self._executor is None or len(items) < 2:
            return [fn(items, self.library, self.profile)]
        n = min(len(items), self.workers * CHUNKS_PER_WORKER)
        bounds = [round(i * len(items) / n) for i in range(n + 1)]
        chunks = [items[a:b] for a, b in zip(bounds, bounds[1:])]
        return list(self._executor.map(_pool_call, [fn] * len(chunks), chunks))

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self) -> "ShelfPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def pool_map(pool: ShelfPool | None, fn, items: list, library: ObjectLibrary, profile: Profile) -> list:
    if pool is None:
        return [fn(items, library, profile)]
    if pool.library is not library or pool.profile is not profile:
        raise ValueError("a ShelfPool serves the library and profile it was made with")
    return pool.map(fn, items)


def sample_shelves(shelves: list, max_shelves: int | None) -> list:
    """``max_shelves`` evenly spread over ``shelves`` (all of them when None or fewer)."""
    if max_shelves is None or len(shelves) <= max_shelves:
        return shelves
    step = len(shelves) / max_shelves
    return [shelves[int(i * step)] for i in range(max_shelves)]


def stored_objects(library: ObjectLibrary, shelf) -> list:
    return [(o.id, library.get(o.model_id), o.scale, o.pose.position, o.pose.orientation)
            for o in shelf.objects if o.pose is not None]


def first_worst(parts: list, value: int, where: int) -> tuple[float, str | None]:
    """The largest ``value`` over the chunks' results and where it is (the first such, as one
    pass over all shelves finds it)."""
    best, at = 0.0, None
    for p in parts:
        if p[value] > best:
            best, at = p[value], p[where]
    return best, at
