"""The learning and search half keeps the generation half's promises: deterministic training (the
same bytes twice, beside a busy core, and after a kill -9), every file in a record with its sha256,
every fault found by a check or a reader, and a plain rerun that ends with an untouched run's bytes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import copy_tree

#: the quick schedule's HMS (6 epochs of 50 batches of 10 graphs: 300 steps) on the ci dataset,
#: in a process of its own; prints each step done; argv: dataset, checkpoint, features, sleep per step
SCRIPT = """
import sys, time
from dataclasses import replace
from pathlib import Path
from hms.learning.config import ModelConfig, train_preset
from hms.learning.train import train_variant
tc = replace(train_preset("quick"), epochs=6)
slow = float(sys.argv[4])
train_variant(Path(sys.argv[1]), ModelConfig(), tc, Path(sys.argv[2]), None, Path(sys.argv[3]), evaluate=False,
              progress=lambda s, n, m: (print(s, flush=True), time.sleep(slow) if s > 160 else None))
"""

#: a process that keeps one core busy, at the lowest priority: on an idle machine it takes a core
#: as any other program would (5.0 CPU s in 5 s alone); in the parallel suite, whose other tests
#: keep both cores busy, it takes next to nothing from them (0.19 CPU s in 10 s beside two busy
#: processes on the two cores, 2026-12-22; at priority 0 it takes its share of the two)
BUSY = "import os, time\nos.nice(19)\nt = time.time()\nwhile time.time() - t < 600: pass\n"


def _train(dataset: Path, ckpt: Path, features: Path, slow: float = 0.0) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", SCRIPT, str(dataset), str(ckpt), str(features), str(slow)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def test_training_gives_the_same_bytes_twice_beside_a_busy_core_and_after_a_kill_9(ci_run, runs_dir, tmp_path):
    """300 steps of the quick schedule: plain, and beside a process that keeps one core busy,
    killed after its third epoch then rerun (still beside the busy core): two byte-identical
    checkpoints. Every step of the second ran under the load, half of them after a resume. (With
    two torch threads the loss parted within 32-238 steps under such a load:
    docs/ARCHITECTURE.md.)"""
    from hms.learning.train import resume_path

    dataset, features = runs_dir / "ci" / "dataset", tmp_path / "features"
    plain = tmp_path / "plain.pt"
    p = _train(dataset, plain, features)
    assert p.wait(timeout=600) == 0, p.stderr.read()[-2000:]

    killed = tmp_path / "killed.pt"
    busy = subprocess.Popen([sys.executable, "-c", BUSY])
    try:
        p = _train(dataset, killed, features, slow=0.2)  # slowed after step 160: killed between epochs 3 and 6
        state = resume_path(killed)
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and p.poll() is None:
            try:
                import torch

                if torch.load(state, map_location="cpu", weights_only=True)["step"] >= 150:
                    break
            except Exception:
                pass
            time.sleep(0.2)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
        assert not killed.exists() and state.exists()
        p = _train(dataset, killed, features)
        out, err = p.communicate(timeout=600)
    finally:
        busy.kill()
        busy.wait()
    assert p.returncode == 0, err[-2000:]
    assert int(out.split()[0]) > 150  # it resumed, not started over

    assert plain.read_bytes() == killed.read_bytes()


def test_a_checkpoints_bytes_depend_on_its_contents_only(tmp_path):
    import torch

    from hms.learning.checkpoint import save_checkpoint
    from hms.learning.config import ModelConfig
    from hms.learning.data import DatasetInfo
    from hms.learning.model import HMSModel

    torch.manual_seed(0)
    model = HMSModel(ModelConfig(variant="context_vector"))
    a = save_checkpoint(tmp_path / "a.pt", model, DatasetInfo("ci", "f"))
    b = save_checkpoint(tmp_path / "sub" / "other-name.pt", model, DatasetInfo("ci", "f"))
    assert a.read_bytes() == b.read_bytes()  # another name and folder: the same bytes
    # equal values that are one object here and two there (as a training process, which gets its
    # profile unpickled, has them): pickle would write the first as a reference
    cpu = "".join(["c", "pu"])
    shared = save_checkpoint(tmp_path / "c.pt", model, DatasetInfo("ci", "f"), {"device": cpu, "other": cpu})
    apart = save_checkpoint(tmp_path / "d.pt", model, DatasetInfo("ci", "f"), {"device": "cpu", "other": "".join("cpu")})
    assert shared.read_bytes() == apart.read_bytes()


# --- faults: each found by a check or a reader; a plain rerun ends with the untouched bytes ------

def _flip(path: Path, at: float = 0.5) -> None:
    data = bytearray(path.read_bytes())
    data[int(len(data) * at)] ^= 0x01
    path.write_bytes(bytes(data))


def _permute_text_cache(path: Path) -> None:
    """A valid npz whose vectors are swapped between two texts: the file reads fine."""

    from hms.core.npz import load_npz, save_npz

    a = load_npz(path)
    v = a["vectors"].copy()
    v[[0, 1]] = v[[1, 0]]
    save_npz(path, {**a, "vectors": v})


def _edit_table1_value(path: Path) -> None:
    rec = json.loads(path.read_text())
    rec["table1"]["container"]["value"] = 0.99
    path.write_text(json.dumps(rec, indent=1, sort_keys=True) + "\n")


@pytest.fixture
def faulty_run(ci_run, runs_dir, tmp_path, monkeypatch):
    """A copy of the session's finished ci run (Dagster's and MLflow's stores aside)."""
    runs = tmp_path / "runs"
    for part in ("objects", "layouts", "placements", "renders", "dataset", "features", "models", "search", "tables"):
        copy_tree(runs_dir / "ci" / part, runs / "ci" / part)
    monkeypatch.setenv("HMS_RUNS", str(runs))
    return runs / "ci"


