"""Run profiles: one YAML file per profile under ``assets/profiles/``.

A profile fixes everything a run depends on (seed, dataset size, object source, physics
tolerances), so that the same profile and seed give the same data byte for byte. The schema is
strict: an unknown key, a wrong type (``true`` is not a number, ``"3"`` is not an integer), a
non-finite number (``.inf``, ``.nan``), a value out of its range or a key given twice raises
:class:`ConfigError` naming the file and the key before any work starts.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from pathlib import Path
from typing import Annotated, Literal, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from hms.core import names
from hms.core.errors import ConfigError
from hms.core.paths import ProfilePaths, assets_dir, profile_name_problem
from hms.core.yaml_file import load_yaml


def _is_tuple_type(annotation) -> bool:
    if get_origin(annotation) is tuple or annotation is tuple:
        return True
    return any(_is_tuple_type(a) for a in get_args(annotation) if a is not type(None))


def _tuplify(value):
    return tuple(_tuplify(v) for v in value) if isinstance(value, list) else value


class _Strict(BaseModel):
    """Strict types (a bool is not a number, a string not an int, 1.5 not an int), finite
    floats only (no .inf/.nan), no unknown keys. YAML lists are read as tuples for tuple fields."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _yaml_lists_as_tuples(cls, data):
        if isinstance(data, dict):
            data = {k: _tuplify(v) if isinstance(v, list) and k in cls.model_fields
                    and _is_tuple_type(cls.model_fields[k].annotation) else v for k, v in data.items()}
        return data


NonNeg = Annotated[int, Field(ge=0)]


Pos = Annotated[int, Field(ge=1)]


Prob = Annotated[float, Field(ge=0.0, le=1.0)]


PosFloat = Annotated[float, Field(gt=0.0)]


#: counts per shelf / per category (bounded: sizes a user can ask for are bounded everywhere)
SmallPos = Annotated[int, Field(ge=1, le=100)]


def _check_range(lo: float, hi: float, what: str) -> None:
    if lo > hi:
        raise ValueError(f"{what}: minimum {lo} is larger than maximum {hi}")


class ObjectsConfig(_Strict):
    """Where object models come from."""

    source: Literal["procedural", "catalogue"] = "procedural"
    #: procedural source: distinct models generated per category
    variants_per_category: Annotated[int, Field(ge=1, le=100)] = 8
    #: catalogue source: visual meshes above this many triangles are decimated on import, texture
    #: coordinates kept (scans ship 14-29k; rendering time grows with triangles, see BENCHMARKS.md)
    max_visual_faces: Annotated[int, Field(ge=200, le=1_000_000)] = 4000


class GenerationConfig(_Strict):
    """Storage layout sampling (rooms, containers, shelves, objects per shelf)."""

    #: houses per split: at least 1 (an empty split would pass its checks with nothing in it)
    train_graphs: Annotated[int, Field(ge=1, le=100_000)] = 4
    test_graphs: Annotated[int, Field(ge=1, le=100_000)] = 2
    graphs_per_shard: Annotated[int, Field(ge=1, le=1000)] = 2
    priors_train: str = "priors/train.yaml"
    priors_test: str = "priors/test.yaml"
    containers: str = "containers.yaml"
    #: the authors' house generator (off by default): a category is stocked once per house, on the
    #: first shelf (in the priors' container order) that draws it; a later shelf of the category
    #: goes without it, a shelf left with none is dropped, a container left with no shelf too
    category_once_per_house: bool = False
    #: objects of one category on one half of a shelf
    objects_per_side: tuple[SmallPos, SmallPos] = (3, 6)
    #: objects of one category spanning a whole shelf
    objects_per_whole_shelf: tuple[SmallPos, SmallPos] = (4, 10)
    #: bounds on a non-empty shelf's total (the paper: 4-15)
    objects_per_shelf: tuple[SmallPos, SmallPos] = (4, 15)
    #: yaw jitter around facing the camera, radians (the authors: 0.15 * pi / 2)
    yaw_jitter: Annotated[float, Field(ge=0.0, le=math.pi)] = 0.15 * math.pi / 2
    #: per-instance scale jitter on metric models
    scale_jitter: tuple[Annotated[float, Field(gt=0.0, le=3.0)], Annotated[float, Field(gt=0.0, le=3.0)]] = (0.9, 1.1)
    #: chance that an object stands the way it was made (a bottle on its base), when that pose is
    #: stable; otherwise its pose is drawn from the stable-pose probabilities
    upright_prob: Prob = 0.8
    #: a category stops getting objects when their footprints would cover more than this share
    #: of its part of the shelf (room is needed for free placement without stacking)
    max_fill: Annotated[float, Field(gt=0.0, le=1.0)] = 0.6
    #: chance that an object is turned a quarter from facing the camera (shoes toe first)
    quarter_turn_prob: Prob = 0.3
    #: categories whose flat objects may be piled on each other when the floor is full
    stackable_categories: tuple[str, ...] = ("board_games", "towels", "plating", "video_games")
    #: objects per pile at most (2: one on another; taller piles creep when rebuilt from poses)
    max_pile: Annotated[int, Field(ge=1, le=4)] = 2
    #: a shelf that physics cannot fill to the shelf minimum (real sizes: hats and pairs of shoes
    #: on a narrow cabinet shelf) is placed again with its objects scaled by each factor in turn
    #: before it is left out (the authors scaled object sets by 0.5-1.0); () = never
    fit_scales: Annotated[tuple[Annotated[float, Field(gt=0.0, le=1.0)], ...], Field(max_length=10)] = (0.85, 0.7)

    @model_validator(mode="after")
    def _ranges(self) -> "GenerationConfig":
        _check_range(*self.objects_per_side, "objects_per_side")
        _check_range(*self.objects_per_whole_shelf, "objects_per_whole_shelf")
        _check_range(*self.objects_per_shelf, "objects_per_shelf")
        _check_range(*self.scale_jitter, "scale_jitter")
        return self


