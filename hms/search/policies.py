"""Scores that steer the search: container policies (rooms, containers, shelves) and object
policies (which visible object to remove next). Every score lies in [0, 1] but the raw cosines.

Container policies (Table II's rows):

- ``oracle``: 1.0 on the target's room, container and shelf, 0.0 elsewhere.
- ``random``: one uniform draw per node and episode.
- ``word_vector``: the cosine of the node's label vector (GloVe) and the target description's,
  as the authors' ``WordVecModel`` (shelves are all "shelf").
- ``most_likely``: the training priors' P(room | category) and P(container label | category)
  (:func:`hms.learning.baselines.most_likely_tables`); every shelf 1.0. The target's true
  category, as the authors' code hands it.
- ``most_likely_inferred``: the same tables for the category a GloVe nearest-centroid
  classifier of the training targets' descriptions reads in the target's description
  (:class:`hms.learning.ceilings.DescriptionClassifier`): what the agent could know.
- ``hms`` or any trained model's name: the model's sigmoid scores on the graph observed so far
  (rooms, containers, shelves and the detections of the shelves looked at).
- beyond the paper, ``sentence_similarity``: the cosine of the all-MiniLM-L6-v2 vectors of the
  node's label and the target description (semantic affinity without learning).

Object policies (Table II's columns):

- ``oracle``: 1.0 for the next object of the target's stored minimal removal sequence
  (:meth:`hms.vision.observe.ShelfView.minimal_removals`), 0.0 for every other object: on the target's
  shelf it removes exactly that sequence; on another shelf its scores tell nothing (as the
  authors' oracle, which knows only what occludes the target).
- ``random``: a fresh uniform draw per visible object and step.
- ``nearest`` / ``largest``: -y of the object's position (closer to the camera) / its visible
  box's area, min-max normalised over the shelf's visible objects (as Table I's baselines).
- ``context_vector``: the ``hms_context_vector`` model's object scores.
- ``hms``: the HMS model's object scores (in a row of another trained model: that model's).

The object-level skip threshold applies to the learned object policies only, as in the authors'
evaluation: ``random``, ``nearest`` and ``largest`` remove visible objects until the target is
found or none is left (``oracle`` too, on a shelf without the target): the columns differ by how
they dig where the target is, and the learned ones also by when they give a shelf up.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import torch

from hms.core.names import OBJECT_POLICIES, OBJECT_POLICY_MODEL, THRESHOLDED_OBJECT_POLICIES
from hms.learning.baselines import most_likely_tables, text_cosine
from hms.learning.batch import GraphBatch, collate, cosine
from hms.learning.ceilings import DescriptionClassifier
from hms.learning.features import CONTAINER, ROOM, ObjectDetection, featurise_house
from hms.learning.model import HMSModel, PlaceContext
from hms.learning.sampler import full_graph
from hms.learning.text import TextVectors
from hms.search.env import SearchEnv
from hms.world.priors import Priors


@dataclass
class Resources:
    """What the policies read, loaded once per worker: text vectors per encoder, the training
    priors' most-likely tables, and the trained models by name."""

    text: dict[str, TextVectors]
    priors: Priors
    models: dict[str, HMSModel] = field(default_factory=dict)
    #: per text encoder, description -> category, fitted on the training targets' descriptions
    #: (``most_likely_inferred`` reads GloVe's; a model with ``target_text: inferred_category`` its own)
    classifiers: dict[str, DescriptionClassifier] = field(default_factory=dict)
    _tables: tuple | None = None

    def most_likely(self):
        if self._tables is None:
            self._tables = most_likely_tables(self.priors)
        return self._tables


@dataclass
class _HouseScores:
    """What a model computes once per house (:meth:`ModelScores._context`)."""

    batch: GraphBatch  # the house's places, no object
    context: PlaceContext  # :meth:`HMSModel.place_context` of it
    target_text: np.ndarray  # (T,) the target's text vector as the model reads it
    place: dict[str, float]  # place key -> score with no object seen
    index: dict[str, int]  # place key -> its row in the batch


