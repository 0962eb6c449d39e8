"""``hms``: the command line of the HMS pipeline.

    hms run --profile quick                      materialise every asset (through Dagster)
    hms run --profile ci --select storage_layouts+   one asset and what depends on it
    hms dev                                       the Dagster UI on http://127.0.0.1:3000
    hms profiles                                  list and validate the run profiles
    hms objects --profile ci [--json]             list the object library
    hms show-shelf --profile ci --house test_00000    a PNG of a shelf with detections and the target

Runs go through the Dagster instance of the repository's ``dagster.yaml`` (storage under
``runs/dagster``), so they show up in ``hms dev``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from hms.config import ConfigError, available_profiles, load_profile
from hms.paths import repo_root


def _instance():
    from dagster import DagsterInstance

    root = repo_root()
    os.environ.setdefault("DAGSTER_HOME", str(root))
    os.chdir(root)  # dagster.yaml's storage paths are relative to the repository root
    return DagsterInstance.from_config(str(root))


def cmd_run(args) -> int:
    from dagster import materialize

    from pipeline.definitions import ALL_ASSETS, ALL_CHECKS
    from pipeline.resources import HMSProfile

    profile = load_profile(args.profile)  # validate before any work starts
    if args.select:
        from dagster import AssetSelection
        from dagster._core.errors import DagsterError

        from pipeline.definitions import defs

        try:
            AssetSelection.from_string(args.select).resolve(defs.resolve_asset_graph())
        except (DagsterError, Exception) as e:
            names = ", ".join(a.key.to_user_string() for a in ALL_ASSETS)
            raise ConfigError(f"--select {args.select!r}: not a valid asset selection ({e}); assets: {names}") from None
    os.environ["HMS_PROGRESS_BAR"] = "0" if args.no_progress else "1"
    log_level = args.log_level or ("INFO" if args.no_progress else "WARNING")
    selection = args.select  # None: everything
    print(f"hms run: profile {profile.name} ({profile.source}), selection {selection or 'all assets'}", file=sys.stderr)
    result = materialize(
        [*ALL_ASSETS, *ALL_CHECKS],
        selection=selection,
        instance=_instance(),
        resources={"hms": HMSProfile(profile=profile.source)},
        run_config={"loggers": {"console": {"config": {"log_level": log_level}}}},
        raise_on_error=False,
        tags={"hms/profile": profile.name},
    )
    checks = [e.event_specific_data for e in result.all_events if e.event_type_value == "ASSET_CHECK_EVALUATION"]
    for e in result.all_events:
        if e.event_type_value == "ASSET_MATERIALIZATION":
            m = e.event_specific_data.materialization
            brief = {k: v.value for k, v in m.metadata.items()
                     if isinstance(v.value, (int, float)) or (isinstance(v.value, str) and len(v.value) < 60 and k != "path")}
            print(f"materialised {m.asset_key.to_user_string()}: " + ", ".join(f"{k}={v}" for k, v in brief.items()),
                  file=sys.stderr)
    for ev in checks:
        print(f"check {ev.asset_check_key.asset_key.to_user_string()}:{ev.asset_check_key.name}: "
              f"{'passed' if ev.passed else 'FAILED'}", file=sys.stderr)
    failed_checks = [ev for ev in checks if not ev.passed]
    for ev in failed_checks:
        md = ev.metadata.get("first_problems")
        if md is not None:
            print(md.value, file=sys.stderr)
    if not result.success:
        for e in result.all_events:
            if e.is_failure and e.event_specific_data is not None and getattr(e.event_specific_data, "error", None):
                err = e.event_specific_data.error
                cause = err
                while cause.cause is not None:
                    cause = cause.cause
                print(f"error in {e.step_key}: {cause.message.strip()}", file=sys.stderr)
        print(f"hms run: FAILED (run {result.run_id}, see `hms dev` for the logs)", file=sys.stderr)
        return 1
    if failed_checks:
        print(f"hms run: assets materialised but {len(failed_checks)} check(s) failed", file=sys.stderr)
        return 1
    print(f"hms run: done, outputs in runs/{profile.name}/ (run {result.run_id})", file=sys.stderr)
    return 0


def cmd_dev(args) -> int:
    root = repo_root()
    env = dict(os.environ, DAGSTER_HOME=str(root))
    if args.profile:
        env["HMS_PROFILE"] = args.profile
    cmd = [sys.executable, "-m", "dagster", "dev", "-h", "127.0.0.1", "-p", str(args.port)]
    print(f"hms dev: Dagster UI on http://127.0.0.1:{args.port} (Ctrl-C or SIGTERM stops it)", file=sys.stderr)
    # a job started in the background inherits an ignored SIGINT: restore the default handlers in
    # the child (dagster dev shuts down on SIGINT) and forward SIGINT/SIGTERM from this process
    proc = subprocess.Popen(cmd, cwd=root, env=env, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    def forward(signum, frame):
        proc.send_signal(signal.SIGINT)

    signal.signal(signal.SIGINT, forward)
    signal.signal(signal.SIGTERM, forward)
    return proc.wait()


def cmd_profiles(args) -> int:
    bad = 0
    for name in available_profiles():
        try:
            p = load_profile(name)
            print(f"{name:8s} {p.generation.train_graphs:5d} train / {p.generation.test_graphs:4d} test graphs, "
                  f"objects: {p.objects.source:10s} {p.description}")
        except ConfigError as e:
            bad += 1
            print(f"{name:8s} INVALID: {e}")
    return 1 if bad else 0


def cmd_objects(args) -> int:
    from hms.objects.build import load_library

    profile = load_profile(args.profile)
    lib = load_library(profile)
    rows = [
        {"id": m.id, "category": m.category, "description": m.description, "source": m.source,
         "licence": m.licence, "status": "imported", "procedural": m.procedural, "variant_of": m.variant_of}
        for m in sorted(lib.models, key=lambda m: (m.category, m.id))
    ] + [{"id": k, "category": None, "description": None, "source": None, "licence": None, "status": f"skipped: {why}"}
         for k, why in sorted(lib.skipped.items())]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    if args.markdown:
        print(_objects_markdown(lib))
        return 0
    for r in rows:
        print(f"{r['id']:28s} {str(r['category']):14s} {str(r['source']):11s} {r['status']:9s} {r['description']}")
    print(f"{len(lib)} models in {len(lib.by_category())} categories, {len(lib.skipped)} skipped ({lib.root})")
    return 0


def cmd_show_shelf(args) -> int:
    from hms.dataset import draw_detections, load_shelf_layers, shelf_view
    from hms.generation import load_dataset
    from hms.paths import profile_dir

    profile = load_profile(args.profile)
    split = "test" if args.house.startswith("test") else "train"
    houses = {h.id: h for h in load_dataset(profile, split)}
    if args.house not in houses:
        raise ConfigError(f"no house {args.house!r} in the {split} split of profile {profile.name} "
                          f"(have {', '.join(sorted(houses)[:5])}, ...)")
    house = houses[args.house]
    target = house.target or (house.candidate_targets[0] if house.candidate_targets else None)
    shelves = {s.id: (c, s) for c, s in house.shelves()}
    if args.shelf:
        if args.shelf not in shelves:
            raise ConfigError(f"house {house.id} has no shelf {args.shelf!r} (has {', '.join(shelves)})")
        c, shelf = shelves[args.shelf]
    else:
        c, shelf = next(((c, s) for c, s in shelves.values() if any(o.id == target for o in s.objects)),
                        next(iter(shelves.values())))
    layers, _ = load_shelf_layers(profile_dir(profile.name) / shelf.render["layers"])
    removed = frozenset(x for x in (args.remove or "").split(",") if x)
    unknown = removed - set(layers.objects)
    if unknown:
        raise ConfigError(f"--remove: shelf {shelf.id} has no object(s) {sorted(unknown)}")
    view = shelf_view(profile, layers)
    labels = {o.id: o.class_label for o in shelf.objects}
    shown = target if any(o.id == target for o in shelf.objects) else None
    img = draw_detections(layers, view, labels, removed=removed, target=shown, scale=args.scale)
    out = Path(args.out or f"{house.id}_{shelf.id}.png")
    import io

    from hms.io import atomic_write_bytes

    buf = io.BytesIO()
    img.save(buf, format="PNG")
    atomic_write_bytes(out, buf.getvalue())
    print(f"{out}: {house.id} {c.label} ({c.prior}, {c.variant}) {shelf.slot}, {len(shelf.objects)} objects, "
          f"{len(view.detected(removed))} detected" + (f", target {shown} ({next(o.description for o in shelf.objects if o.id == shown)})"
                                                       if shown else ""))
    return 0


def _objects_markdown(lib) -> str:
    """docs/OBJECTS.md: every model with its source and licence, by category."""
    from collections import Counter

    from hms.objects.catalogue import load_sources

    sources = load_sources()
    models = sorted(lib.models, key=lambda m: (m.category, m.procedural, m.id))
    distinct = Counter(m.category for m in models if m.variant_of is None)
    real = Counter(m.category for m in models if m.variant_of is None and not m.procedural)
    out = ["# Object library", "",
           "Generated by `hms objects --profile quick --markdown` from `assets/objects/catalogue.csv` and the "
           "installed sources. Meshes are never copied into this repository; the import step reads them from the "
           "installed packages. Sizes are after normalisation (metres in the library, cm here). Visual meshes "
           "above `objects.max_visual_faces` triangles (4000) are decimated on import with their texture kept; "
           "a model the decimation would crumple keeps more (docs/BENCHMARKS.md).", "",
           f"{len(models)} models, {sum(distinct.values())} distinct (variants are recoloured or rescaled copies), "
           f"{sum(1 for m in models if m.procedural)} procedural; {len(lib.skipped)} skipped: "
           + (", ".join(f"`{k}` ({v})" for k, v in sorted(lib.skipped.items())) or "none") + ".", "",
           "## Sources and licences", "", "| source | install | licence |", "| --- | --- | --- |"]
    for name, spec in sources.items():
        lic = spec["licence"]
        if spec.get("archive_licences"):
            lic = "; ".join(f"{a}: {b}" for a, b in spec["archive_licences"].items())
        out.append(f"| {name} | `{spec['install']}` | {lic} |" if spec["install"] else f"| {name} | built in | {lic} |")
    out += ["", "## Per category", "", "| category | distinct | real | procedural fill |", "| --- | ---: | ---: | ---: |"]
    for c in sorted(distinct):
        out.append(f"| {c} | {distinct[c]} | {real[c]} | {distinct[c] - real[c]} |")
    out += ["", "## Models", "", "| id | category | description | source | size (cm) | licence | credit | notes |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    import re

    for m in models:
        size = " x ".join(f"{100 * v:.0f}" for v in m.extents)
        tag = "procedural" if m.procedural else (f"variant of `{m.variant_of}`" if m.variant_of else "")
        if "PROXY" in m.notes:
            tag = (tag + "; " if tag else "") + "proxy"
        credit = re.search(r"catalog id \S+ \('([^']+)', ([^)]+)\)", m.notes)
        credit = f"'{credit.group(1)}' by {credit.group(2)}" if credit else ""
        out.append(f"| `{m.id}` | {m.category} | {m.description} | {m.source} | {size} | {m.licence} | {credit} | {tag} |")
    return "\n".join(out)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hms", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="materialise assets for a profile through Dagster")
    r.add_argument("--profile", default="quick", help="profile name (%s) or a YAML path; default quick" % ", ".join(available_profiles()))
    r.add_argument("--select", default=None,
                   help="Dagster asset selection, e.g. 'storage_layouts', 'object_library+' (default: all)")
    r.add_argument("--log-level", default=None, choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                   help="Dagster console log level (default WARNING with progress bars, INFO without); "
                   "the run's full log is in the Dagster UI either way")
    r.add_argument("--no-progress", action="store_true", help="no progress bars (log lines only)")
    r.set_defaults(fn=cmd_run)

    d = sub.add_parser("dev", help="start the Dagster UI (127.0.0.1) on this repository's instance")
    d.add_argument("--port", type=int, default=3000)
    d.add_argument("--profile", default=None, help="profile the UI materialises with (default $HMS_PROFILE or quick)")
    d.set_defaults(fn=cmd_dev)

    p = sub.add_parser("profiles", help="list and validate the run profiles in assets/profiles/")
    p.set_defaults(fn=cmd_profiles)

    o = sub.add_parser("objects", help="list the object library of a profile")
    o.add_argument("--profile", default="quick")
    o.add_argument("--json", action="store_true", help="print a JSON list (keys id, category, description, source, status, ...)")
    o.add_argument("--markdown", action="store_true", help="print docs/OBJECTS.md (models, sources, licences)")
    o.set_defaults(fn=cmd_objects)
    sh = sub.add_parser("show-shelf", help="write a PNG of a shelf as the agent sees it (detections boxed, target marked)")
    sh.add_argument("--profile", default="quick")
    sh.add_argument("--house", required=True, help="house id, e.g. test_00000 (see runs/<profile>/dataset/index.json)")
    sh.add_argument("--shelf", default=None, help="shelf id (default: the shelf holding the target)")
    sh.add_argument("--remove", default=None, help="comma-separated object ids to remove first, e.g. o3,o7")
    sh.add_argument("--scale", type=int, default=2, help="upscaling of the image")
    sh.add_argument("--out", default=None, help="output PNG (default <house>_<shelf>.png)")
    sh.set_defaults(fn=cmd_show_shelf)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except (ConfigError, FileNotFoundError, ValueError) as e:  # bad config, missing or corrupt files
        print(f"hms: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