class PhysicsConfig(_Strict):
    """Placement and settling tolerances (pybullet, DIRECT)."""

    timestep: Annotated[float, Field(gt=0.0, le=0.05)] = 1.0 / 240.0
    #: constraint solver iterations per step (pybullet's default is 50; objects put at rest need few)
    solver_iterations: Annotated[int, Field(ge=1, le=1000)] = 20
    #: settling always runs at least this many steps (a velocity test alone passes at step 1)
    min_settle_steps: Annotated[int, Field(ge=1, le=100_000)] = 24
    max_settle_steps: Annotated[int, Field(ge=1, le=100_000)] = 480
    #: at rest = below both velocities on this many checks in a row (4 steps apart)
    rest_checks: Annotated[int, Field(ge=1, le=100)] = 3
    rest_linear_velocity: Annotated[float, Field(gt=0.0, le=1.0)] = 0.005  # m/s
    rest_angular_velocity: Annotated[float, Field(gt=0.0, le=10.0)] = 0.1  # rad/s
    #: verification tolerances, bounded so that verification cannot be switched off by a huge value
    max_penetration: Annotated[float, Field(gt=0.0, le=0.01)] = 0.001  # m
    max_drift: Annotated[float, Field(gt=0.0, le=0.1)] = 0.01  # m, placed -> settled
    max_tilt: Annotated[float, Field(gt=0.0, le=math.pi / 2)] = 0.35  # rad, placed -> settled
    footprint_gap: Annotated[float, Field(ge=0.0, le=0.1)] = 0.004  # m between footprints
    rest_clearance: Annotated[float, Field(ge=0.0, le=0.05)] = 0.001  # m above the board (collision margin)
    place_attempts: Annotated[int, Field(ge=1, le=10_000)] = 80
    resample_rounds: Annotated[int, Field(ge=0, le=100)] = 3
    friction: Annotated[float, Field(gt=0.0, le=10.0)] = 0.8
    #: rolling and spinning friction of every object: a convex hull of a round object touches the
    #: board at one point and would roll or spin on forever (pybullet's default is 0); with 0 the
    #: quick shelves lose 37 objects in 1 s after loading, 13 of them a figure falling off
    rolling_friction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.002
    spinning_friction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.002
    #: velocity damping per second of every object (pybullet's default is 0.04): bleeds the
    #: energy of a rebuilt shelf's first push-apart without slowing a real topple noticeably
    linear_damping: Annotated[float, Field(ge=0.0, le=1.0)] = 0.05
    angular_damping: Annotated[float, Field(ge=0.0, le=1.0)] = 0.05
    #: bounciness of every object: nothing on a shelf bounces, and a bounce would be a drift
    restitution: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    density: Annotated[float, Field(gt=0.0, le=25_000.0)] = 350.0  # kg/m^3 of the convex hull

    @model_validator(mode="after")
    def _ranges(self) -> "PhysicsConfig":
        _check_range(self.min_settle_steps, self.max_settle_steps, "min_settle_steps/max_settle_steps")
        return self