class ModelScores:
    """A trained model's scores of the observed graph of one episode, recomputed where it
    changed (``env.shelf_version``).

    The objects change only their own shelf's score and theirs: rooms' and containers' final
    vectors see only the places below them (:meth:`HMSModel.place_context`). So the places are
    scored once per house with no object seen, and a shelf whose detections change is scored
    again alone (:meth:`HMSModel.score` over its detections). Each object's crop goes through
    the CNN once, with the others first detected at the same state of its shelf (the first
    look, or a removal sequence: :meth:`HouseData.first_detected`). Every one of these is a
    function of the house, the model and the shelf's removal sequence, computed once per house
    and shared by its episodes (``HouseData.memo``). The scores equal a forward pass over the
    whole observed graph up to float rounding (the matrix products run over fewer rows)."""

    def __init__(self, model: HMSModel, text: TextVectors, env: SearchEnv,
                 classifier: DescriptionClassifier | None = None) -> None:
        self.model, self.text, self.env = model, text, env
        self.read_category = None
        if model.config.target_text == "inferred_category":
            if classifier is None:
                raise ValueError(f"a model with target_text inferred_category needs the {model.config.text_encoder} "
                                 "description classifier (Resources.classifiers)")
            from hms.learning.ceilings import category_reader

            self.read_category = category_reader(classifier, text)
        self._version = -1
        self._scored: dict[str, int] = {}  # shelf key -> the shelf_version its scores are of
        self._shelf_objects: dict[str, list[str]] = {}  # shelf key -> the objects scored on it
        self.place: dict[str, float] = {}
        self.objects: dict[str, float] = {}
        # what the scores depend on besides the house: the model, its text vectors and classifier
        self._owner = (id(model), id(text), id(classifier))
        env.data.memo.setdefault(("owner", self._owner), (model, text, classifier))  # kept alive: ids stay theirs

    def _memo(self, key: tuple, compute):
        memo = self.env.data.memo
        key = (self._owner, *key)
        if key not in memo:
            memo[key] = compute()
        return memo[key]

    @torch.inference_mode()
    def refresh(self) -> None:
        env = self.env
        if env.version == self._version:
            return
        if not self.place:
            self.place = dict(self._context().place)
        for shelf, version in env.shelf_version.items():
            if self._scored.get(shelf) == version:
                continue
            self._scored[shelf] = version
            for oid in self._shelf_objects.pop(shelf, []):
                del self.objects[oid]
            if env.detections(shelf):
                shelf_score, objects = self._memo(("shelf", shelf, env.removal_sequence(shelf)),
                                                  lambda: self._score_shelf(shelf))
                self.objects.update(objects)
                self._shelf_objects[shelf] = list(objects)
            else:  # nothing seen on it (any more): it is scored as with no object
                shelf_score = self._context().place[shelf]
            self.place[shelf] = shelf_score
        self._version = env.version

    def _context(self) -> "_HouseScores":
        """The house's places, their context and their scores with no object seen, once per house."""
        def compute():
            data = self.env.data
            target = data.house.target
            g = featurise_house(data.house, self.text, with_crops=False, targets=[target],
                                observed={s.id: [] for s in data.shelves.values()},
                                target_text=self.model.config.target_text, read_category=self.read_category)
            b = collate([g], [full_graph(g, 0, target)], crops="none")
            if self.model.crop_encoder is not None:
                b.obj_codes = torch.zeros((0, self.model.config.crop_dim))
            ctx = self.model.place_context(b)
            place = dict(zip(g.place_keys, torch.sigmoid(self.model.score(ctx, b).place_logits).tolist()))
            return _HouseScores(b, ctx, g.targets[target].text, place, {k: i for i, k in enumerate(g.place_keys)})
        return self._memo(("context",), compute)

    def _codes(self, shelf: str, sequence: tuple[str, ...]) -> dict[str, torch.Tensor]:
        """The CNN codes of the objects first detected on ``shelf`` after ``sequence``, encoded
        together, from their first crops."""
        def compute():
            data, env = self.env.data, self.env
            first = data.first_detected(shelf, sequence)
            if not first:
                return {}
            crops = data.crops(shelf, frozenset(sequence), first, env.crop_size, env.crop_scale)
            codes = self.model.crop_encoder(crops=torch.from_numpy(np.stack(crops)))
            return {oid: code for (oid, _), code in zip(first, codes)}
        return self._memo(("codes", shelf, sequence), compute)

    def _score_shelf(self, shelf: str) -> tuple[float, dict[str, float]]:
        """The shelf's score and its detections' with what the agent sees on it now."""
        env = self.env
        house = self._context()
        b, index = house.batch, house.index
        dets = env.detections(shelf)
        obj_text = self.text.stack(env.object_label(d.id) for d in dets)
        codes = None
        if self.model.crop_encoder is not None:
            codes = torch.stack([self._codes(shelf, env.first_seen[d.id])[d.id] for d in dets])
        n = len(dets)
        sb = replace(b, obj_text=torch.from_numpy(obj_text),
                     obj_bbox=torch.from_numpy(np.array([d.bbox for d in dets], dtype=np.float32).reshape(n, 4)),
                     obj_target_sim=torch.from_numpy(cosine(obj_text, house.target_text)),
                     obj_shelf=torch.full((n,), index[shelf], dtype=torch.int64),
                     obj_graph=torch.zeros(n, dtype=torch.int64), obj_codes=codes)
        s = self.model.score(house.context, sb)
        shelf_score = float(torch.sigmoid(s.place_logits[index[shelf]]))
        return shelf_score, dict(zip([d.id for d in dets], torch.sigmoid(s.obj_logits).tolist()))


