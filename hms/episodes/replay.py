"""Opening a logged episode in the Rerun viewer.

An episode is named by its id (``test_00003__hms__hms``, the index's ``episode`` column) or by
the path of its ``.rrd``; either must resolve to a file inside the runs directory (``runs/`` or
``HMS_RUNS``): a path elsewhere, through ``..`` or a symbolic link, is refused, and so is a
recording whose bytes differ from those its search shard's record lists. The viewer is the
``rerun`` executable of the installed ``rerun-sdk``, so its version is the SDK's.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

from hms.core.config import Profile
from hms.core.errors import ConfigError
from hms.core.paths import runs_dir


def resolve_recording(profile: Profile, episode: str) -> Path:
    """The ``.rrd`` of ``episode`` (an id or a path), refused unless inside the runs directory."""
    from hms.episodes.index import read_index

    root = runs_dir().resolve()
    if episode.endswith(".rrd") or os.sep in episode or "/" in episode:
        path = Path(episode)
        path = (path if path.is_absolute() else Path.cwd() / path).resolve()
        if not path.is_relative_to(root):
            raise ConfigError(f"{episode}: not inside the runs directory {root}; replay only opens episode logs "
                              "the pipeline wrote (name the episode by its id, see `hms episodes`)")
        ids = f"`hms episodes --profile {profile.name} --logged` lists the episode ids"
        if path.is_dir():
            found = sorted(path.rglob("*.rrd"))
            inside = (f"; it holds {len(found)} recording(s), e.g. {found[0].relative_to(path)}" if found
                      else "; it holds no .rrd recording")
            raise ConfigError(f"{episode}: is a folder, not an episode: give an episode id or the path of one "
                              f"episode's .rrd file{inside} ({ids})")
        if path.exists() and path.suffix != ".rrd":
            raise ConfigError(f"{episode}: not a Rerun recording (.rrd): give an episode id or the path of its .rrd "
                              f"file, which lies beside the episode's .mcap ({ids})")
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist: give an episode id or the path of an existing .rrd ({ids})")
        return _verified(profile, path)
    df = read_index(profile)
    hit = df[df["episode"] == episode]
    if hit.empty:
        raise ConfigError(f"episode {episode!r}: not in {profile.name}'s index (ids are <house>__<row>__<column>; "
                          f"`hms episodes --profile {profile.name}` lists them)")
    row = hit.iloc[0]
    if not row["logged"]:
        raise ConfigError(f"episode {episode!r} was not logged: search.log_pairs limits the logs to "
                          f"{', '.join(profile.search.log_pairs or []) or 'none'}; add its pair and rerun search_episodes")
    path = (profile.paths.root / row["rrd"]).resolve()
    if not path.is_relative_to(root) or not path.is_file():
        raise FileNotFoundError(f"{path}: the episode's recording is missing; rerun search_episodes to rewrite it")
    return _verified(profile, path)


def _verified(profile: Profile, path: Path) -> Path:
    """``path``, refused (CorruptFileError) if a search shard's record of ``profile`` lists it
    with other bytes than it has now (a recording damaged since it was written)."""
    import json

    from hms.core.shards import CorruptFileError, file_digest

    search = (profile.paths.search).resolve()
    if not path.is_relative_to(search):
        return path  # another profile's recording: its own records are not read here
    rel = path.relative_to(search).as_posix()
    for record in sorted(search.glob("shard-*.files.json")):
        try:
            want = json.loads(record.read_text())["files"].get(rel)
        except (OSError, ValueError, KeyError, AttributeError):
            continue
        if want is not None and want != file_digest(path):
            raise CorruptFileError(f"{path} is corrupt (its bytes differ from those {record.name} lists): rerun "
                                   f"search_episodes (hms run --profile {profile.name} --select search_episodes) "
                                   "to write it again")
    return path


def rerun_executable() -> str:
    """The ``rerun`` CLI installed with the SDK (beside this Python), else the one on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    if beside.exists():
        return str(beside)
    found = shutil.which("rerun")
    if not found:
        raise ConfigError("the rerun viewer is not installed: run `pip install rerun-sdk` (make setup installs it)")
    return found


def viewer_command(path: Path, web: bool, web_port: int = 9090, grpc_port: int = 9876) -> list[str]:
    """The command that opens ``path``: the native viewer, or the web viewer served on 127.0.0.1."""
    exe = rerun_executable()
    if web:
        return [exe, "--serve-web", str(path), "--bind", "127.0.0.1", "--web-viewer-port", str(web_port),
                "--port", str(grpc_port)]
    return [exe, str(path)]


def web_url(web_port: int, grpc_port: int) -> str:
    return f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
