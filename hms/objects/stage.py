"""Build the object library of a profile from its configured source."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from hms.core.config import Profile
from hms.core.errors import ConfigError
from hms.core.io import atomic_write_text, read_json
from hms.core.shards import FILES, Shard, run_shards
from hms.objects.library import ObjectLibrary, ObjectModel
from hms.world.priors import load_categories

#: the library stage's own files in objects/<source>/: a shard per category, a folder per model
MODEL_FILES = ("[a-z]*.json", "*/*.obj", "*/*.mtl", "*/*.png")


def build_library(profile: Profile, progress: Callable[[int, int], None] | None = None) -> ObjectLibrary:
    """Write the library under ``runs/<profile>/objects/``; reuse it when its inputs are unchanged."""
    root = profile.paths.objects
    import hms
    from hms.core.paths import assets_dir
    from hms.core.shards import file_digest

    digest = profile.digest("objects", "seed") + "|" + hms.__version__ + "|" + file_digest(assets_dir() / "categories.yaml")[:16]
    if profile.objects.source == "catalogue":
        from hms.objects.catalogue import CATALOGUE, SOURCES

        digest += "|" + file_digest(assets_dir() / CATALOGUE)[:16] + file_digest(assets_dir() / SOURCES)[:16]
    stamp = root / "library.digest"
    if stamp.exists() and (root / ObjectLibrary.FILE).exists() and stamp.read_text() == _stamp(digest, root):
        lib = ObjectLibrary.load(root)
        if not library_file_problems(profile, lib):  # every shard's files as written
            return lib
    stamp.unlink(missing_ok=True)  # an interrupted rebuild must not leave a stamp that claims it is done
    categories = load_categories()
    if profile.objects.source == "procedural":
        shards = [
            Shard("objects", cat, 0, root / "procedural" / f"{cat}.json", (assets_dir() / "categories.yaml",),
                  profile.digest("objects", "seed"), profile.source)
            for cat in sorted(categories)
        ]
        run_shards(shards, _procedural_worker, profile.worker_count(), (lambda d, t, m: progress(d, t)) if progress else None,
                   prune=MODEL_FILES, temp_dirs=True)
        models = [ObjectModel.from_dict(m) for s in shards for m in read_json(s.output)["models"]]
        lib = ObjectLibrary(root=root, models=models)
    else:
        from hms.objects.catalogue import CATALOGUE, SOURCES, load_catalogue, load_sources, require_sources

        entries = load_catalogue()
        sources = load_sources()
        unknown = sorted({e.category for e in entries} - set(categories))
        if unknown:
            raise ConfigError(f"object catalogue: unknown categor(y/ies) {unknown} (see assets/categories.yaml)")
        require_sources(sorted({e.source for e in entries}), sources)
        shards = [
            Shard("objects", cat, 0, root / "catalogue" / f"{cat}.json",
                  (assets_dir() / CATALOGUE, assets_dir() / SOURCES, assets_dir() / "categories.yaml"),
                  profile.digest("objects", "seed"), profile.source)
            for cat in sorted({e.category for e in entries})
        ]
        run_shards(shards, _catalogue_worker, profile.worker_count(), (lambda d, t, m: progress(d, t)) if progress else None,
                   prune=MODEL_FILES, temp_dirs=True)
        models, skipped = [], {}
        for s in shards:
            data = read_json(s.output)
            models += [ObjectModel.from_dict(m) for m in data["models"]]
            skipped.update(data["skipped"])
        lib = ObjectLibrary(root=root, models=models, skipped=skipped)
        from hms.objects.sheets import write_contact_sheets

        write_contact_sheets(lib)
    lib.save()
    atomic_write_text(stamp, _stamp(digest, root))
    return lib


def _stamp(digest: str, root: Path) -> str:
    """The library's stamp: its inputs' digest, then ``<file>=<sha256>`` of ``library.json`` and
    of every contact sheet (``sheets/<category>.png``) as written; those files belong to no
    shard, so the stamp is their record."""
    from hms.core.shards import file_digest

    files = [ObjectLibrary.FILE, *sorted(f"sheets/{p.name}" for p in (root / "sheets").glob("*.png"))]
    return "|".join([digest, *(f"{f}={file_digest(root / f) if (root / f).exists() else '-'}" for f in files)])


def _stamped_files(stamp_text: str) -> dict[str, str]:
    """``{file: sha256}`` recorded in a stamp."""
    return dict(part.split("=", 1) for part in stamp_text.split("|") if "=" in part)


def library_shard_outputs(profile: Profile, lib: ObjectLibrary) -> list[Path]:
    """The shard files of a built library: one per category of its models (and skipped ones)."""
    root = profile.paths.objects
    cats = {m.category for m in lib.models}
    return [root / profile.objects.source / f"{c}.json" for c in sorted(cats)]


def library_file_problems(profile: Profile, lib: ObjectLibrary | None = None, hint: str = "") -> list[str]:
    """Every file of the library against its shards' records and its stamp (all files)."""
    from hms.core.shards import verify_record

    root = profile.paths.objects
    tail = f": {hint}" if hint else ""
    try:
        lib = lib or ObjectLibrary.load(root)
    except (OSError, ValueError, KeyError, TypeError):
        return [f"{root / ObjectLibrary.FILE} is missing or corrupt{tail}"]
    from hms.core.shards import file_digest

    problems = []
    stamp = root / "library.digest"
    recorded = _stamped_files(stamp.read_text()) if stamp.exists() else {}
    if ObjectLibrary.FILE not in recorded:
        problems.append(f"{stamp} is missing or corrupt{tail}")
    for rel, sha in recorded.items():
        path = root / rel
        if not path.exists():
            problems.append(f"{path} is missing{tail}")
        elif file_digest(path) != sha:
            problems.append(f"{path} differs from the library that was built{tail}" if rel == ObjectLibrary.FILE
                            else f"{path} is corrupt (sha256 differs from {stamp.name}){tail}")
    for out in library_shard_outputs(profile, lib):
        problems += [f"{p}{tail}" for p in verify_record(out)]
    return problems