def _minmax(values: np.ndarray) -> np.ndarray:
    lo, hi = float(values.min()), float(values.max())
    return np.ones_like(values) if hi - lo < 1e-12 else (values - lo) / (hi - lo)


class EpisodePolicies:
    """The container and object policy of one episode (one policy pair on one house)."""

    def __init__(self, row: str, column: str, env: SearchEnv, res: Resources, rng: np.random.Generator) -> None:
        self.row, self.column, self.env, self.res, self.rng = row, column, env, res, rng
        self.thresholded = column in THRESHOLDED_OBJECT_POLICIES
        self._models: dict[str, ModelScores] = {}
        self._fixed: dict[str, float] = {}  # container scores that do not change in an episode
        d = env.data
        target = d.target
        if row == "oracle":
            path = set(d.target_path())
            self._fixed = {k: float(k in path) for k in d.keys}
        elif row == "random":
            self._fixed = dict(zip(d.keys, rng.uniform(size=len(d.keys)).tolist()))
        elif row in ("word_vector", "sentence_similarity"):
            tv = res.text["glove" if row == "word_vector" else "minilm"]
            goal = tv[target.description]
            sims = {label: text_cosine(tv[label], goal) for label in set(d.label.values())}  # as Table I's baseline
            self._fixed = {k: sims[d.label[k]] for k in d.keys}
        elif row in ("most_likely", "most_likely_inferred"):
            room_p, label_p = res.most_likely()
            if row == "most_likely":
                cat = target.category  # the authors' baseline is handed the true category
            elif "glove" not in res.classifiers:
                raise ValueError("container policy 'most_likely_inferred' needs the description classifier "
                                 "(Resources.classifiers['glove'])")
            else:
                cat = res.classifiers["glove"].predict(res.text["glove"][target.description])
            for k in d.keys:
                lvl = d.level[k]
                room = d.label[k.split("/")[0]]
                self._fixed[k] = (room_p.get(cat, {}).get(room, 0.0) if lvl == ROOM else
                                  label_p.get(cat, {}).get(d.label[k], 0.0) if lvl == CONTAINER else 1.0)
        elif row not in res.models:
            raise ValueError(f"container policy {row!r}: no such policy or trained model")
        if column in OBJECT_POLICY_MODEL:
            name = OBJECT_POLICY_MODEL[column]
            self.object_model = row if (column == "hms" and row in res.models) else name
            if self.object_model not in res.models:
                raise ValueError(f"object policy {column!r} needs the trained model {self.object_model!r}")
        elif column not in OBJECT_POLICIES:
            raise ValueError(f"object policy {column!r}: no such policy")
        self._removals = list(target.removals or [])

    def _scores(self, name: str) -> ModelScores:
        if name not in self._models:
            enc = self.res.models[name].config.text_encoder
            self._models[name] = ModelScores(self.res.models[name], self.res.text[enc], self.env,
                                             self.res.classifiers.get(enc))
        m = self._models[name]
        m.refresh()
        return m

    def place_score(self, key: str) -> float:
        if self._fixed:
            return self._fixed[key]
        return self._scores(self.row).place[key]

    def known_place_scores(self) -> dict[str, float]:
        """The place scores as the policy last computed them (nothing recomputed: what the logs
        show, without costing the search a forward pass per action)."""
        if self._fixed:
            return dict(self._fixed)
        m = self._models.get(self.row)
        return dict(m.place) if m is not None else {}

    def object_scores(self, shelf: str, detections: list[ObjectDetection]) -> list[float]:
        """Scores of ``detections`` (the visible objects of ``shelf``, in the detector's order)."""
        c = self.column
        if not detections:
            return []
        if c == "oracle":
            removed = self.env.removed.get(shelf, set())
            nxt = next((o for o in self._removals if o not in removed), None) if shelf == self.env.data.target_shelf else None
            return [float(d.id == nxt) for d in detections]
        if c == "random":
            return self.rng.uniform(size=len(detections)).tolist()
        if c == "nearest":
            y = np.array([-self.env.data.objects[d.id].pose.position[1] for d in detections])
            return _minmax(y).tolist()
        if c == "largest":
            return _minmax(np.array([d.bbox[2] * d.bbox[3] for d in detections])).tolist()
        m = self._scores(self.object_model)
        return [m.objects[d.id] for d in detections]
