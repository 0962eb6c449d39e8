"""The one Dagster entry point: ``dagster dev`` (via pyproject's [tool.dagster]) and ``hms run`` load ``defs``.

Stages, in order: objects -> layouts -> physics -> renders -> dataset -> training -> search -> tables. The profile comes from the ``hms`` resource
(default: ``$HMS_PROFILE`` or ``quick``); outputs go under ``runs/<profile>/``.
"""

from dagster import Definitions

from pipeline.assets.dataset import dataset_split, renders
from pipeline.assets.generation import object_placements, storage_layouts
from pipeline.assets.objects import object_library
from pipeline.assets.search import search_episodes, search_files_intact, table2
from pipeline.assets.tables import paper_tables
from pipeline.assets.training import table1, trained_models
from pipeline.checks import (
    FILE_CHECKS,
    TABLE_CHECKS,
    layouts_valid,
    library_complete,
    models_files_intact,
    placements_verified,
    split_rules,
    visibility_consistent,
)
from pipeline.resources import HMSProfile

ALL_ASSETS = [object_library, storage_layouts, object_placements, renders, dataset_split, trained_models, table1,
              search_episodes, table2, paper_tables]
ALL_CHECKS = [library_complete, layouts_valid, placements_verified, visibility_consistent, split_rules, *FILE_CHECKS,
              models_files_intact, search_files_intact, *TABLE_CHECKS]

defs = Definitions(assets=ALL_ASSETS, asset_checks=ALL_CHECKS, resources={"hms": HMSProfile()})