def _procedural_worker(shard: Shard) -> dict:
    """One category's procedural models (a shard of the library build)."""
    from dataclasses import asdict

    from hms.core.config import read_profile
    from hms.objects.procedural import generate_model
    from hms.world.scene_graph import dumps

    profile = read_profile(shard.profile_ref)
    root = profile.paths.objects
    label = load_categories()[shard.split]
    models = [generate_model(shard.split, i, profile.seed, root, label) for i in range(profile.objects.variants_per_category)]
    meta = {"stage": "objects", "category": shard.split, "input_digest": shard.input_digest()}
    atomic_write_text(shard.output, dumps({"meta": meta, "models": [asdict(m) for m in models]}, indent=None))
    return {"models": len(models), FILES: _model_files(root, models)}


def _catalogue_worker(shard: Shard) -> dict:
    """One category of the real-mesh catalogue (a shard of the library build)."""
    from dataclasses import asdict

    from hms.core.config import read_profile
    from hms.objects.catalogue import import_entry, load_catalogue, load_sources
    from hms.world.scene_graph import dumps

    profile = read_profile(shard.profile_ref)
    root = profile.paths.objects
    label = load_categories()[shard.split]
    sources = load_sources()
    models, skipped = [], {}
    for e in load_catalogue():
        if e.category != shard.split:
            continue
        try:
            models.append(import_entry(e, root, sources, label, profile.seed, profile.objects.max_visual_faces))
        except ConfigError:
            raise
        except Exception as err:  # an unreadable mesh
            if not e.optional:
                raise ValueError(f"object {e.id} ({e.source}: {e.locator}) cannot be imported: {err}; "
                                 "fix it or mark it optional in assets/objects/catalogue.csv") from err
            skipped[e.id] = f"{type(err).__name__}: {err}"
    meta = {"stage": "objects", "category": shard.split, "input_digest": shard.input_digest()}
    atomic_write_text(shard.output, dumps({"meta": meta, "models": [asdict(m) for m in models], "skipped": skipped},
                                          indent=None))
    return {"models": len(models), "skipped": len(skipped), FILES: _model_files(root, models)}


def _model_files(root: Path, models) -> list[Path]:
    """Every file in the folders of the models' meshes (meshes, materials, textures)."""
    folders = {(root / m.visual_mesh).parent for m in models} | {(root / m.collision_mesh).parent for m in models}
    return sorted(f for d in folders for f in d.iterdir() if f.is_file())


def load_library(profile: Profile) -> ObjectLibrary:
    root = profile.paths.objects
    if not (root / ObjectLibrary.FILE).exists():
        raise FileNotFoundError(
            f"no object library at {root}: materialise the object_library asset first "
            f"(hms run --profile {profile.name} --select object_library)"
        )
    return ObjectLibrary.load(root)
