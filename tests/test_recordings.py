"""Recordings open in the viewers labs use, as they are: the JSON channels in the form the
Foxglove/Lichtblick JSON-schema parser reads, Foxglove's types in protobuf decoded with the
official definitions and by Rerun, times on the epoch, the configuration as TOML, and a file
a crash left unfinished recovered into a complete indexed one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel

from core.params import Manipulator
from drivers.config import load_config
from recordings.channels import ChannelSpec, json_channel
from recordings.metrics import table2_metrics
from recordings.reader import read_session
from recordings.recover import RecoverError, is_finished, recover
from recordings.viewer_schema import points_from_objects, points_to_objects, viewer_schema
from recordings.writer import SessionRecorder
from server.channels import CHANNELS
from server.messages import FbgRaw, Telemetry
from tests.test_cli import run
from tests.viewer_checks import node_check, official_decode, rerun_entities

FOXGLOVE_TOPICS = {"/scene", "/tip", "/log", "/backbone/measured"}


def _walk(node: Any, path: Any = "") -> Any:
    if isinstance(node, dict):
        yield path, node
        for k, v in node.items():
            yield from _walk(v, f"{path}/{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _walk(v, f"{path}[{i}]")


# --- schemas the viewers read ----------------------------------------------------------------
def test_telemetry_schema_is_plain_for_the_viewers() -> None:
    s = viewer_schema(Telemetry.model_json_schema(), ["measured_xz", "model_xz"])
    for path, node in _walk(s):
        assert "anyOf" not in node and "$ref" not in node, path
        if node.get("type") == "array":
            assert node["items"]["type"] != "array", path
    assert set(s["properties"]) == set(Telemetry.model_fields)  # nothing lost
    assert s["properties"]["measured_xz"]["items"]["properties"].keys() == {"x", "z"}
    assert s["properties"]["obstacle_distance_mm"]["type"] == "number"  # was X | None
    raw = viewer_schema(FbgRaw.model_json_schema())  # $ref to FbgSample inlined
    assert raw["properties"]["samples"]["items"]["properties"]["wavelengths_nm"]["type"] == "array"


def test_a_schema_viewers_cannot_read_is_refused_naming_the_field() -> None:
    class Bad(BaseModel):
        grid: list[list[float]]

    with pytest.raises(ValueError, match="/grid: an array's items"):
        viewer_schema(Bad.model_json_schema())

    class Either(BaseModel):
        v: int | str

    with pytest.raises(ValueError, match="/v: a field must have one type"):
        viewer_schema(Either.model_json_schema())
    with pytest.raises(ValueError, match="nope: not a field"):
        viewer_schema(Telemetry.model_json_schema(), ["nope"])


def test_backbone_points_round_trip() -> None:
    m = {"measured_xz": [[1.0, 2.0], [3.0, 4.5]], "model_xz": None, "tick": 3}
    rec = points_to_objects(dict(m), ["measured_xz", "model_xz"])
    assert rec["measured_xz"] == [{"x": 1.0, "z": 2.0}, {"x": 3.0, "z": 4.5}]
    assert points_from_objects(rec, ["measured_xz", "model_xz"]) == m


def _raw_json_channel(schema: dict[str, Any]) -> ChannelSpec:
    """A JSON channel that bypasses the checks of :func:`json_channel` (as the old writer)."""
    from recordings.jsonenc import json_bytes

    return ChannelSpec(
        "tendril.Old", "jsonschema", json.dumps(schema).encode(), "json", lambda m, t: json_bytes(m)
    )


def test_the_viewer_check_rejects_what_the_viewers_reject(tmp_path: Path) -> None:
    """The checker can fail: the two channel faults Lichtblick reported on the old files, a
    null value, an undeclared field, and a file without its index."""
    f = tmp_path / "old.mcap"
    channels = {
        "/optional": _raw_json_channel(Telemetry.model_json_schema()),  # anyOf, no type
        "/nested": _raw_json_channel(
            {"type": "object", "properties": {"w": {"type": "array", "items": {"type": "array"}}}}
        ),
        "/plain": json_channel(
            "tendril.P", {"type": "object", "properties": {"a": {"type": "number"}}}
        ),
    }
    rec = SessionRecorder(f, channels, {})
    rec.put("/plain", time.monotonic_ns(), {"a": None})
    rec.put("/plain", time.monotonic_ns(), {"a": 1.0, "b": 2})
    rec.finish("completed")
    r = node_check(f)
    assert not r["ok"]
    assert "measured_xz: unsupported type undefined" in r["channels"]["/optional"]["errors"]
    assert r["channels"]["/nested"]["errors"] == ['w: unsupported type "array" for array item']
    plain = " ".join(r["channels"]["/plain"]["errors"])
    assert "/a: null is not number" in plain and "/b: not declared" in plain
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(f.read_bytes()[:-200])  # summary and footer cut off
    r = node_check(torn)
    assert not r["ok"] and r["error"].startswith("not an indexed MCAP file")


# --- a headless experiment -------------------------------------------------------------------
@pytest.fixture(scope="module")
def experiment_file(tmp_path_factory: pytest.TempPathFactory) -> Any:
    f = tmp_path_factory.mktemp("exp") / "case1.mcap"
    started = time.time_ns()
    run("experiment", "case1", "--mode", "cl", "--record", str(f))
    return f, started


def test_headless_experiment_opens_in_every_viewer(experiment_file: Any, tmp_path: Path) -> None:
    f, started_ns = experiment_file
    r = node_check(f)
    assert r["ok"], r
    assert set(r["channels"]) == set(CHANNELS)  # the console's channels, every one
    for topic in ("/loop/tick", "/loop/stats", "/events", "/log", "/scene", "/tip"):
        assert r["channels"][topic]["messages"] > 0, topic
    # the timeline is the epoch's, anchored at the run's start
    first = r["first_log_time_ns"]
    assert started_ns - 1e9 <= first <= time.time_ns()
    assert datetime.fromtimestamp(first / 1e9, UTC).year == datetime.now(UTC).year
    # Foxglove's channels parse with the official classes; their stamps are their log times
    msgs = official_decode(f)
    assert set(msgs) == FOXGLOVE_TOPICS
    for log_ns, m in msgs["/tip"]:
        assert m.timestamp.ToNanoseconds() == log_ns
        assert (m.parent_frame_id, m.child_frame_id) == ("base", "tip")
    for log_ns, m in msgs["/scene"]:
        assert {e.id for e in m.entities} >= {"measured", "obstacles", "reference"}
        assert all(e.timestamp.ToNanoseconds() == log_ns for e in m.entities)
    cloud = msgs["/backbone/measured"][-1][1]
    assert len(cloud.data) == 12 * len(
        read_session(f).topic("/scene")[-1]["entities"][0]["lines"][0]["points"]
    )
    # Rerun makes its own types of them (not raw blobs)
    ents = rerun_entities(f, tmp_path)
    assert "Transform3D:translation" in ents["/tip"]
    assert "Points3D:positions" in ents["/backbone/measured"]
    assert "TextLog:text" in ents["/log"]
    assert "/scene" in ents


def test_experiment_file_carries_its_configuration_as_toml(
    experiment_file: Any, tmp_path: Path, manip: Manipulator
) -> None:
    f, _ = experiment_file
    s = read_session(f)
    text = s.attachments["config.toml"].decode()
    tomllib.loads(text)  # real TOML
    (tmp_path / "config.toml").write_text(text)
    loaded, _devices = load_config(tmp_path / "config.toml")
    from core.scenario import load_scenario

    assert loaded == load_scenario("case1", manip).manipulator(manip)  # the run's, whole
    meta = s.metadata["session"]
    assert meta["exit_status"] == "completed"
    assert meta["commit"] == _checkout_commit(), meta["commit"]
    assert meta["numpy"] and meta["mcap"] and meta["foxglove-schemas-protobuf"]
    assert int(meta["epoch_offset_ns"]) > 1.7e18  # sim time 0 is the run's wall-clock start


# --- the writer's clock ----------------------------------------------------------------------
def test_log_times_are_monotonic_stamps_on_the_epoch(tmp_path: Path) -> None:
    f = tmp_path / "t.mcap"
    ch = {"/x": json_channel("t.X", {"type": "object", "properties": {"k": {"type": "integer"}}})}
    rec = SessionRecorder(f, ch, {})
    stamps = [time.monotonic_ns() + k * 1_000_000 for k in range(5)]
    for k, t in enumerate(stamps):
        rec.put("/x", t, {"k": k})
    rec.finish("completed")
    s = read_session(f)
    offset = int(s.metadata["session"]["epoch_offset_ns"])
    assert abs(offset - (time.time_ns() - time.monotonic_ns())) < 5e8
    assert [t for t, _ in s.messages["/x"]] == [t + offset for t in stamps]


# --- a crash and its recovery ----------------------------------------------------------------
_RECORD_FOREVER = """
import sys, time
from pathlib import Path
from recordings.foxglove import Scene
from recordings.writer import SessionRecorder
from server.channels import CHANNELS
rec = SessionRecorder(Path(sys.argv[1]), CHANNELS, {"uid": "crash", "plan": '{"trajectory": 1}'},
                      flush_s=0.2)
