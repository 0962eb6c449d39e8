"""The learning half of HMS: features, the message-passing model, training, Table I.

Dagster-free, like the rest of :mod:`hms`. The calls an integrator needs:

- :func:`hms.learning.text.dataset_text_vectors` (text vectors of a dataset directory, cached;
  ``.report()`` gives the out-of-vocabulary counts for the asset's metadata);
- :func:`hms.learning.train.prepare_data` + :func:`hms.learning.train.train_model` (or
  :func:`hms.learning.train.train_variant` in one call): train a variant from a profile's
  dataset directory into an MLflow store;
- :func:`hms.learning.checkpoint.load_checkpoint`;
- :func:`hms.learning.evaluate.evaluate_model` (Table I for a model) and
  :func:`hms.learning.evaluate.evaluation_samples` + :func:`hms.learning.evaluate.table1_accuracy`
  (the same pairs, any scores: the non-learned baselines);
- for the search: :func:`hms.learning.features.detect_objects` / ``object_crop`` (a shelf after
  removals), :func:`hms.learning.features.featurise_house` (``observed=``),
  :func:`hms.learning.sampler.full_graph` + :func:`hms.learning.batch.collate` (score every node).

Modules, one concern each: ``config`` (model and training configs, presets, validation),
``data`` (the dataset directory), ``text``, ``backbones``, ``features``, ``sampler``, ``batch``
(index tensors), ``model``, ``train``, ``evaluate``, ``checkpoint``, ``tracking`` (MLflow), ``baselines``,
``ceilings`` (what the inputs allow: Table I's ceiling rows, the description classifier).
"""