def _checks(root: Path) -> dict[str, list[str]]:
    """Every files_intact check of the learning and search half: {asset: problems}."""
    from hms.core.shards import verify_record, verify_shards
    from hms.learning.stage import check_models, check_table
    from hms.profiles import load_profile
    from hms.search.evaluate import search_shards

    profile = load_profile("ci")
    out = {"trained_models": check_models(profile)[0]}
    out["search_episodes"] = verify_shards(search_shards(profile, verify_models=False), "rerun")[0] + \
        verify_record(profile.paths.episode_index)
    for asset, stem in (("table1", "table1"), ("table2", "table2"), ("paper_tables", "tables")):
        out[asset] = check_table(profile, stem, asset)[0]
    return out


def _plain_rerun(root: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "HMS_RUNS": str(root.parent)}
    env.pop("HMS_DAGSTER_HOME", None)
    return subprocess.run([sys.executable, "-m", "pipeline.cli", "run", "--profile", "ci", "--no-progress"],
                          capture_output=True, text=True, timeout=900, env=env)


def test_every_fault_is_found_by_a_check_and_a_reader_and_a_plain_rerun_repairs_it(faulty_run, runs_dir, capsys):
    """Twelve faults at once, one per file kind: each is named by its asset's files_intact check and
    refused by the reader that loads it; one plain ``hms run`` then ends with the untouched run's
    bytes, training again only the damaged models and keeping the intact recordings.

    One of them is what a kill -9 after a checkpoint but before its record leaves (the record is
    written last): a checkpoint beside no record; that model is trained again, to the same bytes."""
    from hms.contents import differences, run_contents
    from hms.core.shards import CorruptFileError, record_path
    from hms.episodes.index import read_index
    from hms.learning.stage import load_records
    from hms.learning.text import cached_text_vectors
    from hms.profiles import load_profile
    from hms.search.evaluate import load_episodes, search_shards

    root = faulty_run
    profile = load_profile("ci")
    untouched = run_contents(runs_dir / "ci")
    episodes = root / "search" / "episodes"
    rrds = sorted(episodes.rglob("*.rrd"))
    mtimes = {p: p.stat().st_mtime_ns for p in rrds}
    flipped_rrd = rrds[0]
    faults = {  # file -> (how, the check that must name it)
        root / "models" / "hms.pt": (_flip, "trained_models"),
        root / "models" / "hms_no_object_image.pt": (lambda p: p.write_bytes(p.read_bytes()[:1000]), "trained_models"),
        root / "models" / "hms_context_vector.json": (_edit_table1_value, "trained_models"),
        next((root / "features").glob("pooled_*.npz")): (_flip, "trained_models"),
        root / "features" / "crops_train.npy": (_flip, "trained_models"),
        root / "features" / "text_glove.npz": (_permute_text_cache, "trained_models"),
        root / "tables" / "table1.md": (lambda p: p.write_text(p.read_text().replace("|", "!", 3)), "table1"),
        root / "tables" / "table2.csv": (lambda p: p.write_text(p.read_text() + "x\n"), "table2"),
        sorted(episodes.rglob("*.mcap"))[-1]: (lambda p: p.write_bytes(p.read_bytes()[:-500]), "search_episodes"),
        flipped_rrd: (lambda p: _flip(p, 0.3), "search_episodes"),
        root / "search" / "episodes.parquet": (lambda p: p.unlink(), "search_episodes"),
        root / "search" / "shard-00000.json": (lambda p: p.unlink(), "search_episodes"),
    }
    for path, (how, _) in faults.items():
        how(path)
    # the kill between a checkpoint and its record: no record, no stats, the checkpoint there
    killed = root / "models" / "hms_no_message_passing.json"
    record_path(killed).unlink()
    (root / "models" / "hms_no_message_passing.stats.json").unlink()
    faults[record_path(killed)] = (None, "trained_models")
    found = _checks(root)
    for path, (_, asset) in faults.items():
        assert any(str(path) in p for p in found[asset]), (path, found[asset])

    # the readers refuse what they would load, naming the file
    with pytest.raises(CorruptFileError, match=r"models/hms\.pt is corrupt"):
        load_records(profile)
    only = profile.model_copy(update={"training": profile.training.model_copy(
        update={"models": {"hms_context_vector": profile.training.models["hms_context_vector"]}})})
    with pytest.raises(CorruptFileError, match=r"models/hms_context_vector\.json is corrupt"):
        load_records(only)  # the edited Table I value is never read
    only_killed = profile.model_copy(update={"training": profile.training.model_copy(
        update={"models": {"hms_no_message_passing": profile.training.models["hms_no_message_passing"]}})})
    with pytest.raises(CorruptFileError, match=r"hms_no_message_passing\.files\.json is missing"):
        load_records(only_killed)
    with pytest.raises(CorruptFileError, match=r"models/hms\.(json|pt)"):
        search_shards(profile)
    with pytest.raises(CorruptFileError, match="text_glove"):
        cached_text_vectors(root / "features" / "text_glove.npz", "glove")
    with pytest.raises(FileNotFoundError, match="episodes.parquet"):
        read_index(profile)
    with pytest.raises(CorruptFileError, match="shard-"):
        load_episodes(profile)
    from hms.episodes.replay import resolve_recording

    with pytest.raises(CorruptFileError, match=flipped_rrd.name):
        resolve_recording(profile, str(flipped_rrd))  # replay never opens a damaged recording
    resolve_recording(profile, str(rrds[1]))  # an intact one opens
    from pipeline.cli import main

    assert main(["tables", "--profile", "ci", "--table", "1"]) == 2
    err = capsys.readouterr().err
    assert "table1.md is corrupt" in err and len(err.strip().splitlines()) == 1, err

    proc = _plain_rerun(root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not differences(untouched, run_contents(root)), differences(untouched, run_contents(root))[:20]
    assert not any(_checks(root).values())
    # trained again: exactly the three damaged models; the recordings of unchanged episodes kept
    stats = {p.stem.removesuffix(".stats"): json.loads(p.read_text()) for p in (root / "models").glob("*.stats.json")}
    old = {p.stem.removesuffix(".stats"): json.loads(p.read_text())
           for p in (runs_dir / "ci" / "models").glob("*.stats.json")}
    retrained = sorted(n for n in stats if stats[n]["run_id"] != old[n]["run_id"])
    assert retrained == ["hms", "hms_context_vector", "hms_no_message_passing", "hms_no_object_image"], retrained
    assert (root / "models" / "hms_no_message_passing.stats.json").exists()
    rewritten = [p for p in rrds if p.stat().st_mtime_ns != mtimes[p]]
    assert rewritten == [flipped_rrd], rewritten


def test_a_deleted_feature_cache_is_named_and_made_again_though_no_model_trains(faulty_run, runs_dir):
    from hms.contents import differences, run_contents
    from hms.learning.stage import check_models, train_profile_models
    from hms.profiles import load_profile

    root = faulty_run
    pooled = next((root / "features").glob("pooled_*.npz"))
    pooled.unlink()
    profile = load_profile("ci")
    assert any(f"{pooled} is missing" in p for p in check_models(profile)[0])
    assert all(r.reused for r in train_profile_models(profile))
    assert pooled.exists() and not check_models(profile)[0]
    a = run_contents(runs_dir / "ci")
    b = run_contents(root)
    assert not [k for k in differences(a, b) if k.startswith(("features/", "models/"))]


def test_a_damaged_resume_state_is_not_used(tmp_path):
    import torch

    from hms.learning.config import ModelConfig, TrainConfig
    from hms.learning.data import DatasetInfo
    from hms.learning.train import load_resume_state, save_resume_state

    cfg, tc, info = ModelConfig(), TrainConfig(epochs=2, batches_per_epoch=2), DatasetInfo("ci", "abc")
    path = tmp_path / "m.resume.pt"
    save_resume_state(path, {"step": 2, "w": torch.arange(1000.0)}, cfg, tc, info)
    assert load_resume_state(path, cfg, tc, info)["step"] == 2
    _flip(path, 0.6)  # inside the tensor's bytes: torch.load would read it without complaint
    assert torch.load(path, weights_only=True)["step"] == 2
    assert load_resume_state(path, cfg, tc, info) is None
