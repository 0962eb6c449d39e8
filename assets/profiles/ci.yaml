# ci: tiny and fast, procedural objects only (no mesh packages needed). Used by the test suite.
name: ci
description: tiny dataset from procedural objects, for tests and CI (seconds)
seed: 0
workers: 2
objects:
  source: procedural
  variants_per_category: 6
generation:
  train_graphs: 4
  test_graphs: 2
  graphs_per_shard: 2
training:
  schedule: ci
