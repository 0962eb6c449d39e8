"""The Dagster code location of the HMS pipeline (``pipeline.definitions:defs``)."""
