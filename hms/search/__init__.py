"""Hierarchical mechanical search over one test scene graph, its policies, and Table II.

Modules, one concern each:

- :mod:`hms.search.env`: the environment. What the agent knows of a house at the start (rooms,
  containers with label and volume, shelves) and what each action reveals (a shelf's
  detections; a removal's newly detectable objects, from the depth layers, without rendering).
  Counts actions as the paper does.
- :mod:`hms.search.policies`: scores for places (container policies) and for the visible objects
  of a shelf (object policies): oracle, random, word-vector, most likely, the sentence
  encoder's similarity, nearest, largest, and the trained models.
- :mod:`hms.search.procedure`: the paper's greedy multi-pass depth-first search with per-level
  skip thresholds.
- :mod:`hms.search.evaluate`: every policy pair over the test split, sharded like the
  generation stages; Table II with bootstrap intervals; the paper's figures.
"""