k = 0
while True:
    t = time.monotonic_ns()
    snap = {"tick": k, "stamp_ns": t, "state": "running", "reason": "", "mode": "cl",
            "t_run_s": k / 1000, "period_ms": 1.0,
            "exec_ms": {"read": 0.1, "sense": 0.1, "control": 0.1, "write": 0.1},
            "overruns": 0, "fbg_age_ms": 1.0, "pull_in_mm": [0.0, 0.0], "insertion_mm": 0.0,
            "feedback_mm": [], "tension_feedback_N": [],
            "measured_xz": [[0.0, float(i)] for i in range(40)], "tip_mm": [0.0, 39.0]}
    rec.put("/loop/tick", t, snap)
    rec.put("/loop/stats", t, snap)
    if k % 30 == 0:
        rec.put("/scene", t, Scene(snap["measured_xz"], None, [((5.0, 20.0), 2.0)], [0.0, 39.0]))
        rec.put("/tip", t, snap["tip_mm"])
        rec.put("/backbone/measured", t, snap["measured_xz"])
    if k == 1500:
        rec.put("/events", t, {"kind": "state", "message": "half", "severity": "info",
                               "stamp_ns": t})
        rec.put("/log", t, {"kind": "state", "message": "half", "severity": "info"})
        print("ready", flush=True)
    k += 1
    time.sleep(0.0005)
