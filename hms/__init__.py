"""Hierarchical Mechanical Search: scene-graph data generation, models, search and logging.

Plain Python with no Dagster imports; the Dagster code location in ``pipeline/`` calls into it.
"""

__version__ = "0.3.1"
