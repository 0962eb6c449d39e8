"""Build the object library of a profile from its configured source."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from hms.config import ConfigError, Profile
from hms.io import read_json
from hms.objects.library import ObjectLibrary
from hms.paths import profile_dir
from hms.priors import load_categories


def library_dir(profile: Profile) -> Path:
    return profile_dir(profile.name) / "objects"


def build_library(profile: Profile, progress: Callable[[int, int], None] | None = None) -> ObjectLibrary:
    """Write the library under ``runs/<profile>/objects/``; reuse it when its inputs are unchanged."""
    root = library_dir(profile)
    digest = profile.digest("objects", "seed")
    stamp = root / "library.digest"
    if stamp.exists() and stamp.read_text() == digest and (root / ObjectLibrary.FILE).exists():
        return ObjectLibrary.load(root)
    categories = load_categories()
    if profile.objects.source == "procedural":
        from hms.objects.procedural import generate_model

        jobs = [(c, i) for c in sorted(categories) for i in range(profile.objects.variants_per_category)]
        models = []
        for k, (cat, i) in enumerate(jobs):
            models.append(generate_model(cat, i, profile.seed, root, categories[cat]))
            if progress:
                progress(k + 1, len(jobs))
        lib = ObjectLibrary(root=root, models=models)
    else:
        raise ConfigError(
            f"profile {profile.name}: objects.source {profile.objects.source!r} is not available yet "
            "(the real-mesh catalogue is built in a later stage); use 'procedural'"
        )
    lib.save()
    from hms.io import atomic_write_text

    atomic_write_text(stamp, digest)
    return lib


def load_library(profile: Profile) -> ObjectLibrary:
    root = library_dir(profile)
    if not (root / ObjectLibrary.FILE).exists():
        raise FileNotFoundError(
            f"no object library at {root}: materialise the object_library asset first "
            f"(hms run --profile {profile.name} --select object_library)"
        )
    return ObjectLibrary.load(root)
