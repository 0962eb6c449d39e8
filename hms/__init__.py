"""Hierarchical Mechanical Search: scene-graph data generation, models, search and logging.

Plain Python with no Dagster imports; the Dagster code location in ``pipeline/`` calls into it.

The library is layered in pipeline order (``LAYERS``, lowest first): a module imports only from
its own layer and the layers below it, and no modules import each other in a circle
(``tests/test_layers.py`` parses every import, those inside functions included). Each stage is
a subpackage with one concern per module and a ``stage.py`` its Dagster asset calls.
"""

__version__ = "0.3.1"

#: the layers of :mod:`hms`, lowest first: (name, the packages and modules it holds). Placements
#: sit above vision because planting a hidden target renders the shelf; the house stages' common
#: shape (``hms.houses``) sits below every house stage so that none imports another.
LAYERS = (
    ("core", ("hms.core",)),  # files, errors, the profile schema, paths, shards, scale-out
    ("world", ("hms.world",)),  # priors, container variants, scene graph types
    ("objects", ("hms.objects",)),  # the object library and its import stage
    ("houses", ("hms.houses",)),  # the house stages' shards, workers, fidelity counts, check pool
    ("layout", ("hms.layout",)),  # houses sampled from the priors
    ("vision", ("hms.vision",)),  # rendering, observation, the detector, the renders stage
    ("physics", ("hms.physics",)),  # settling, placement, planting, the placements stage
    ("dataset", ("hms.dataset",)),  # targets, the train/test split
    ("learning", ("hms.learning",)),  # features, the model, training, Table I
    ("search", ("hms.search", "hms.episodes")),  # the search, Table II, its episode logs
    ("tables", ("hms.tables",)),  # both tables together
    ("whole runs", ("hms.profiles", "hms.contents")),  # a profile checked against every file; a run's contents
)