class RenderConfig(_Strict):
    """Shelf images (pybullet TinyRenderer, CPU) and object crops."""

    width: Annotated[int, Field(ge=32, le=1920)] = 320
    height: Annotated[int, Field(ge=24, le=1440)] = 240
    fov: Annotated[float, Field(gt=5.0, lt=120.0)] = 53.0  # vertical, degrees (the authors' 53)
    #: shadows make composites inexact (1-2% of pixels off by up to 20/255); off by default
    shadows: bool = False
    #: render each object alone only in its own pixel window (3-4x faster per layer); object ids
    #: stay exact, ~0.01% of pixels differ slightly in colour at texel boundaries. false = full
    #: frames, composites equal real renders exactly
    windowed_layers: bool = True
    #: models each render process keeps loaded, invisible, between shelves (loading a scanned
    #: mesh costs more than rendering it; a render worker holding all 272 quick/paper models peaked
    #: at ~660 MB). 0 = load every
    #: object into a fresh world for its layer (with windowed_layers false, composites then
    #: equal real renders exactly); > 0: object masks the same, ~0.01% of pixels differ in colour
    cached_models: Annotated[int, Field(ge=0, le=100000)] = 400
    crop_size: Annotated[int, Field(ge=8, le=512)] = 64
    crop_scale: Annotated[float, Field(ge=1.0, le=4.0)] = 1.2  # crop side / larger bbox side
    #: an object's image: "shelf", the square around its visible pixels cut from the shelf's
    #: render; "closeup" (the authors' generator, off by default), a second camera 0.3 m in front
    #: of and 0.1 m above the object, aimed at it, the square around the object's mask in that
    #: render (every object of the shelf, for the search's later detections too)
    crops: Literal["shelf", "closeup"] = "shelf"
    #: stored previews are the render upscaled this much (hms show-shelf draws larger ones)
    preview_scale: Annotated[int, Field(ge=1, le=4)] = 1


class DetectorConfig(_Strict):
    """The simulated detector and the occlusion relations."""

    #: an object is detected when at least this share of its pixels is visible (paper: 0.7)
    min_visible: Prob = 0.7
    #: o occludes t when o is in front of at least this share of t's pixels
    occluder_min_fraction: Prob = 0.02


class SplitConfig(_Strict):
    """The train/test split of targets."""

    #: object models per category held out: they appear anywhere but are targets only in test
    held_out_per_category: Annotated[int, Field(ge=1, le=50)] = 1
    #: a test house without a hidden held-out object gets one planted behind others, up to this
    #: many tries per house
    plant_attempts: Annotated[int, Field(ge=1, le=1000)] = 12


class ModelSpec(_Strict):
    """One model the training stage trains (see hms.learning.config.ModelConfig for the values)."""

    #: hms, no_message_passing, no_object_label, no_object_image, context_vector
    variant: str = "hms"
    #: glove (GloVe 6B 50-d) or minilm (the all-MiniLM-L6-v2 sentence encoder)
    text_encoder: str = "glove"
    #: small (a 4-layer CNN), resnet18 (the paper's, from scratch), efficientnet_lite0 (ImageNet)
    backbone: str = "small"
    #: pretrained backbone fixed, its crop features computed once and cached
    frozen_backbone: bool = False
    #: the target's text the model reads in training and both tables: description (the paper's
    #: task), category (beyond the paper: the target named by its category, e.g. "canned_food"),
    #: or inferred_category (beyond the paper: the category a text classifier of the training
    #: targets' descriptions reads in the description)
    target_text: str = "description"
    #: this model's training seed (null: training.seed), so that several seeds of one model train
    #: side by side in one run, on the same data
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] | None = None
    #: every text vector the model reads is multiplied by this before its embed nets (1: the
    #: paper's); for a sentence encoder's unit vectors (docs/RESULTS.md, "The MiniLM anomaly")
    text_scale: Annotated[float, Field(ge=0.01, le=100)] = 1.0
    #: beyond the paper: each object also reads its box's size and its area relative to its
    #: shelf's other detections (what ``largest`` ranks by)
    box_area: bool = False


