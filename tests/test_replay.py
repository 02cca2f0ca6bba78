"""Headless runs are recorded like console sessions, and `tendril replay` recomputes the
paper's Table II metrics from the file: they must equal the experiment's own summary."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from recordings.channels import json_channel
from recordings.reader import read_session
from server.channels import CHANNELS
from tests.test_cli import run


@pytest.mark.timeout(240)
def test_experiment_record_then_replay_gives_the_same_table_ii_row(tmp_path: Path) -> None:
    f = tmp_path / "case1.mcap"
    out = run("experiment", "case1", "--mode", "cl", "--json", "--record", str(f))
    row = json.loads(out.stdout)["modes"]["cl"]
    s = read_session(f)
    assert s.complete and set(s.messages) >= {"/loop/tick", "/loop/stats", "/scene"}
    tick = CHANNELS["/loop/tick"]
    assert s.schemas["/loop/tick"] == (tick.schema_name, json.loads(tick.schema_data))
    assert s.metadata["session"]["scenario"] == "case1"
    rep = json.loads(run("replay", str(f), "--json").stdout)
    assert rep["complete"] and rep["modes"] == ["cl"]
    assert rep["mean_error_mm"] == pytest.approx(row["mean_error_mm"], rel=1e-9)
    assert rep["max_error_mm"] == pytest.approx(row["max_error_mm"], rel=1e-9)
    assert rep["min_obstacle_distance_mm"] == pytest.approx(
        row["min_obstacle_distance_mm"], rel=1e-9
    )
    assert rep["collided"] == row["collided"]
    text = run("replay", str(f)).stdout
    assert "mean_error_mm" in text and "complete" in text


def test_replay_refuses_what_is_not_a_session(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    p = run("replay", str(junk), check=False)
    assert p.returncode == 2 and "is not a Tendril session" in p.stderr
    p = run("replay", str(tmp_path / "missing.mcap"), check=False)
    assert p.returncode == 2 and "does not exist" in p.stderr


def test_display_rate_replay_keeps_every_state_however_short(tmp_path: Path) -> None:
    """Thinned to 10 frames a second from 1 kHz ticks, a state that lasted one tick (armed, a
    fault) is still a frame; the rest stay ≥ 100 ms apart."""
    from recordings.replay import replay_frames
    from recordings.writer import SessionRecorder

    f = tmp_path / "s.mcap"
    rec = SessionRecorder(f, {"/loop/tick": json_channel("tendril.Tick", {"type": "object"})}, {})
    states = ["idle"] * 500 + ["armed"] + ["running"] * 1000 + ["fault"] + ["stopped"] * 300
    for k, st in enumerate(states):
        rec.put("/loop/tick", 1_000_000_000 + k * 1_000_000, {"tick": k, "state": st})
    rec.finish("ok")
    rep = replay_frames(f, hz=10)
    assert rep.complete and rep.ticks == len(states)
    got = [fr["state"] for fr in rep.frames]
    assert [s for i, s in enumerate(got) if i == 0 or s != got[i - 1]] == [
        "idle",
        "armed",
        "running",
        "fault",
        "stopped",
    ]
    ticks = [fr["tick"] for fr in rep.frames]
    assert 500 in ticks and 1501 in ticks  # the one-tick states, at their own tick
    # frames closer than 100 ms are there only because the state changed
    for i in range(1, len(ticks)):
        assert ticks[i] - ticks[i - 1] >= 100 or got[i] != got[i - 1], (ticks[i - 1], ticks[i])
    assert len(rep.frames) <= 19 + 4  # 1.8 s at 10 Hz, plus the four state changes


def test_replay_places_each_event_at_its_frame_and_carries_no_stale_model(tmp_path: Path) -> None:
    """The scrubber's markers: each ``/events`` message with the index of the first frame at or
    after it. A model backbone published while a controller ran is not carried into frames
    without one (armed again: the ramp has no controller, so no model)."""
    from recordings.replay import replay_frames
    from recordings.writer import SessionRecorder

    f = tmp_path / "s.mcap"
    obj = {"type": "object"}
    rec = SessionRecorder(
        f, {"/loop/tick": json_channel("tendril.Tick", obj), "/events": json_channel("E", obj)}, {}
    )
    t0 = 1_000_000_000
    for k in range(300):  # 300 ms at 1 kHz: running (bends, model every 10 ticks), then armed
        running = k < 150
        stamp = t0 + k * 1_000_000
        tick: dict[str, Any] = {
            "tick": k,
            "stamp_ns": stamp,
            "state": "running" if running else "armed",
        }
        if running:
            tick["bend_deg"] = [1.0, 2.0]
            if k % 10 == 0:
                tick["model_xz"] = [[0.0, 0.0], [0.0, float(k)]]
        rec.put("/loop/tick", stamp, tick)
        if k in (0, 149, 150, 299):
            ev = {"kind": "command", "message": f"at {k}", "severity": "info"}
            rec.put("/events", stamp, {**ev, "stamp_ns": stamp})
    rec.finish("ok")
    rep = replay_frames(f, hz=20)  # a frame every 50 ms, plus the state change
    assert [e["message"] for e in rep.events] == ["at 0", "at 149", "at 150", "at 299"]
    stamps = [fr["stamp_ns"] for fr in rep.frames]
    for e in rep.events:
        i = e["frame"]
        assert stamps[i] >= e["stamp_ns"] or i == len(stamps) - 1
        assert i == 0 or stamps[i - 1] < e["stamp_ns"]
    for fr in rep.frames:
        assert (fr["model_xz"] is not None) == (fr["state"] == "running"), fr["tick"]
