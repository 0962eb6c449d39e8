"""Episode logs on the ci run: MCAP and RRD read back by second readers, Table II recounted from
the MCAP files alone, the index, and replay refusing paths outside runs/."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest


@pytest.fixture(scope="module")
def index(ci_run, ci_profile):
    from hms.episodes.index import read_index

    return read_index(ci_profile)


def test_every_ci_episode_is_logged_and_indexed(index, ci_profile):
    from hms.search.evaluate import load_episodes, plan_pairs

    episodes = load_episodes(ci_profile)
    assert len(index) == len(episodes) == len(plan_pairs(ci_profile).pairs) * episodes["house"].nunique()
    assert index["logged"].all()  # ci logs every pair (search.log_pairs unset)
    assert (index["mcap_bytes"] > 0).all() and "rrd_bytes" not in index  # not reproducible: not indexed
    assert index["episode"].is_unique


def test_table2_recounted_from_the_mcap_files_alone(index, ci_profile, runs_dir):
    """Each pair's mean actions in Table II equals the mean count of /hms/action records in its
    episodes' MCAP files, read with the mcap package (not the SDK that wrote them)."""
    import pandas as pd

    from hms.episodes.mcap_log import read_actions

    counted = []
    for r in index.to_dict("records"):
        actions = read_actions(runs_dir / "ci" / r["mcap"])
        assert [a["step"] for a in actions] == list(range(1, len(actions) + 1))
        assert actions[-1]["found"] == r["found"]
        counted.append({"row": r["row"], "column": r["column"], "actions": len(actions)})
    means = pd.DataFrame(counted).groupby(["row", "column"])["actions"].mean()
    table = pd.read_csv(runs_dir / "ci" / "tables" / "table2.csv").set_index(["row", "column"])["mean_actions"]
    assert len(table) == len(means)
    for key, value in means.items():
        assert table[key] == pytest.approx(value), key


