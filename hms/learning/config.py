"""What a model is and how it is trained: two frozen dataclasses, validated, with presets.

``ModelConfig`` fixes everything that changes the network's parameters or its inputs (a
checkpoint stores it and is refused under another one); ``TrainConfig`` fixes the schedule, the
seed and the device (they change the weights a run ends with, not what they mean). Every bad
value raises :class:`hms.core.errors.ConfigError` naming the key (``model.backbone``, ...), before any
work starts.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

from hms.core.errors import ConfigError

#: the paper's model and its ablations (Table I rows learned by a network)
VARIANTS = ("hms", "no_message_passing", "no_object_label", "no_object_image", "context_vector")
TEXT_ENCODERS = ("glove", "minilm")
TEXT_DIMS = {"glove": 50, "minilm": 384}
BACKBONES = ("small", "resnet18", "efficientnet_lite0")
#: backbones whose ImageNet weights ship in an installed package (frozen mode needs them)
PRETRAINED_BACKBONES = ("efficientnet_lite0",)
DEVICES = ("cpu", "cuda")
#: how the target is named to the model: its description (the paper's task); its category (a
#: bound beyond the paper: what reading the description costs, measured on HMS itself); or the
#: category the description implies, read by the training targets' nearest-centroid text
#: classifier (beyond the paper: a text pathway that names the category, then HMS)
TARGET_TEXTS = ("description", "category", "inferred_category")


def _one_of(key: str, value, allowed: tuple) -> None:
    if value not in allowed:
        raise ConfigError(f"{key}: unknown value {value!r}; expected one of {', '.join(allowed)}")


@dataclass(frozen=True)
class ModelConfig:
    """The network and its inputs (paper sizes by default)."""

    variant: str = "hms"
    text_encoder: str = "glove"
    backbone: str = "small"
    #: pretrained backbone kept fixed: its pooled features are computed once per crop and cached,
    #: only the head and the rest of the model train
    frozen_backbone: bool = False
    image_size: int = 64  # crop side in pixels (the dataset's crops)
    embed_dim: int = 100  # every node, edge and target vector
    crop_dim: int = 256  # CNN head output
    head_dropout: float = 0.1  # the paper's head: Dropout-Linear-ReLU-Dropout-Linear
    #: the target's text the model reads, in training and both tables (TARGET_TEXTS)
    target_text: str = "description"
    #: every text vector the model reads (labels, the target) is multiplied by this before the
    #: embed nets: 1 is the paper's; a unit-length 384-d sentence vector has components about
    #: ten times smaller than GloVe's (docs/RESULTS.md, "The MiniLM anomaly")
    text_scale: float = 1.0
    #: beyond the paper: each object's input also gets its visible box's size (the square root of
    #: its area) and that area min-max normalised over its shelf's detections (what ``largest``
    #: ranks by, and what the object ceiling reads), which a per-object MLP of (cx, cy, w, h) does
    #: not see
    box_area: bool = False

    def validate(self) -> "ModelConfig":
        _one_of("model.variant", self.variant, VARIANTS)
        _one_of("model.text_encoder", self.text_encoder, TEXT_ENCODERS)
        _one_of("model.backbone", self.backbone, BACKBONES)
        _one_of("model.target_text", self.target_text, TARGET_TEXTS)
        if self.frozen_backbone and self.backbone not in PRETRAINED_BACKBONES and self.uses_images:
            raise ConfigError(
                f"model.frozen_backbone: backbone {self.backbone!r} has no pretrained weights to freeze; "
                f"use one of {', '.join(PRETRAINED_BACKBONES)}"
            )
        for key in ("image_size", "embed_dim", "crop_dim"):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"model.{key}: expected a positive integer, got {v!r}")
        if self.image_size < 16:
            raise ConfigError(f"model.image_size: at least 16 px, got {self.image_size}")
        if isinstance(self.text_scale, bool) or not isinstance(self.text_scale, (int, float)) \
                or not 0.01 <= self.text_scale <= 100:
            raise ConfigError(f"model.text_scale: expected a number from 0.01 to 100, got {self.text_scale!r}")
        if not isinstance(self.box_area, bool):
            raise ConfigError(f"model.box_area: expected true or false, got {self.box_area!r}")
        if not 0.0 <= self.head_dropout < 1.0:
            raise ConfigError(f"model.head_dropout: expected 0 <= p < 1, got {self.head_dropout!r}")
        return self

    @property
    def text_dim(self) -> int:
        return TEXT_DIMS[self.text_encoder]

    @property
    def uses_images(self) -> bool:
        return self.variant not in ("no_object_image", "context_vector")

    @property
    def uses_message_passing(self) -> bool:
        return self.variant != "no_message_passing"

    def to_dict(self) -> dict:
        """Every field, but ``target_text``, ``text_scale`` and ``box_area`` only when they are not the paper's:
        the records and checkpoints of models made before the options existed keep their digest."""
        d = asdict(self)
        if d["target_text"] == "description":
            del d["target_text"]
        if d["text_scale"] == 1.0:
            del d["text_scale"]
        if not d["box_area"]:
            del d["box_area"]
        return d

    @staticmethod
    def from_dict(d: dict) -> "ModelConfig":
        known = {f.name for f in fields(ModelConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"model: unknown key(s) {unknown}")
        return ModelConfig(**d).validate()


@dataclass(frozen=True)
class TrainConfig:
    """The schedule (the paper's by default), the seed and the device."""

    epochs: int = 50
    batches_per_epoch: int = 100
    graphs_per_batch: int = 10
    lr: float = 1e-4
    seed: int = 0
    device: str = "cpu"
    #: container volumes are multiplied by U(1 - j, 1 + j) in training (the authors' +-10%)
    volume_jitter: float = 0.1
    #: torch intra-op threads while training: 1 makes the run bit-reproducible whatever the load
    #: (more threads part under load: docs/ARCHITECTURE.md); None leaves torch's setting
    threads: int | None = 1
    #: Table I on the test split after training: sampler draws per test graph, bootstrap
    #: resamples, and the evaluation's own seed (the same pairs for every variant and training seed)
    eval_draws: int = 10
    bootstrap: int = 1000
    eval_seed: int = 0

    def validate(self) -> "TrainConfig":
        for key in ("epochs", "batches_per_epoch", "graphs_per_batch", "eval_draws", "bootstrap"):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"training.{key}: expected a positive integer, got {v!r}")
        if not (isinstance(self.lr, float) and self.lr > 0):
            raise ConfigError(f"training.lr: expected a positive number, got {self.lr!r}")
        if not 0.0 <= self.volume_jitter < 1.0:
            raise ConfigError(f"training.volume_jitter: expected 0 <= j < 1, got {self.volume_jitter!r}")
        _one_of("training.device", self.device, DEVICES)
        if self.threads is not None and (not isinstance(self.threads, int) or self.threads < 1):
            raise ConfigError(f"training.threads: expected a positive integer or null, got {self.threads!r}")
        return self

    @property
    def steps(self) -> int:
        return self.epochs * self.batches_per_epoch

    def to_dict(self) -> dict:
        return asdict(self)


