"""Search episodes as replayable timelines.

- :mod:`hms.episodes.timeline`: what one episode did, step by step, captured while the
  evaluation searches (not a separate pass): per action its kind, node, label and score, the
  scores of every node in view, the shelf as the agent sees it with its detections, the path.
- :mod:`hms.episodes.mcap_log`: a timeline as MCAP, written with Foxglove's SDK in Foxglove's
  own schemas (images, image annotations, logs) plus JSON channels with named JSON schemas.
- :mod:`hms.episodes.rerun_log`: a timeline as a Rerun recording (``.rrd``) with a blueprint.
- :mod:`hms.episodes.index`: the episode index (Parquet): one row per episode and its files.
- :mod:`hms.episodes.replay`: opening an episode in the Rerun viewer (native or web).
"""
