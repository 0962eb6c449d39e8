"""Faults in the learning half: a training run killed mid-way resumes from its last epoch and ends
with the weights of an uninterrupted run; a truncated checkpoint is found by its checksum."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from hms.learning.config import ModelConfig, TrainConfig

SCRIPT = """
import sys, time, torch
from pathlib import Path
from hms.learning.config import ModelConfig, TrainConfig
from hms.learning.train import train_variant
tc = TrainConfig(epochs=4, batches_per_epoch=3, graphs_per_batch=2, seed=3, threads=1, volume_jitter=0.1)
slow = float(sys.argv[3])
train_variant(Path(sys.argv[1]), ModelConfig(), tc, Path(sys.argv[2]), None, Path(sys.argv[4]), evaluate=False,
              progress=lambda s, n, m: (print(s, flush=True), time.sleep(slow)))  # prints each step done
"""


def _weights(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def _train(dataset: Path, ckpt: Path, features: Path, slow: float = 0.0) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", SCRIPT, str(dataset), str(ckpt), str(slow), str(features)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def test_kill_9_mid_training_resumes_to_the_same_weights(ci_run, runs_dir, tmp_path):
    from hms.learning.train import resume_path

    dataset = runs_dir / "ci" / "dataset"
    features = tmp_path / "features"
    whole = tmp_path / "whole.pt"
    p = _train(dataset, whole, features)
    assert p.wait(timeout=300) == 0, p.stderr.read()[-2000:]

    ckpt = tmp_path / "killed.pt"
    p = _train(dataset, ckpt, features, slow=0.4)  # 12 steps, 0.4 s each: killed after epoch 1 or 2
    state = resume_path(ckpt)
    deadline = time.monotonic() + 240
    while not state.exists() and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.1)
    assert state.exists(), "no resume state was written"
    time.sleep(0.5)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=30)
    assert not ckpt.exists() and state.exists()
    saved = torch.load(state, map_location="cpu", weights_only=True)  # plain values only, as train.py loads it
    assert 0 < saved["step"] < 12

    p = _train(dataset, ckpt, features)  # the rerun goes on from the saved epoch
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err[-2000:]
    steps = [int(s) for s in out.split()]
    assert steps == list(range(saved["step"] + 1, 13)), steps  # resumed, not started over
    assert not state.exists()  # finished: the resume state is gone
    a, b = _weights(whole), _weights(ckpt)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_a_foreign_or_broken_resume_state_is_not_used(tmp_path):
    from hms.learning.data import DatasetInfo
    from hms.learning.train import load_resume_state, save_resume_state

    cfg, tc, info = ModelConfig(), TrainConfig(epochs=2, batches_per_epoch=2), DatasetInfo("ci", "abc")
    path = tmp_path / "m.resume.pt"
    save_resume_state(path, {"step": 2}, cfg, tc, info)
    assert load_resume_state(path, cfg, tc, info)["step"] == 2
    assert load_resume_state(path, cfg, TrainConfig(epochs=3, batches_per_epoch=2), info) is None  # another schedule
    assert load_resume_state(path, cfg, tc, DatasetInfo("ci", "other")) is None  # other data
    path.write_bytes(path.read_bytes()[:40])  # truncated
    assert load_resume_state(path, cfg, tc, info) is None


def test_a_truncated_checkpoint_is_trained_again(ci_run, ci_profile, runs_dir, tmp_path, monkeypatch):
    """The record's sha256 no longer matches: the model is retrained (not reused); a truncated
    checkpoint that a later stage reads is refused naming its path."""
    from hms.learning.checkpoint import CheckpointError, load_checkpoint
    from hms.learning.stage import train_profile_models
    from tests.conftest import copy_tree

    runs = tmp_path / "runs"
    for d in ("dataset", "renders", "features", "models", "objects"):
        copy_tree(runs_dir / "ci" / d, runs / "ci" / d)
    monkeypatch.setenv("HMS_RUNS", str(runs))
    ckpt = ci_profile.paths.models / "hms_no_object_image.pt"
    ckpt.write_bytes(ckpt.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match=str(ckpt)):
        load_checkpoint(ckpt)
    only = ci_profile.model_copy(update={"training": ci_profile.training.model_copy(
        update={"models": {"hms_no_object_image": ci_profile.training.models["hms_no_object_image"],
                           "hms": ci_profile.training.models["hms"]}})})
    recs = {r.name: r for r in train_profile_models(only)}
    assert not recs["hms_no_object_image"].reused and recs["hms"].reused
    load_checkpoint(ckpt)  # whole again
