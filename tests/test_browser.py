"""Browser checks (issue 12, item 6): the Dagster UI, Rerun's web viewer and MLflow, looked at the way
a person sees them, in headless Chromium (Debian's ``chromium``; every test skips without it).

The page is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``, standard
library only): the checks wait for what they look for instead of a fixed time budget, and can
click (the tables sit behind "[Show Markdown]" in the metadata of ``paper_tables``). Every server
binds 127.0.0.1 on a free port, runs in its own process group and is killed in a ``finally``.
Screenshots go to ``<HMS_RUNS>/ci/screenshots/`` of a copy of the session's ci run, for a person to
look at (the path is printed). About 1 min together on 2 cores.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from contextlib import contextmanager
from pathlib import Path

import pytest

from tests.conftest import copy_tree

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium")
#: the groups of the asset graph, one per stage of the pipeline
STAGE_GROUPS = ("objects", "layouts", "physics", "renders", "dataset", "training", "search", "tables")

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary on PATH: install Debian's chromium "
                                                "(apt-get install chromium; make test does it as root)"),
]


# --- headless Chromium over the DevTools protocol ---------------------------------------------

class Chromium:
    """One headless Chromium with one page, driven over ``--remote-debugging-pipe`` (fd 3 in, fd 4 out,
    NUL-separated JSON)."""

    FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync")

    def __init__(self, user_data_dir: Path, width: int = 1400, height: int = 900, extra: tuple[str, ...] = ()):
        to_r, to_w = os.pipe()
        from_r, from_w = os.pipe()
        # above 4, so that the child's dup2 onto 3 and 4 cannot clobber one with the other
        child_r, child_w = (fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in (to_r, from_w))
        os.close(to_r)
        os.close(from_w)

        def fds():  # in the child: the pipe ends on 3 and 4 (dup2 leaves them inheritable)
            os.dup2(child_r, 3)
            os.dup2(child_w, 4)

        args = [CHROMIUM, *self.FLAGS, *extra, f"--user-data-dir={user_data_dir}", f"--window-size={width},{height}",
                "--remote-debugging-pipe", "about:blank"]
        # close_fds=False: Python's own descriptors are not inheritable; only 0-4 reach Chromium
        self.proc = subprocess.Popen(args, preexec_fn=fds, close_fds=False, start_new_session=True,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(child_r)
        os.close(child_w)
        self._w, self._r, self._buf, self._id = to_w, from_r, b"", 0
        self.console: list[str] = []  # console errors and uncaught exceptions of the page
        try:
            target = self.call("Target.createTarget", url="about:blank")["targetId"]
            self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
            for domain in ("Page", "Runtime"):
                self.call(f"{domain}.enable", page=True)
            self.call("Emulation.setDeviceMetricsOverride", page=True, width=width, height=height,
                      deviceScaleFactor=1, mobile=False)
        except BaseException:
            self.close()
            raise

    def _event(self, m: dict) -> None:
        p = m.get("params", {})
        if m.get("method") == "Runtime.consoleAPICalled" and p.get("type") == "error":
            self.console.append(" ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
        elif m.get("method") == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            self.console.append(d.get("exception", {}).get("description") or d.get("text", ""))

    def call(self, method: str, page: bool = False, timeout: float = 60, **params):
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if page:
            msg["sessionId"] = self.session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                m = json.loads(raw)
                if m.get("id") == self._id:
                    if "error" in m:
                        raise RuntimeError(f"{method}: {m['error']}")
                    return m.get("result", {})
                self._event(m)
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"chromium did not answer {method} in {timeout:.0f} s")
            if select.select([self._r], [], [], left)[0]:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"chromium exited (status {self.proc.poll()}) during {method}")
                self._buf += chunk

    def goto(self, url: str, before_load: str | None = None) -> None:
        if before_load:
            self.call("Page.addScriptToEvaluateOnNewDocument", page=True, source=before_load)
        r = self.call("Page.navigate", page=True, url=url)
        assert not r.get("errorText"), f"{url}: {r['errorText']}"

    def js(self, expression: str, timeout: float = 60):
        r = self.call("Runtime.evaluate", page=True, timeout=timeout, expression=expression, returnByValue=True,
                      awaitPromise=True)
        if "exceptionDetails" in r:
            d = r["exceptionDetails"]
            raise RuntimeError(d.get("exception", {}).get("description") or d.get("text"))
        return r["result"].get("value")

    def text(self) -> str:
        return self.js("document.body ? document.body.innerText : ''") or ""

    def wait_for(self, expression: str, timeout: float = 60):
        """The first truthy value of ``expression``, polled; the last value when it never is."""
        deadline, value = time.monotonic() + timeout, None
        while time.monotonic() < deadline:
            try:
                value = self.js(expression)
            except RuntimeError:
                value = None  # the page is still loading
            if value:
                return value
            time.sleep(0.5)
        return value

    def wait_text(self, *needles: str, timeout: float = 60) -> str:
        """The page's text once it holds every needle (else the text after ``timeout``)."""
        deadline, text = time.monotonic() + timeout, ""
        while time.monotonic() < deadline:
            text = self.text()
            if all(n in text for n in needles):
                break
            time.sleep(0.5)
        return text

    def screenshot(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(self.call("Page.captureScreenshot", page=True, format="png")["data"]))
        print(f"screenshot: {path}")
        return path

    def close(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()
        for fd in (self._w, self._r):
            os.close(fd)


@pytest.fixture
def browser(tmp_path):
    b = Chromium(tmp_path / "chromium-profile", 1600, 1000)
    try:
        yield b
    finally:
        b.close()


# --- servers ------------------------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _get(url: str) -> tuple[int, bytes]:
    with urllib.request.urlopen(url, timeout=5) as r:
        return r.status, r.read()


@contextmanager
def serve(args: list[str], env: dict, ready_url: str, log: Path, timeout: float = 120):
    """Run ``hms ARGS`` in its own process group until ``ready_url`` answers 200; kill the group after."""
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", *args], env=env, cwd=REPO, stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + timeout
        while True:
            assert proc.poll() is None, f"hms {' '.join(args)} exited ({proc.returncode}):\n{log.read_text()[-3000:]}"
            try:
                if _get(ready_url)[0] == 200:
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline, f"{ready_url} did not answer in {timeout:.0f} s:\n{log.read_text()[-3000:]}"
            time.sleep(0.5)
        yield proc
    finally:
        for sig, wait in ((signal.SIGTERM, 15), (signal.SIGKILL, 15)):
            try:
                os.killpg(proc.pid, sig)  # the whole group: dagster dev's webserver, daemon and code server too
            except ProcessLookupError:
                break
            try:
                proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # whatever of the group outlived its leader
        except ProcessLookupError:
            pass
        proc.wait()


def _env(runs: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("HMS_DAGSTER_HOME", "DAGSTER_HOME")}
    return dict(env, HMS_RUNS=str(runs), RERUN_ANALYTICS="0", MLFLOW_ENABLE_TELEMETRY="false", DO_NOT_TRACK="true")


@pytest.fixture(scope="module")
def ci_copy(ci_run, runs_dir, tmp_path_factory) -> Path:
    """A copy of the session's ci run (a ``HMS_RUNS``), without its Dagster instance."""
    runs = tmp_path_factory.mktemp("browser_runs")
    for part in (runs_dir / "ci").iterdir():
        if part.is_dir() and part.name not in ("dagster", "screenshots"):
            copy_tree(part, runs / "ci" / part.name)
    return runs


@pytest.fixture(scope="module")
def ci_instance(ci_copy) -> Path:
    """The copy materialised through ``hms run`` into its persisted instance (runs/ci/dagster): every
    shard and model is reused (~15 s), and every asset of the graph has a materialisation to show."""
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", "--profile", "ci", "--no-progress"],
                          env=_env(ci_copy), cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return ci_copy


def _shots(runs: Path) -> Path:
    return runs / "ci" / "screenshots"


def _distinct_colours(png: Path) -> int:
    from PIL import Image

    with Image.open(png) as im:
        colours = im.convert("RGB").getcolors(1 << 24)
    return len(colours)


# --- a. the Dagster UI --------------------------------------------------------------------------

def _graph_url(port: int) -> str:
    # the graph with every group expanded (the UI's own query parameter, as its "Expand all groups" sets it)
    return f"http://127.0.0.1:{port}/asset-groups?expanded=" + ",".join(f"global@global:{g}" for g in STAGE_GROUPS)


#: clicks the "[Show Markdown]" link in the metadata row of a key (false when there is none)
_SHOW_MARKDOWN = """((key) => {
  const row = [...document.querySelectorAll('tr')].find(tr => tr.cells.length && tr.cells[0].innerText.trim() === key);
  const link = row && [...row.querySelectorAll('a')].find(a => a.textContent.trim() === '[Show Markdown]');
  if (!link) return false;
  link.click();
  return true;
})"""
_DIALOG = "[...document.querySelectorAll('[role=dialog]')].map(d => d.innerText).join('\\n')"


#: the background of each asset node of the (zoomed-out) graph: var(--color-background-green) when
#: materialised and up to date, grey before the status arrives or when never materialised
_NODE_STATUS = """(() => Object.fromEntries([...document.querySelectorAll('[class*=minimalAssetNodeBox]')]
  .map(n => [n.innerText.trim(), n.style.getPropertyValue('--minimal-bg').trim()])))()"""


def _markdown_cells(md: str) -> list[str]:
    """Every non-empty cell of the Markdown tables in ``md`` (headers included)."""
    return [c.strip() for line in md.splitlines()
            if line.startswith("|") and not re.fullmatch(r"[|\s:-]+", line)
            for c in line.strip().strip("|").split("|") if c.strip()]


def _check_graph(browser: Chromium, url: str, shots: Path) -> None:
    from pipeline.definitions import ALL_ASSETS

    groups = {a.group_names_by_key[k] for a in ALL_ASSETS for k in a.keys}
    assert groups == set(STAGE_GROUPS), groups  # a new stage needs its place in the check
    assets = sorted(k.to_user_string() for a in ALL_ASSETS for k in a.keys)
    browser.goto(url)
    text = browser.wait_text("Global asset lineage", *assets, timeout=90)
    assert "Global asset lineage" in text, text[:2000]
    # the graph itself (SVG), not only the groups' list beside it: one box per group, one node per asset
    shown = set(browser.js("[...document.querySelectorAll('svg foreignObject')]"
                           ".map(f => f.firstElementChild ? f.firstElementChild.innerText : '')"
                           ".flatMap(t => t.split('\\n')).map(s => s.trim())") or [])
    missing = [n for n in (*STAGE_GROUPS, *assets) if n not in shown]
    assert not missing, f"not in the asset graph: {missing}\n{text[:2000]}"
    # every node turns green (materialised, up to date) once the UI's live data arrives: none is
    # missing, failed or stale
    deadline, status = time.monotonic() + 60, {}
    while time.monotonic() < deadline:
        status = browser.js(_NODE_STATUS) or {}
        if sorted(status) == assets and all(v.endswith("green)") for v in status.values()):
            break
        time.sleep(0.5)
    assert sorted(status) == assets and all(v.endswith("green)") for v in status.values()), status
    browser.screenshot(shots / "asset_graph.png")


def _check_tables(browser: Chromium, url: str, runs: Path, shots: Path) -> None:
    tables = runs / "ci" / "tables"
    browser.goto(url)
    text = browser.wait_text("paper_tables", "table1", "table2", "[Show Markdown]", timeout=90)
    assert text.count("[Show Markdown]") >= 2, text[:3000]
    for key, needles, shot in (("table1", ("container % (95% CI)", "object % (95% CI)"), "paper_tables_table1.png"),
                               ("table2", ("container \\ object", "Table II"), "paper_tables.png")):
        assert browser.js(f"{_SHOW_MARKDOWN}({json.dumps(key)})"), f"no [Show Markdown] for {key} on {url}"
        # every cell of the table the run wrote (runs/ci/tables/) is in the dialog, once it has rendered
        # (the Markdown renderer loads after the dialog opens)
        expected = [*needles, *_markdown_cells((tables / f"{key}.md").read_text())]
        deadline, dialog = time.monotonic() + 30, ""
        while time.monotonic() < deadline:
            dialog = browser.js(_DIALOG) or ""
            if all(c in dialog for c in expected):
                break
            time.sleep(0.5)
        assert dialog.startswith(key), dialog[:500]
        missing = [c for c in expected if c not in dialog]
        assert not missing, (missing, dialog[:3000])
        browser.screenshot(shots / shot)
        browser.call("Input.dispatchKeyEvent", page=True, type="keyDown", key="Escape", code="Escape",
                     windowsVirtualKeyCode=27)
        assert browser.wait_for(f"!({_DIALOG})", timeout=10), "the dialog did not close"


def test_dagster_ui_shows_every_stage_and_both_tables(ci_instance, browser, tmp_path):
    runs, shots = ci_instance, _shots(ci_instance)
    port = _free_port()
    with serve(["dev", "--profile", "ci", "--port", str(port)], _env(runs), f"http://127.0.0.1:{port}/server_info",
               tmp_path / "dev.log"):
        _check_graph(browser, _graph_url(port), shots)
        _check_tables(browser, f"http://127.0.0.1:{port}/assets/paper_tables", runs, shots)
    assert not [e for e in browser.console if "GraphQL" in e], browser.console


# --- b. Rerun's web viewer ----------------------------------------------------------------------

#: keeps the viewer's WebHandle (a local of the page's script) in ``window.__rerun_handle``, so that
#: the check can ask the viewer what it shows (its Viewer Control state: recordings and views)
_KEEP_HANDLE = """(() => {
  const timer = setInterval(() => {
    let wb; try { wb = wasm_bindgen; } catch (e) { return; }
    if (!wb || !wb.WebHandle) return;
    const Base = wb.WebHandle;
    wb.WebHandle = class extends Base { constructor(o) { super(o); window.__rerun_handle = this; } };
    clearInterval(timer);
  }, 2);
})();"""
_VIEWER_STATE = """(() => { const h = window.__rerun_handle; if (!h) return null;
  const b = h.viewer_state(); let s = ''; for (const x of b) s += String.fromCharCode(x); return btoa(s); })()"""


def _proto_strings(data: bytes, depth: int = 0) -> list[str]:
    """The strings of an encoded protobuf message (the Viewer Control API's GetStateResponse),
    without its schema: a length-delimited field is a sub-message if it parses as one, else text."""
    out, i = [], 0

    def varint():
        nonlocal i
        shift = value = 0
        while True:
            if i >= len(data):
                raise ValueError("truncated")
            b = data[i]
            i += 1
            value |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return value

    while i < len(data):
        key = varint()
        kind = key & 7
        if key >> 3 == 0:
            raise ValueError("field 0")
        if kind == 0:
            varint()
        elif kind == 1:
            i += 8
        elif kind == 5:
            i += 4
        elif kind == 2:
            n = varint()
            chunk = data[i:i + n]
            if len(chunk) != n:
                raise ValueError("truncated")
            i += n
            try:
                if depth > 12 or not chunk:
                    raise ValueError
                out += _proto_strings(chunk, depth + 1)
            except ValueError:
                try:
                    out.append(chunk.decode("utf-8"))
                except UnicodeDecodeError:
                    pass
        else:
            raise ValueError(f"wire type {kind}")
    if i != len(data):
        raise ValueError("overrun")
    return out


def test_replay_web_viewer_loads_the_episode(ci_copy, ci_profile, browser, tmp_path, monkeypatch):
    import rerun.chunk as rc

    from hms.episodes.index import read_index

    runs, shots = ci_copy, _shots(ci_copy)
    monkeypatch.setenv("HMS_RUNS", str(runs))
    index = read_index(ci_profile)
    episode = index[(index["row"] == "hms") & (index["column"] == "hms") & index["logged"]].iloc[0]["episode"]
    episode_rrd = runs / "ci" / index.set_index("episode").loc[episode, "rrd"]
    port, rrd = _free_port(), _free_port()
    while rrd == port:
        rrd = _free_port()
    log = tmp_path / "replay.log"
    with serve(["replay", "--profile", "ci", "--web", episode, "--port", str(port), "--rrd-port", str(rrd)],
               _env(runs), f"http://127.0.0.1:{port}/", log):
        out = log.read_text()
        url = re.search(r"http://127\.0\.0\.1:\d+/\?url=(\S+)", out)
        served = f"http://127.0.0.1:{rrd}/{episode_rrd.name}"
        assert url and f":{port}/" in url[0] and urllib.parse.unquote(url[1]) == served, out[-2000:]
        # the episode's own bytes over plain HTTP, to the viewer's page only; no gRPC server (Rerun's
        # proxy kept a core busy while a viewer was connected: hms/episodes/replay.py)
        with urllib.request.urlopen(urllib.request.Request(served, headers={"Origin": f"http://127.0.0.1:{port}"}),
                                    timeout=10) as r:
            assert r.read() == episode_rrd.read_bytes()
            assert r.headers["Access-Control-Allow-Origin"] == f"http://127.0.0.1:{port}"
        assert "gRPC" not in out, out[-2000:]
        browser.goto(url[0], before_load=_KEEP_HANDLE)
        assert browser.wait_for("!!window.__rerun_handle", timeout=90), \
            f"the viewer never started: {browser.text()[:1000]} {browser.console[:5]}"
        # the viewer's own account of what it shows: the episode's recording and the blueprint's four views
        # (on a machine 3x slower than usual one evaluation took over 60 s while the viewer decoded the
        # recording: a slow answer is waited for up to the deadline, not taken for a failure)
        deadline, strings = time.monotonic() + 180, []
        while time.monotonic() < deadline:
            try:
                state = browser.js(_VIEWER_STATE, timeout=max(1.0, deadline - time.monotonic()))
            except TimeoutError:
                break
            strings = _proto_strings(base64.b64decode(state or ""))
            if any(episode in s for s in strings) and {"/graph", "/shelf", "/scores", "/actions"} <= set(strings):
                break
            time.sleep(1)
        assert any(f"recording_id={episode}" in s for s in strings), strings
        assert {"/graph", "/shelf", "/scores", "/actions"} <= set(strings), strings  # the views' origins
        assert {"Graph", "TimeSeries", "TextLog"} <= set(strings), strings
        assert not browser.js("window.__rerun_handle.has_panicked()"), browser.js("window.__rerun_handle.panic_message()")
        # the page's own error text (a crash, an unsupported browser, a failed load) stays hidden
        center = browser.js("(() => { const e = document.getElementById('center_text');"
                            " return e && e.classList.contains('visible') ? e.innerText : ''; })()")
        assert not center, center
        assert not [e for e in browser.console if re.search(r"panic|crash|failed to (load|connect)", e, re.I)], \
            browser.console
        # show the entity tree (the blueprint panel), give the images a moment to decode, then look
        browser.js("window.__rerun_handle.override_panel_state('blueprint', 'expanded')")
        shot, colours = shots / "replay.png", 0
        for _ in range(20):
            time.sleep(1)
            colours = _distinct_colours(browser.screenshot(shot))
            if colours > 1500:
                break
        assert colours > 1500, f"{shot}: {colours} colours, the canvas looks blank"
    # the recording served holds the episode's entities
    entities = {str(c.entity_path) for c in rc.RrdReader(str(episode_rrd)).stream()}
    assert {"/graph", "/shelf/image", "/shelf/detections", "/actions"} <= entities, sorted(entities)
    assert any(e.startswith("/scores/") for e in entities), sorted(entities)


# --- c. MLflow ----------------------------------------------------------------------------------

def test_mlflow_lists_the_training_runs(ci_copy, ci_profile, browser, tmp_path):
    runs, shots = ci_copy, _shots(ci_copy)
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    with serve(["mlflow", "--profile", "ci", "--port", str(port)], _env(runs), f"{base}/health", tmp_path / "mlflow.log"):
        req = urllib.request.Request(f"{base}/api/2.0/mlflow/experiments/search", method="POST",
                                     data=json.dumps({"max_results": 100}).encode(),
                                     headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=10) as r:
            experiments = json.load(r)["experiments"]
        exp = [e for e in experiments if e["name"] == "hms-ci"]
        assert exp, [e["name"] for e in experiments]
        browser.goto(f"{base}/#/experiments/{exp[0]['experiment_id']}/runs")
        names = list(ci_profile.training.models)
        text = browser.wait_text("Run Name", *names, timeout=90)
        missing = [n for n in names if not re.search(rf"(^|\s){re.escape(n)}(\s|$)", text)]
        assert not missing, f"runs not listed: {missing}\n{text[:3000]}"
        browser.screenshot(shots / "mlflow_runs.png")