def test_mcap_uses_foxglove_schemas_and_named_json_schemas(index, runs_dir):
    from mcap.reader import make_reader

    r = index[(index["row"] == "hms") & (index["column"] == "hms")].iloc[0]
    with open(runs_dir / "ci" / r["mcap"], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert by_topic["/shelf/image"].name == "foxglove.CompressedImage"
        assert by_topic["/shelf/detections"].name == "foxglove.ImageAnnotations"
        assert by_topic["/log"].name == "foxglove.Log"
        for topic, name in (("/hms/action", "hms.Action"), ("/hms/scores", "hms.NodeScores"),
                            ("/hms/graph", "hms.SceneGraph"), ("/hms/episode", "hms.Episode")):
            assert by_topic[topic].name == name and by_topic[topic].encoding == "jsonschema"
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
        scores = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/hms/scores"])]
    assert len(scores) == r["actions"]
    assert all(set(s["places"]) and all(0.0 <= v <= 1.0 for v in s["places"].values()) for s in scores)
    from hms.episodes.mcap_log import read_actions

    counts = summary.statistics.channel_message_counts
    image_channel = next(c.id for c in summary.channels.values() if c.topic == "/shelf/image")
    shows = sum(1 for a in read_actions(runs_dir / "ci" / r["mcap"]) if a["kind"] in ("look_shelf", "remove_object"))
    assert counts[image_channel] == shows  # every look and removal shows the shelf, nothing else does


def test_mcap_bytes_are_reproducible(index, ci_profile, runs_dir, tmp_path):
    """The same episode written twice gives the same MCAP bytes (a synthetic clock)."""
    import numpy as np
    import torch

    from hms.episodes.mcap_log import write_mcap
    from hms.episodes.timeline import EpisodeRecorder
    from hms.learning.data import load_split
    from hms.search.env import HouseData, SearchEnv
    from hms.search.evaluate import _resources, plan_pairs
    from hms.search.policies import EpisodePolicies
    from hms.search.procedure import run_search

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as an evaluation shard runs
    plan = plan_pairs(ci_profile)
    res = _resources(ci_profile.source, tuple(plan.models()), tuple(plan.encoders(ci_profile)), ())
    house = load_split(runs_dir / "ci" / "dataset", "test")[0]
    data = HouseData(house, runs_dir / "ci" / "dataset")
    ri, ci = plan.rows.index("hms"), plan.columns.index("hms")
    env = SearchEnv(data)
    pol = EpisodePolicies("hms", "hms", env, res, np.random.default_rng([ci_profile.search.seed, house.index, ri, ci]))
    rec = EpisodeRecorder(data, pol, ci_profile.search.log_jpeg_quality)
    env.listeners.append(rec.on_action)
    run_search(env, pol, ci_profile.search.initial_threshold, ci_profile.search.max_actions,
               lambda e, s, d, sc: rec.on_view(e, s, d, sc))
    torch.set_num_threads(threads)
    write_mcap(rec.timeline, tmp_path / "again.mcap")
    stored = runs_dir / "ci" / index[index["episode"] == f"{house.id}__hms__hms"].iloc[0]["mcap"]
    assert (tmp_path / "again.mcap").read_bytes() == stored.read_bytes()


def test_rrd_files_verify_and_read_back(index, runs_dir):
    import numpy as np
    import rerun.chunk as rc

    from hms.episodes.rerun_log import AGENT_RGB
    from hms.search.figures import score_colour

    from hms.episodes.replay import rerun_executable

    r = index[(index["row"] == "hms") & (index["column"] == "hms")].iloc[0]
    path = runs_dir / "ci" / r["rrd"]
    proc = subprocess.run([rerun_executable(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    reader = rc.RrdReader(str(path))
    assert [s.recording_id for s in reader.recordings()] == [r["episode"]]
    assert reader.blueprints(), "no blueprint stored"
    chunks = list(reader.stream())
    entities = {str(c.entity_path) for c in chunks}
    assert {"/graph", "/shelf/image", "/shelf/detections", "/actions"} <= entities
    assert any(e.startswith("/scores/") for e in entities)
    assert sum(c.num_rows for c in chunks if str(c.entity_path) == "/actions") == r["actions"]
    # the scene graph drawn where tree_positions puts it, every node in a place of its own, and the
    # recording opened paused: either alone left Rerun's web viewer repainting all the time
    nodes = [b for b in (c.to_record_batch() for c in chunks if str(c.entity_path) == "/graph")
             if "GraphNodes:node_ids" in b.schema.names]
    assert nodes and all("GraphNodes:positions" in b.schema.names for b in nodes), [b.schema.names for b in nodes]
    ids, xy = nodes[0].column("GraphNodes:node_ids")[0].as_py(), nodes[0].column("GraphNodes:positions")[0].as_py()
    assert len(xy) == len(ids) > 10 and len({tuple(p) for p in xy}) == len(ids)
    # the agent's place in its own colour (Rerun's colours: 0xRRGGBBAA), off the score scale
    agent = int.from_bytes(bytes([*AGENT_RGB, 255]), "big")
    assert any(agent in row for b in nodes for row in b.column("GraphNodes:colors").to_pylist())
    assert AGENT_RGB not in {score_colour(s) for s in np.linspace(0, 1, 201)}
    panel = [b for b in (c.to_record_batch() for c in reader.stream(store=reader.blueprints()[0]))
             if "TimePanelBlueprint:play_state" in b.schema.names]
    assert [b.column("TimePanelBlueprint:play_state")[0].as_py() for b in panel] == [[1]]  # rerun's PlayState.Paused


def test_each_step_of_a_recording_shows_that_steps_state(tmp_path):
    """The recording is written entity by entity as columns (``write_rrd``): at every step the
    viewer must still show that step's actions, shelf image, boxes (cleared where the step has
    none), target box and node colours, as when each step was logged on its own."""
    from hms.episodes.rerun_log import AGENT_RGB, shown_at_each_step, write_rrd
    from hms.episodes.timeline import Detection, Step, Timeline
    from hms.search.env import Action

    places = [("r0", "kitchen", 0, None), ("r0/c0", "cabinet", 1, "r0"), ("r0/c0/s0", "shelf", 2, "r0/c0")]
    tl = Timeline("h", "o1", "a red box", "r0/c0/s0", "hms", "hms", places, (100, 50),
                  target_extent={"r0/c0/s0": (0.5, 0.5, 0.2, 0.4)})
    two = [Detection("o1", "box", (0.2, 0.4, 0.1, 0.2)), Detection("o2", "cup", (0.6, 0.5, 0.2, 0.2))]
    tl.steps += [
        Step(1, Action(1, "enter_room", "r0", "kitchen", 0.9), "r0", None, None, ["r0"], {"r0": 0.9, "r0/c0": 0.4}),
        Step(2, Action(2, "look_shelf", "r0/c0/s0", "shelf", 0.7), "r0", "r0/c0", "r0/c0/s0", ["r0", "r0/c0"],
             {"r0": 0.9, "r0/c0": 0.4}, detections=two, object_scores={"o1": 0.25}, image=b"jpeg-1"),
        Step(3, Action(3, "remove_object", "o2", "cup", 0.5), "r0", "r0/c0", "r0/c0/s0", ["r0", "r0/c0"],
             {"r0": 0.9, "r0/c0": 0.4}, detections=[], image=b"jpeg-2"),
        Step(4, Action(4, "look_shelf", "r0/c0/s0", "shelf", None), "r0", "r0/c0", "r0/c0/s0", ["r0", "r0/c0"],
             {"r0": 0.9, "r0/c0": 0.4}, detections=two[:1], object_scores={"o1": 0.5}, found=True),
    ]
    path = write_rrd(tl, tmp_path / "ep.rrd")
    agent = int.from_bytes(bytes([*AGENT_RGB, 255]), "big")
    shown = shown_at_each_step(path)
    assert sorted(shown) == [1, 2, 3, 4]  # the steps with rows (step 0: nothing logged yet)
    s = [shown.get(k, {}) for k in range(5)]
    assert [x.get(("/actions", "TextLog:text")) for x in s] == [
        None, ["1: enter_room r0 [kitchen] (score 0.900)"], ["2: look_shelf r0/c0/s0 [shelf] (score 0.700)"],
        ["3: remove_object o2 [cup] (score 0.500)"], ["4: look_shelf r0/c0/s0 [shelf] -> target found"]]
    assert [x.get(("/shelf/image", "EncodedImage:blob")) for x in s] == [None, None, [list(b"jpeg-1")],
                                                                         [list(b"jpeg-2")], [list(b"jpeg-2")]]
    boxes = [x.get(("/shelf/detections", "Boxes2D:centers")) for x in s]
    assert boxes == [None, None, [[20.0, 20.0], [60.0, 25.0]], None, [[20.0, 20.0]]]
    assert s[2]["/shelf/detections", "Boxes2D:half_sizes"] == [[5.0, 5.0], [10.0, 5.0]]
    assert s[2]["/shelf/detections", "Boxes2D:labels"] == ["box 0.25", "cup"]
    assert s[4]["/shelf/detections", "Boxes2D:labels"] == ["box 0.50"]
    target = [x.get(("/shelf/target", "Boxes2D:centers")) for x in s]
    assert target == [None, None, [[50.0, 25.0]], [[50.0, 25.0]], None]  # found at step 4: no target box
    assert s[2]["/shelf/target", "Boxes2D:labels"] == ["target: a red box"]
    ids = s[1]["/graph", "GraphNodes:node_ids"]
    assert ids == ["house", "r0", "r0/c0", "r0/c0/s0"]
    colours = [x.get(("/graph", "GraphNodes:colors")) for x in s]
    assert colours[1][1] == agent and colours[1][2] != agent  # in the room, not yet at the cabinet
    assert colours[2][1:] == [agent] * 3 and colours[4] == colours[2]
    assert s[2]["/graph", "GraphNodes:radii"] == [12.0, 10.0, 10.0, 10.0]


def test_the_scene_graph_is_drawn_as_a_tree():
    """Levels left to right, a row per leaf in the order given, each parent level with the middle
    of its children; a place named before its parent, or a room with nothing in it, still gets
    its own spot."""
    from hms.episodes.rerun_log import COLUMN_PX, ROW_PX, tree_positions

    places = [("r0", "kitchen", 0, None), ("r0/c0", "fridge", 1, "r0"), ("r0/c0/s0", "shelf", 2, "r0/c0"),
              ("r0/c0/s1", "shelf", 2, "r0/c0"), ("r1/c1/s2", "shelf", 2, "r1/c1"), ("r1", "garage", 0, None),
              ("r1/c1", "shelves", 1, "r1"), ("r2", "closet", 0, None)]
    at = tree_positions(places)
    assert set(at) == {"house", *(k for k, *_ in places)}
    assert {k: x for k, (x, _) in at.items()} == {"house": 0, "r0": COLUMN_PX, "r1": COLUMN_PX, "r2": COLUMN_PX,
                                                  "r0/c0": 2 * COLUMN_PX, "r1/c1": 2 * COLUMN_PX, "r0/c0/s0": 3 * COLUMN_PX,
                                                  "r0/c0/s1": 3 * COLUMN_PX, "r1/c1/s2": 3 * COLUMN_PX}
    row = {k: y / ROW_PX for k, (_, y) in at.items()}
    assert (row["r0/c0/s0"], row["r0/c0/s1"], row["r1/c1/s2"], row["r2"]) == (0, 1, 2, 3)  # the leaves, in order
    assert row["r0/c0"] == row["r0"] == 0.5 and row["r1/c1"] == row["r1"] == 2 and row["house"] == (0.5 + 3) / 2
    assert len(set(at.values())) == len(at)


def test_replay_resolves_ids_and_refuses_paths_outside_runs(index, ci_profile, runs_dir, tmp_path):
    from hms.core.errors import ConfigError
    from hms.episodes.replay import resolve_recording

    r = index.iloc[0]
    assert resolve_recording(ci_profile, r["episode"]) == (runs_dir / "ci" / r["rrd"]).resolve()
    outside = tmp_path / "elsewhere.rrd"
    shutil.copy(runs_dir / "ci" / r["rrd"], outside)
    for bad in (str(outside), str(runs_dir / "ci" / ".." / ".." / outside.name), "../" * 12 + "etc/passwd.rrd"):
        with pytest.raises(ConfigError, match="not inside the runs directory"):
            resolve_recording(ci_profile, bad)
    link = runs_dir / "ci" / "search" / "link.rrd"
    link.symlink_to(outside)
    try:
        with pytest.raises(ConfigError, match="not inside the runs directory"):
            resolve_recording(ci_profile, str(link))
    finally:
        link.unlink()
    with pytest.raises(ConfigError, match="not in ci's index"):
        resolve_recording(ci_profile, "test_99999__hms__hms")


def test_replay_cli_refuses_outside_path_with_one_line(index, runs_dir, tmp_path):
    import os

    outside = tmp_path / "x.rrd"
    outside.write_bytes(b"RRF2")
    env = dict(os.environ, HMS_RUNS=str(runs_dir))
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "replay", "--profile", "ci", "--web", str(outside)],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "not inside the runs directory" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_the_web_replay_serves_the_recording_to_its_viewer_and_nothing_else(tmp_path):
    """The web viewer's recording comes over plain HTTP from ``hms replay`` itself: that one file,
    its bytes, readable by the viewer's page only (the CORS header names its origin, no other);
    any other path 404; a taken port is a ConfigError naming --rrd-port."""
    import socket
    import urllib.error
    import urllib.request

    from hms.core.errors import ConfigError
    from hms.episodes.replay import serve_recording

    rec = tmp_path / "test_00000" / "hms hms.rrd"  # a space in the name: quoted in its URL
    rec.parent.mkdir()
    rec.write_bytes(b"RRF2" + bytes(range(256)) * 50)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server, url = serve_recording(rec, port, 9191)
    try:
        assert url == f"http://127.0.0.1:{port}/hms%20hms.rrd"

        def get(u, origin=None, method="GET"):
            req = urllib.request.Request(u, method=method, headers={"Origin": origin} if origin else {})
            with urllib.request.urlopen(req, timeout=10) as r:
                return r.read(), r.headers

        body, headers = get(url, "http://127.0.0.1:9191")
        assert body == rec.read_bytes() and headers["Access-Control-Allow-Origin"] == "http://127.0.0.1:9191"
        body, headers = get(url, "http://127.0.0.1:9192")  # another page: its browser refuses it the bytes
        assert "Access-Control-Allow-Origin" not in headers
        body, headers = get(url, method="HEAD")
        assert body == b"" and int(headers["Content-Length"]) == rec.stat().st_size
        for other in ("/", "/x.rrd", "/../hms%20hms.rrd", "/test_00000/hms%20hms.rrd", "/hms%20hms.mcap"):
            with pytest.raises(urllib.error.HTTPError) as e:
                get(f"http://127.0.0.1:{port}{other}")
            assert e.value.code == 404, other
        with pytest.raises(ConfigError, match=f"--rrd-port {port}: cannot serve the recording there"):
            serve_recording(rec, port, 9191)  # the port is taken (by the first)
    finally:
        server.shutdown()
        server.server_close()


def test_replay_cli_names_a_taken_or_shared_port_with_one_line(index, runs_dir, capsys, monkeypatch):
    import socket

    import pipeline.cli
    from pipeline.cli import main

    monkeypatch.setenv("HMS_RUNS", str(runs_dir))
    monkeypatch.setattr(pipeline.cli, "_serve", lambda *a, **k: pytest.fail("the viewer was started"))
    episode = str(index[index["logged"]].iloc[0]["episode"])
    with socket.socket() as taken, socket.socket() as free:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        free.bind(("127.0.0.1", 0))
        port, web = taken.getsockname()[1], free.getsockname()[1]
        free.close()  # the viewer's port, free
        assert main(["replay", "--profile", "ci", "--web", episode, "--port", str(web), "--rrd-port", str(port)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--rrd-port {port}: cannot serve the recording there" in err[0], err
    assert main(["replay", "--profile", "ci", "--web", episode, "--port", "9300", "--rrd-port", "9300"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--rrd-port 9300: the web viewer's --port" in err[0], err


def test_episodes_cli_lists_pairs(index, runs_dir, capsys, monkeypatch):
    from pipeline.cli import main

    monkeypatch.setenv("HMS_RUNS", str(runs_dir))
    assert main(["episodes", "--profile", "ci", "--pair", "hms x hms"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1 + int(((index["row"] == "hms") & (index["column"] == "hms")).sum())
    assert all("__hms__hms" in line for line in out[1:])
    assert main(["episodes", "--profile", "ci", "--pair", "nope x nope"]) == 2


def test_a_truncated_episode_file_is_named_and_its_shard_regenerated(ci_run, ci_profile, runs_dir, tmp_path,
                                                                    monkeypatch):
    from hms.core.shards import verify_shards
    from hms.search.evaluate import run_evaluation, search_shards
    from tests.conftest import copy_tree

    runs = tmp_path / "runs"
    copy_tree(runs_dir / "ci", runs / "ci")
    monkeypatch.setenv("HMS_RUNS", str(runs))
    victim = sorted((runs / "ci" / "search" / "episodes").rglob("*.mcap"))[0]
    whole = victim.read_bytes()
    victim.write_bytes(whole[: len(whole) // 2])
    problems, _ = verify_shards(search_shards(ci_profile), "rerun")
    assert len(problems) == 1 and str(victim) in problems[0] and "corrupt" in problems[0]
    result = run_evaluation(ci_profile)
    assert result.ran == ["search/test/00000"]
    assert victim.read_bytes() == whole and not verify_shards(search_shards(ci_profile), "rerun")[0]
