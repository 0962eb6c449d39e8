"""The policy names, without the code behind them (the profile's validation reads them)."""

#: Table II's rows in the paper's order
CONTAINER_POLICIES = ("oracle", "random", "word_vector", "most_likely", "hms")
#: Table II's columns in the paper's order
OBJECT_POLICIES = ("oracle", "random", "nearest", "largest", "context_vector", "hms")
#: rows beyond the paper's: a non-learned semantic row, model rows, and ``most_likely`` given the
#: category a GloVe classifier reads in the description instead of the true one (the fair
#: version, :mod:`hms.learning.ceilings`; last, because Table II draws its bootstrap intervals
#: in row order and a row added in between would move the intervals of the rows after it). Model
#: rows run where the profile trained that model; any other model name of ``training.models``
#: may be listed too
EXTRA_CONTAINER_POLICIES = ("sentence_similarity", "hms_minilm", "hms_frozen_efficientnet", "most_likely_inferred")
#: the model each learned object column uses (``hms``: the row's model in a model row)
OBJECT_POLICY_MODEL = {"context_vector": "hms_context_vector", "hms": "hms"}
#: object policies that leave a shelf when their best score is below the level's threshold
THRESHOLDED_OBJECT_POLICIES = ("context_vector", "hms")
#: container policies that need no trained model
FIXED_CONTAINER_POLICIES = ("oracle", "random", "word_vector", "most_likely", "most_likely_inferred",
                            "sentence_similarity")