"""


def _crashed_file(path: Path) -> None:
    p = subprocess.Popen(
        [sys.executable, "-c", _RECORD_FOREVER, str(path)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).parent.parent,
    )
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        time.sleep(0.7)  # a flush or two after the event
    finally:
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)


def test_a_crashed_file_is_finished_by_tendril_recover(tmp_path: Path) -> None:
    f = tmp_path / "crash.mcap"
    _crashed_file(f)
    before = read_session(f)
    assert not before.complete and not is_finished(f)
    assert not node_check(f)["ok"]  # what Lichtblick refused
    ticks_before = before.messages["/loop/tick"]
    out = json.loads(run("recover", str(f), "--json").stdout)
    assert out["recovered"] and is_finished(f)
    r = node_check(f)
    assert r["ok"], r
    after = read_session(f)
    assert after.complete
    assert after.messages["/loop/tick"] == ticks_before  # every whole message, unchanged
    meta = after.metadata["session"]
    assert meta["exit_status"] == "crashed" and meta["plan"] == '{"trajectory": 1}'
    last = datetime.fromisoformat(meta["stop_time"]).timestamp()
    assert last == pytest.approx(ticks_before[-1][0] / 1e9, abs=1e-3)
    assert {e["message"] for e in after.topic("/events")} == {"half"}
    assert set(official_decode(f)) == FOXGLOVE_TOPICS
    assert "Transform3D:translation" in rerun_entities(f, tmp_path)["/tip"]
    # a second recover leaves the finished file exactly as it is
    data = f.read_bytes()
    assert not json.loads(run("recover", str(f), "--json").stdout)["recovered"]
    assert f.read_bytes() == data


def test_recover_leaves_a_file_it_cannot_recover_untouched(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    with pytest.raises(RecoverError, match="not a Tendril session"):
        recover(junk)
    assert junk.read_bytes() == b"\x89MCAP0\r\n" + b"\x00" * 40
    assert [p.name for p in tmp_path.iterdir()] == ["junk.mcap"]  # no temporary left
    p = run("recover", str(junk), check=False)
    assert p.returncode == 2 and "not a Tendril session" in p.stderr


def test_every_tick_row_is_recorded_and_a_gap_is_counted_in_the_metadata(tmp_path: Path) -> None:
    """Above 100 Hz the session gets every tick's StatsRow apart from the decimated snapshots;
    a tick that never reached the server (the loop's pipe full) is counted, not silent."""
    from server.rt.protocol import LoopState, PhaseTimes, StatsRow
    from server.sessions import SessionStore

    store = SessionStore(tmp_path, lambda *a, **k: None)
    uid = store.start({"operator": "t"}, lambda uid: [])

    def row(k: int) -> StatsRow:
        ex = PhaseTimes(read=0.1, sense=0.1, control=0.1, write=0.1)
        return {
            "tick": k,
            "stamp_ns": 1_000_000_000 + k * 1_000_000,
            "period_ms": 1.0,
            "exec_ms": ex,
            "overruns": 0,
            "fbg_age_ms": 1.0,
            "state": LoopState.RUNNING,
            "mode": "cl",
            "t_run_s": k / 1000,
            "reference_mm": [0.0, 160.0],
            "measured_tip_mm": [0.1, 160.0],
            "dropped_messages": 3 if k > 20 else 0,
        }

    store.record_stats([row(k) for k in range(20)])
    store.record_stats([row(k) for k in range(27, 40)])  # 7 ticks lost on the way
    store.finish("completed", "")
    s = read_session(tmp_path / f"{uid}.mcap", topics={"/loop/stats"})
    assert [m["tick"] for m in s.topic("/loop/stats")] == [*range(20), *range(27, 40)]
    meta = s.metadata["session"]
    assert (meta["ticks_recorded"], meta["ticks_missing"]) == ("33", "7")
    assert meta["loop_messages_dropped"] == "3"
    m = table2_metrics(s.topic("/loop/stats"))  # Table II from the full-rate rows
    assert m["running_ticks"] == 33 and m["max_error_mm"] == pytest.approx(0.1)


def _checkout_commit() -> str:
    """What the metadata must say: this checkout's HEAD (``+dirty`` with uncommitted changes
    to tracked files), or ``unknown`` where there is no git or no repository."""
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True
        )
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
        )
    except OSError:
        return "unknown"
    if head.returncode != 0 or len(head.stdout.strip()) != 40:
        return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
