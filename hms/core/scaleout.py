"""Shards on a Dask cluster: the scale-out backend of :func:`hms.core.shards.run_shards`.

When ``HMS_DASK_SCHEDULER`` (or the profile's ``scheduler``) names a ``dask.distributed``
scheduler address (``tcp://host:8786``), the sharded stages (layouts, placements, renders, the
dataset split, the search) send their shards to that cluster instead of the local process pool;
nothing else changes: each shard still writes its own files (on a filesystem the workers share),
its record and stats, so the outputs are the same bytes and a rerun reuses what is done.
SLURM or Kubernetes users start the cluster with ``dask-jobqueue`` or ``dask-kubernetes`` and
pass its scheduler address. See ``docs/SCALING.md``.

Failure modes made loud: a scheduler that does not answer (``connect_timeout``), workers that
cannot import this package or see the runs directory (checked on every worker before any shard
is sent, naming the worker), a shard that raises (its error comes back with the shard's name),
a shard that does not finish within ``HMS_DASK_SHARD_TIMEOUT`` seconds (default 7200).
"""

from __future__ import annotations

import os
from typing import Callable, Iterator

SCHEDULER_ENV = "HMS_DASK_SCHEDULER"
TIMEOUT_ENV = "HMS_DASK_SHARD_TIMEOUT"


def _worker_facts() -> dict:
    """What a worker sees: run on every worker before any shard (import errors surface here)."""
    import hms
    from hms.core.paths import runs_dir

    d = runs_dir()
    return {"hms": hms.__version__, "runs": str(d), "runs_writable": os.access(d if d.exists() else d.parent, os.W_OK)}


def run_on_cluster(address: str, fn: Callable, shards: list, connect_timeout: float = 20.0) -> Iterator[tuple[object, dict]]:
    """Yield ``(shard, fn(shard))`` as each finishes on the cluster at ``address``."""
    import hms
    from hms.core.paths import runs_dir

    try:
        from distributed import Client, as_completed
    except ImportError:
        from hms.core.errors import ConfigError

        raise ConfigError(f"{SCHEDULER_ENV}={address}: dask.distributed is not installed (pip install distributed)") from None
    from hms.core.errors import ConfigError

    try:
        client = Client(address, timeout=connect_timeout)
    except (OSError, TimeoutError) as e:
        raise ConfigError(f"{SCHEDULER_ENV}={address}: no Dask scheduler answered within {connect_timeout:.0f} s ({e})") from None
    try:
        try:
            facts = client.run(_worker_facts)
        except Exception as e:
            raise ConfigError(f"Dask workers of {address} cannot run hms tasks ({type(e).__name__}: {e}); install this "
                              "project on every worker (pip install -e .) with the same assets/") from None
        if not facts:
            raise ConfigError(f"the Dask cluster at {address} has no workers")
        want = str(runs_dir())
        for worker, f in sorted(facts.items()):
            if f["hms"] != hms.__version__:
                raise ConfigError(f"Dask worker {worker} runs hms {f['hms']}, not {hms.__version__}: install the same version")
            if f["runs"] != want or not f["runs_writable"]:
                raise ConfigError(f"Dask worker {worker} writes to {f['runs']} ({'writable' if f['runs_writable'] else 'not writable'}), "
                                  f"not {want}: give the workers the same HMS_RUNS on a shared filesystem")
        timeout = float(os.environ.get(TIMEOUT_ENV, "7200"))
        futures = {client.submit(fn, s, key=f"hms-{s.name}-{s.input_digest()}", pure=False): s for s in shards}
        try:
            for fut in as_completed(futures, timeout=timeout):
                s = futures[fut]
                try:
                    yield s, fut.result()
                except Exception as e:
                    raise RuntimeError(f"shard {s.name} failed on the Dask cluster: {type(e).__name__}: {e}") from e
        except TimeoutError:
            raise RuntimeError(f"shards did not finish within {TIMEOUT_ENV}={timeout:.0f} s on {address}") from None
        finally:
            for f in futures:
                f.cancel()
    finally:
        client.close()
