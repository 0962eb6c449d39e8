"""The infrastructure under every stage: files, errors, profiles, paths, shards, scale-out.

Imports nothing else of :mod:`hms` (``hms.LAYERS``): ``io`` (atomic writes, records),
``npz`` (byte-reproducible archives), ``errors`` and ``yaml_file`` (bad input in one line),
``config`` (the profile schema), ``names`` (the policy names a profile may use), ``paths``
(where a profile's files live: ``ProfilePaths``), ``shards`` (sharded, resumable stages and their
records), ``scaleout`` (Dask), ``home`` (nothing outside ``runs/``), ``bullet`` and ``geometry``
(pybullet and hulls as physics and vision share them).
"""
