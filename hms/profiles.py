"""A profile loaded for a run: its schema checked, then every file it names.

:func:`hms.core.config.read_profile` reads a profile and checks its schema (keys, types, ranges),
which is all the infrastructure below the stages may know. What a profile names lives in the
stages above it: the priors and container variants (``hms.world``), the categories, the model
configurations (``hms.learning.config``). :func:`load_profile` checks those too, so that a bad
value is refused in one line before any work starts; the command line, the Dagster resource and
the tests load profiles with it. A worker process reads the profile its parent already loaded
with :func:`hms.houses.workers.worker_profile` (schema only, cached).
"""

from __future__ import annotations

from pathlib import Path

from hms.core.config import Profile, profile_path, read_profile
from hms.core.errors import ConfigError
from hms.core.paths import assets_dir
from hms.learning.config import model_config_of
from hms.world.containers import load_container_models
from hms.world.priors import load_categories, load_priors


def load_profile(name_or_path: str | Path) -> Profile:
    """Load and validate a profile by name (``ci``, ``quick``, ``paper``) or by file path."""
    path = profile_path(name_or_path)
    profile = read_profile(path)
    # Cross-file checks (priors, containers, categories, models) so that errors surface before work.
    models = load_container_models(assets_dir() / profile.generation.containers)
    for split in ("train", "test"):
        load_priors(profile, split, container_models=models)
    unknown = sorted(set(profile.generation.stackable_categories) - set(load_categories()))
    if unknown:
        raise ConfigError(f"invalid profile {path}: generation.stackable_categories: unknown categor(y/ies) {unknown}; "
                          f"choose from the categories of assets/categories.yaml ({', '.join(sorted(load_categories()))})")
    for name, spec in profile.training.models.items():
        try:
            model_config_of(spec)
        except ConfigError as e:  # "model.backbone: unknown value ..." -> the profile's key
            raise ConfigError(f"invalid profile {path}: training.models.{name}.{str(e).removeprefix('model.')}") from None
    return profile
