"""Checkpoints: the weights with what they mean, loaded safely and refused when they do not fit.

A checkpoint is ``torch.save`` of a plain dict: the ``state_dict``, the model config, the
profile and fingerprint of the data it was trained on, and the training config (for the
record). Loading uses ``torch.load(weights_only=True)`` (tensors and plain values only, no
pickled code). The bytes depend on the contents only: the same weights give the same file (and
sha256), so a model trained again to the same weights reruns nothing downstream. A checkpoint
from another profile, another version of the data or another model
config is refused with a :class:`CheckpointError` naming the file and what differs.
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from hms.core.io import atomic_write_bytes
from hms.learning.config import ModelConfig
from hms.learning.data import DatasetInfo
from hms.learning.model import HMSModel

FORMAT = 1


class CheckpointError(ValueError):
    """A checkpoint that is corrupt, of another format, or trained for something else."""


@dataclass
class Checkpoint:
    model: HMSModel
    config: ModelConfig
    data: DatasetInfo
    train_config: dict
    path: Path


def save_checkpoint(path: Path, model: HMSModel, data: DatasetInfo, train_config: dict | None = None) -> Path:
    """Write atomically (a temporary file in the same folder, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # the plain values through one JSON round trip: pickle writes an object met twice as a
    # reference to the first, so equal values that happen to be one object in one process (an
    # interned "cpu") and two in another (unpickled in a training process) gave other bytes
    meta = json.loads(json.dumps({"model_config": model.config.to_dict(), "profile": data.profile,
                                  "data_fingerprint": data.fingerprint, "train_config": dict(train_config or {})}))
    payload = {"format": FORMAT, "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}, **meta}
    buf = io.BytesIO()  # a file name would become the archive's root folder (the temporary name)
    torch.save(payload, buf)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_checkpoint(path: Path, expect_data: DatasetInfo | None = None, expect_config: ModelConfig | None = None,
                    device: str = "cpu") -> Checkpoint:
    """The model of a checkpoint, in eval mode; refused if ``expect_data`` (profile and data
    fingerprint) or ``expect_config`` is given and differs."""
    path = Path(path)
    try:
        payload = torch.load(path, map_location=device, weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint; train the model first") from None
    except Exception as e:  # a truncated or foreign file
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an HMS checkpoint of format {FORMAT}; retrain")
    saved = ModelConfig.from_dict(payload["model_config"])
    data = DatasetInfo(payload["profile"], payload["data_fingerprint"])
    if expect_data is not None:
        if data.profile != expect_data.profile:
            raise CheckpointError(f"{path}: trained on profile {data.profile!r}, not {expect_data.profile!r}; "
                                  "train it on this profile")
        if data.fingerprint != expect_data.fingerprint:
            raise CheckpointError(f"{path}: trained on another version of the {data.profile!r} dataset "
                                  f"(fingerprint {data.fingerprint}, now {expect_data.fingerprint}); retrain")
    if expect_config is not None and saved != expect_config:
        diff = {k: (v, getattr(expect_config, k)) for k, v in asdict(saved).items() if getattr(expect_config, k) != v}
        raise CheckpointError(f"{path}: trained with another model config (saved, expected: {diff}); retrain")
    model = HMSModel(saved, pretrained=False)
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit the model ({e})") from None
    model.to(device).eval()
    return Checkpoint(model, saved, data, payload.get("train_config", {}), path)