#: schedules per profile: the paper's 50 x 100 x 10 graphs (5000 steps); quick a fifth of it (every
#: variant in minutes on 2 cores); ci six steps of 4 graphs (seconds)
TRAIN_PRESETS: dict[str, TrainConfig] = {
    "paper": TrainConfig(),
    "quick": TrainConfig(epochs=20, batches_per_epoch=50),
    "ci": TrainConfig(epochs=2, batches_per_epoch=3, graphs_per_batch=4, eval_draws=2, bootstrap=200),
}


def train_preset(name: str, **overrides) -> TrainConfig:
    """The schedule preset ``name`` (paper, quick, ci) with ``overrides`` applied."""
    if name not in TRAIN_PRESETS:
        raise ConfigError(f"training.preset: unknown preset {name!r}; expected one of {', '.join(TRAIN_PRESETS)}")
    return replace(TRAIN_PRESETS[name], **overrides).validate()


def model_config_of(spec) -> ModelConfig:
    """The ModelConfig of a profile's ``training.models`` entry (hms.core.config.ModelSpec), validated."""
    return ModelConfig(variant=spec.variant, text_encoder=spec.text_encoder, backbone=spec.backbone,
                       frozen_backbone=spec.frozen_backbone, target_text=spec.target_text,
                       text_scale=float(spec.text_scale), box_area=spec.box_area).validate()
