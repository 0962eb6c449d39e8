# study: one setting of the reproduction study (issue 19) in well under an hour on 2 cores.
# Sizes (docs/RESULTS.md, "The study profile"): 400 training graphs and 200 test graphs. On paper
# (500 test graphs) Table I's 95% intervals are about +-1.8 points (containers) and +-2.6 (objects);
# bootstrap widths grow as 1/sqrt(graphs), so 200 test graphs should give about +-2.8 and +-4.0
# (computed, not measured: RESULTS gives the measured widths): enough to tell the 5-20 point
# effects the paper claims from none. Each learned row trains three seeds side
# by side on the same data (hms, hms_seed1, hms_seed2; the same for the no-image ablation).
name: study
description: one setting of the reproduction study (400 train / 200 test graphs, 3 training seeds)
seed: 0
workers: 0
objects:
  source: catalogue
generation:
  train_graphs: 400
  test_graphs: 200
  graphs_per_shard: 20
training:
  schedule: quick
  models:
    hms: {variant: hms}
    hms_seed1: {variant: hms, seed: 1}
    hms_seed2: {variant: hms, seed: 2}
    hms_no_object_image: {variant: no_object_image}
    hms_no_object_image_seed1: {variant: no_object_image, seed: 1}
    hms_no_object_image_seed2: {variant: no_object_image, seed: 2}
search:
  container_policies: [oracle, most_likely, most_likely_inferred, hms, hms_seed1, hms_seed2]
  object_policies: [oracle, largest, hms]
  log_pairs: [hms x hms, oracle x oracle]
