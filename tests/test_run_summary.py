"""A run's summary (server/run_summary.py) against figures worked by hand: the tracking error's
mean and max over the running snapshots, each obstacle's closest approach to the measured
backbone (its surface; negative inside), the largest tension and tip force, the alarms, and
Apply's prediction beside them."""

from __future__ import annotations

from typing import Any

import pytest

from server.run_summary import RunTally, summary_line


def _snap(t: float, err: list[float], back: list[list[float]], **more: Any) -> Any:
    return {"state": "running", "t_run_s": t, "error_mm": err, "measured_xz": back, **more}


def test_the_summary_is_the_runs_figures() -> None:
    pred = {
        "predicted_max_error_mm": 0.4,
        "model_predicted_max_error_mm": 0.1,
        "testbed_preview": {"predicted_mean_error_mm": 0.2},
    }
    tally = RunTally("cl", pred)
    obstacles: Any = {
        "ob1": {"center_mm": [10.0, 100.0], "radius_mm": 4.0, "name": "ob1"},
        "ob2": {"center_mm": [-30.0, 50.0], "radius_mm": 5.0},
    }
    shaft = [[0.0, 0.0], [0.0, 50.0], [0.0, 100.0]]
    tally.add(_snap(0.5, [0.3, 0.0, 0.4], shaft, tension_N=[3.0, 9.0]), obstacles)  # |e| 0.5
    tally.alarm("proximity: the backbone within ε of ob1")
    bent = [[0.0, 0.0], [0.0, 50.0], [7.0, 100.0]]  # 3 mm from ob1's centre: 1 mm inside
    tally.add(_snap(1.0, [0.0, 0.0, 1.5], bent, tip_force_N=[0.3, 0.0, 0.4]), obstacles)
    s = tally.close("done", 1.2)
    assert s["mean_error_mm"] == pytest.approx(1.0) and s["max_error_mm"] == pytest.approx(1.5)
    assert s["closest_mm"] == {"ob1": pytest.approx(-1.0), "ob2": pytest.approx(25.0)}
    assert s["max_tension_N"] == 9.0 and s["max_tip_force_N"] == pytest.approx(0.5)
    assert s["duration_s"] == 1.2 and s["samples"] == 2 and s["end"] == "done"
    assert s["predicted_max_error_mm"] == 0.4 and s["model_predicted_max_error_mm"] == 0.1
    assert s["predicted_mean_error_mm"] == 0.2
    assert s["alarm_count"] == 1 and s["alarms"][0].startswith("proximity")
    line = summary_line(s)
    assert "mean 1.00 / max 1.50 mm (Apply predicted max 0.40 mm)" in line, line
    assert "ob1 -1.0 mm" in line and "1 alarm" in line
    assert tally.close("stopped") is s  # closed once


def test_a_run_without_a_prediction_or_samples_says_so() -> None:
    s = RunTally("ol", None).close("stopped", 0.0)
    assert s["mean_error_mm"] is None and s["predicted_max_error_mm"] is None
    assert "tracking error" not in summary_line(s) and "no alarms" in summary_line(s)
