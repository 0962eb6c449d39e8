# paper: the dataset size of Kurenkov et al. 2021 (1000 train, 500 test scene graphs).
name: paper
description: the paper's dataset size (1000 train / 500 test scene graphs)
seed: 0
workers: 0
objects:
  source: catalogue
generation:
  train_graphs: 1000
  test_graphs: 500
  graphs_per_shard: 20
training:
  schedule: paper
search:
  # episode logs (MCAP + Rerun) of the HMS and oracle pairs only (every pair: ~10 GB)
  log_pairs: [hms x hms, oracle x oracle]