def _default_models() -> dict[str, ModelSpec]:
    return {
        "hms": ModelSpec(),
        "hms_no_message_passing": ModelSpec(variant="no_message_passing"),
        "hms_no_object_label": ModelSpec(variant="no_object_label"),
        "hms_no_object_image": ModelSpec(variant="no_object_image"),
        "hms_context_vector": ModelSpec(variant="context_vector"),
        "hms_minilm": ModelSpec(text_encoder="minilm"),
        "hms_frozen_efficientnet": ModelSpec(backbone="efficientnet_lite0", frozen_backbone=True),
    }


class TrainingConfig(_Strict):
    """The models of Table I and how they are trained."""

    #: the schedule: paper (50 epochs x 100 batches x 10 graphs), quick or ci (shorter)
    schedule: Literal["paper", "quick", "ci"] = "quick"
    #: cpu, or cuda (refused with a clear error where no GPU is present)
    device: Literal["cpu", "cuda"] = "cpu"
    #: torch intra-op threads while training: 1 (the default) is bit-reproducible whatever else the
    #: machine does; 0 takes torch's default (one per core), faster on an idle machine, not reproducible
    threads: Annotated[int, Field(ge=0, le=64)] = 1
    #: models trained at once, each in a process of its own (the same bytes at any count); 0: one
    #: per worker core (``workers`` / ``threads``). Each process holds one model's data in memory
    processes: Annotated[int, Field(ge=0, le=64)] = 0
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    #: name -> model; every one is trained and gets a Table I row
    models: dict[str, ModelSpec] = Field(default_factory=_default_models)

    @model_validator(mode="after")
    def _names(self) -> "TrainingConfig":
        import re

        for name in self.models:
            if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", name):
                raise ValueError(f"models: {name!r} is not a plain name (letters, digits, _ and -)")
        if not self.models:
            raise ValueError("models: at least one model")
        return self


class SearchConfig(_Strict):
    """The search and Table II (hms.search): which policy pairs run, and how."""

    #: Table II's rows: container policies (see hms.search.policies), or any trained model's name
    container_policies: list[str] = Field(default_factory=lambda: list(names.CONTAINER_POLICIES
                                                                       + names.EXTRA_CONTAINER_POLICIES))
    #: Table II's columns: object policies
    object_policies: list[str] = Field(default_factory=lambda: list(names.OBJECT_POLICIES))
    #: every level's skip threshold at the start of an episode (paper: 0.1)
    initial_threshold: Prob = 0.1
    #: per_episode: the skip thresholds start at initial_threshold in every episode; carried (the
    #: authors' eval_search.py): an episode starts where the same pair's episode on the previous
    #: test graph left them (one shard per pair, its houses in the test split's order)
    thresholds: Literal["per_episode", "carried"] = "per_episode"
    #: an episode stops unsuccessful after this many actions (reported when it happens)
    max_actions: Annotated[int, Field(ge=1, le=100000)] = 1000
    #: test houses per evaluation shard (all policy pairs of a house run in one shard)
    houses_per_shard: Annotated[int, Field(ge=1, le=1000)] = 10
    #: the random policies' seed
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    #: bootstrap resamples of Table II's 95% intervals
    bootstrap: Annotated[int, Field(ge=100, le=100000)] = 1000
    #: Figure 5: this many example shelves (HMS x HMS episodes, the target's shelf as first seen)
    examples: Annotated[int, Field(ge=0, le=50)] = 4
    #: episode logs (MCAP and Rerun) of these pairs ("row x column"); null logs every pair. The
    #: HMS and oracle pairs are always logged
    log_pairs: list[str] | None = None
    #: JPEG quality of the shelf images in the episode logs
    log_jpeg_quality: Annotated[int, Field(ge=10, le=95)] = 75

    @model_validator(mode="after")
    def _known(self) -> "SearchConfig":
        for key, values in (("container_policies", self.container_policies), ("object_policies", self.object_policies)):
            if not values:
                raise ValueError(f"{key}: at least one policy")
            if len(set(values)) != len(values):
                raise ValueError(f"{key}: a policy is listed twice")
        bad = [c for c in self.object_policies if c not in names.OBJECT_POLICIES]
        if bad:
            raise ValueError(f"object_policies: unknown {bad}; choose from {', '.join(names.OBJECT_POLICIES)}")
        import re

        for c in self.container_policies:
            if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", c):
                raise ValueError(f"container_policies: {c!r} is not a plain name")
        for p in self.log_pairs or []:
            if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]* x [A-Za-z0-9][A-Za-z0-9_-]*", p):
                raise ValueError(f"log_pairs: {p!r} is not 'row x column' (e.g. 'hms x hms')")
            row, col = p.split(" x ")
            if row not in self.container_policies or col not in self.object_policies:
                what = (f"no row {row!r}" if row not in self.container_policies else "") + \
                       (" and " if row not in self.container_policies and col not in self.object_policies else "") + \
                       (f"no column {col!r}" if col not in self.object_policies else "")
                raise ValueError(f"log_pairs: {p!r} is not a pair this profile runs ({what}): a pair is 'row x column', "
                                 f"the row one of search.container_policies ({', '.join(self.container_policies)}), "
                                 f"the column one of search.object_policies ({', '.join(self.object_policies)})")
        return self


