# quick: the default main job, on real meshes. Minutes on a 2-core laptop.
name: quick
description: small dataset for a first end-to-end run (minutes on 2 cores)
seed: 0
workers: 0
objects:
  source: catalogue         # real meshes from assets/objects/catalogue.csv (make quick installs them)
generation:
  train_graphs: 40
  test_graphs: 20
  graphs_per_shard: 5
search:
  # episode logs (MCAP + Rerun) of these pairs (the HMS and oracle pairs are always logged)
  log_pairs: [hms x hms, oracle x oracle, most_likely x hms, word_vector x hms]
