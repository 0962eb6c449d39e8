"""Opening a logged episode in the Rerun viewer.

An episode is named by its id (``test_00003__hms__hms``, the index's ``episode`` column) or by
the path of its ``.rrd``; either must resolve to a file inside the runs directory (``runs/`` or
``HMS_RUNS``): a path elsewhere, through ``..`` or a symbolic link, is refused, and so is a
recording whose bytes differ from those its search shard's record lists. The viewer is the
``rerun`` executable of the installed ``rerun-sdk``, so its version is the SDK's.

The web viewer (``--web``) is Rerun's, served on 127.0.0.1 by ``rerun --serve-web``; the
recording itself comes to it over plain HTTP from ``hms replay``'s own process
(:func:`serve_recording`), one file and nothing else. Why not Rerun's gRPC proxy, which
``rerun --serve-web FILE`` starts: it kept a core busy for as long as a viewer was connected.
Measured with a headless Chromium on the ci episode (Rerun 0.41.0, this 2-core VM, 2026-12-22):
``hms replay``'s processes took 18.3-18.5 CPU s in 20 s through the proxy, 0.03-0.07 with the
file over HTTP (docs/BENCHMARKS.md, "The replay's recording over HTTP").
"""

from __future__ import annotations

import os
import shutil
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import quote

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


def viewer_command(source: Path | str, web: bool, web_port: int = 9090) -> list[str]:
    """The command that opens ``source``: the native viewer on a path, or Rerun's web viewer
    served on 127.0.0.1 for a recording's URL (:func:`serve_recording`): with a URL it loads
    directly, ``rerun --serve-web`` hosts the viewer only, no gRPC server."""
    exe = rerun_executable()
    if web:
        return [exe, "--serve-web", str(source), "--bind", "127.0.0.1", "--web-viewer-port", str(web_port)]
    return [exe, str(source)]


def web_url(web_port: int, recording_url: str) -> str:
    """The address to open: Rerun's web viewer, told to load ``recording_url``."""
    return f"http://127.0.0.1:{web_port}/?url={quote(recording_url, safe='')}"


def serve_recording(path: Path, port: int, viewer_port: int) -> tuple[ThreadingHTTPServer, str]:
    """Serve the one file ``path`` at ``http://127.0.0.1:<port>/<its name>``, in a thread of this
    process, for the web viewer of ``viewer_port`` (its origin is the one allowed to read it:
    a page of another origin gets the bytes refused by its browser). Any other path is 404.
    Returns the server (``shutdown()`` stops it) and the file's URL."""
    name, origins = quote(path.name), {f"http://127.0.0.1:{viewer_port}", f"http://localhost:{viewer_port}"}

    class Recording(BaseHTTPRequestHandler):
        def _head(self) -> bool:
            if self.path.split("?", 1)[0] != f"/{name}":
                self.send_error(404, "only the episode's recording is served here")
                return False
            self.send_response(200)
            self.send_header("Content-Type", "application/octet-stream")
            self.send_header("Content-Length", str(path.stat().st_size))
            self.send_header("Cache-Control", "no-store")
            origin = self.headers.get("Origin")
            if origin in origins:
                self.send_header("Access-Control-Allow-Origin", origin)
            self.end_headers()
            return True

        def do_HEAD(self):  # noqa: N802 (http.server's names)
            self._head()

        def do_GET(self):  # noqa: N802
            if self._head():
                with path.open("rb") as f:
                    shutil.copyfileobj(f, self.wfile)

        def log_message(self, format, *args):  # the viewer's requests are not the user's news
            pass

    try:
        server = ThreadingHTTPServer(("127.0.0.1", port), Recording)
    except OSError as e:
        raise ConfigError(f"--rrd-port {port}: cannot serve the recording there ({e.strerror}); "
                          "choose a free port with --rrd-port") from None
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, name="hms-replay-recording", daemon=True).start()
    return server, f"http://127.0.0.1:{port}/{name}"
