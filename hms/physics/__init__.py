"""Objects settled on shelves with pybullet: where they go (``proposal``), settling and its
tests (``world``), what carries what (``supports``), a house's shelves (``placement``), hidden
targets in test houses (``planting``), the placements stage and its checks.
"""