#: options added after runs of the profiles existed, with their defaults (the paper's behaviour
#: or this project's): :meth:`Profile.digest` leaves each out at its default, so adding one
#: does not make every stage of an existing run run again
LATER_OPTIONS = {
    "generation": {"category_once_per_house": False},
    "render": {"crops": "shelf"},
    "search": {"thresholds": "per_episode"},
}
#: the same for each model of ``training.models``
LATER_MODEL_OPTIONS = {"target_text": "description", "seed": None, "text_scale": 1.0, "box_area": False}


class Profile(_Strict):
    """A whole run profile. ``name`` must match the file name."""

    name: str
    description: str = ""
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    #: worker processes for sharded stages; 0 = one per CPU core
    workers: Annotated[int, Field(ge=0, le=64)] = 0
    #: a Dask scheduler address (tcp://host:8786) to run the sharded stages on; empty: the local
    #: process pool. HMS_DASK_SCHEDULER overrides it (docs/SCALING.md)
    scheduler: Annotated[str, Field(max_length=500, pattern=r"^$|^(tcp|tls|inproc|ucx)://\S+$")] = ""
    objects: ObjectsConfig = ObjectsConfig()
    generation: GenerationConfig = GenerationConfig()
    physics: PhysicsConfig = PhysicsConfig()
    render: RenderConfig = RenderConfig()
    detector: DetectorConfig = DetectorConfig()
    split: SplitConfig = SplitConfig()
    training: TrainingConfig = TrainingConfig()
    search: SearchConfig = SearchConfig()
    #: the file it was loaded from (worker processes reload it from there)
    _source: str = PrivateAttr(default="")

    @field_validator("name")
    @classmethod
    def _plain_name(cls, name: str) -> str:
        problem = profile_name_problem(name)
        if problem:
            raise ValueError(problem)
        return name

    @model_validator(mode="after")
    def _held_out_leaves_training_models(self) -> "Profile":
        n, k = self.objects.variants_per_category, self.split.held_out_per_category
        if self.objects.source == "procedural" and k >= n:
            raise ValueError(
                f"split.held_out_per_category: {k} would hold out every model of a category: the procedural "
                f"library has objects.variants_per_category = {n} distinct models per category; "
                f"set at most {n - 1} (or raise variants_per_category)")
        return self

    @model_validator(mode="after")
    def _search_rows_exist(self) -> "Profile":
        # the default rows are always allowed (a model row whose model is not trained is left out
        # at run time, and said so); any other name must be a policy or a trained model
        known = (set(names.FIXED_CONTAINER_POLICIES) | set(names.CONTAINER_POLICIES)
                 | set(names.EXTRA_CONTAINER_POLICIES) | set(self.training.models))
        bad = [c for c in self.search.container_policies if c not in known]
        if bad:
            raise ValueError(f"search.container_policies: {bad} is neither a policy ({', '.join(names.FIXED_CONTAINER_POLICIES)}) "
                             "nor a model of training.models")
        return self

    @property
    def paths(self) -> ProfilePaths:
        """Where this profile's run writes each stage's files (``runs/<name>/...``)."""
        return ProfilePaths.of(self.name)

    @property
    def source(self) -> str:
        return self._source or self.name

    def on_device(self, device: str) -> "Profile":
        """This profile with ``training.device`` set to ``device`` (``hms run --device``); the
        device is part of the training record, so switching it trains the models again."""
        if device not in ("cpu", "cuda"):
            raise ConfigError(f"--device {device!r}: expected cpu or cuda")
        return self.model_copy(update={"training": self.training.model_copy(update={"device": device})})

    def digest(self, *sections: str) -> str:
        """Stable hash of the named sections (all when none), for shard reuse decisions. An
        option of ``LATER_OPTIONS`` at its default is left out: a run made before it existed is
        still reused."""
        data = self.model_dump(mode="json")
        for section, options in LATER_OPTIONS.items():
            for key, default in options.items():
                if data[section].get(key) == default:
                    del data[section][key]
        for spec in data["training"]["models"].values():
            for key, default in LATER_MODEL_OPTIONS.items():
                if spec.get(key) == default:
                    del spec[key]
        # how many models a render process keeps loaded changes only speed; whether it keeps any
        # changes a few pixels (the scale goes into the view matrix): only that is digested
        data["render"]["cached_models"] = data["render"]["cached_models"] > 0
        data["training"].pop("processes")  # how many models train at once changes no byte of them
        if sections:
            data = {k: data[k] for k in sections}
        blob = json.dumps(data, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def worker_count(self) -> int:
        import os

        return self.workers or max(1, os.cpu_count() or 1)


def profiles_dir() -> Path:
    return assets_dir() / "profiles"


def available_profiles() -> list[str]:
    return sorted(p.stem for p in profiles_dir().glob("*.yaml"))


def _format_validation(err: ValidationError, path: Path) -> str:
    """One line: ``invalid profile <file>: <key>: <problem and fix>``, problems joined by ``; ``."""
    problems = []
    for e in err.errors():
        key = ".".join(str(x) for x in e["loc"]) or "(top level)"
        msg, given = e["msg"], e.get("input")
        if e["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling; see docs/CONFIG.md for the keys)"
        elif isinstance(given, bool) and e["type"] in ("int_type", "float_type"):
            msg = f"{str(given).lower()} is not a number: write {'an integer' if e['type'] == 'int_type' else 'a number'}"
        elif e["type"] == "finite_number":
            msg = f"must be a finite number, got {given} (.inf and .nan are not allowed)"
        elif e["type"] == "value_error":
            msg = msg.removeprefix("Value error, ")
            if not e["loc"]:  # a check across keys: its message names them
                problems.append(msg)
                continue
            named = re.match(r"([a-z_][a-z0-9_]*): (.*)", msg, re.S)  # a section's check naming its key
            if named:
                key, msg = f"{key}.{named.group(1)}", named.group(2)
        elif e["type"] == "int_from_float":
            msg = f"{msg}, got {given}"
        elif given is not None and not isinstance(given, (dict, list, tuple)) and e["type"] != "missing":
            msg = f"{msg} (got {given!r})"
        problems.append(f"{key}: {msg}")
    return f"invalid profile {path}: " + "; ".join(re.sub(r"\s*\n\s*", " ", p) for p in problems)


def profile_path(name_or_path: str | Path) -> Path:
    """The file of a profile named (``ci``, ``quick``, ``paper``: ``assets/profiles/<name>.yaml``)
    or given by path; an unknown name is refused with the names there are."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = profiles_dir() / f"{name_or_path}.yaml"
        if not path.exists():
            raise ConfigError(
                f"unknown profile {name_or_path!r}: no file {path} "
                f"(available: {', '.join(available_profiles())})"
            )
    return path


def read_profile(name_or_path: str | Path) -> Profile:
    """A profile read and checked against its schema alone (keys, types, ranges, the policies it
    names). What it names in other files (priors, containers, categories, model configurations)
    is checked by :func:`hms.profiles.load_profile`, above the stages that own those files."""
    path = profile_path(name_or_path)
    data = load_yaml(path)
    try:
        profile = Profile.model_validate(data)
    except ValidationError as e:
        raise ConfigError(_format_validation(e, path)) from None
    if profile.name != path.stem:
        raise ConfigError(f"invalid profile {path}: name: {profile.name!r} must match the file name {path.stem!r} "
                          f"(set name: {path.stem}, or rename the file {profile.name}.yaml)")
    profile._source = str(path.resolve())
    return profile
