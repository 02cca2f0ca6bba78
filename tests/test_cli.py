"""The CLI as a user runs it: a real process, its output and exit code."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MPLBACKEND="Agg")
    p = subprocess.run(
        [sys.executable, "-m", "cli", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    if check:
        assert p.returncode == 0, p.stderr
    return p


def test_config_show_json_has_fbg_layout() -> None:
    d = json.loads(run("config", "show", "--json").stdout)
    assert d["fbg"]["stations_mm"] == [20.0, 60.0, 100.0, 140.0]
    assert [f["name"] for f in d["fbg"]["fibres"]] == ["a", "b", "c"]
    assert all({"radius_mm", "angle_deg"} <= set(f) for f in d["fbg"]["fibres"])
    assert d["fbg"]["strain_order"][:4] == ["s1a", "s1b", "s1c", "s2a"]
    assert d["length_mm"] == 160.0


@pytest.mark.parametrize("model", ["rigid", "cosserat"])
def test_shape_json(model: Any) -> None:
    out = json.loads(
        run(
            "shape",
            "--model",
            model,
            "--moment",
            "80:0,150,0",
            "--moment",
            "160:0,-125,0",
            "--tip-force",
            "0,0,-0.1",
            "--json",
        ).stdout
    )
    assert set(out) == {"points_mm", "tip_mm", "R_tip", "iterations", "solve_ms"}
    assert out["tip_mm"] == pytest.approx(out["points_mm"][-1])
    assert out["tip_mm"][0] == pytest.approx(-27.5, abs=0.2)
    if model == "rigid":
        assert len(out["points_mm"]) == 21  # default 20 links


def test_positive_y_moment_bends_toward_plus_x() -> None:
    out = json.loads(run("shape", "--model", "cc", "--moment", "160:0,50,0", "--json").stdout)
    assert out["tip_mm"][0] > 10.0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["shape", "--moment", "200:0,1,0"], "--moment"),
        (["shape", "--moment", "80:0,nan,0"], "finite"),
        (["shape", "--moment", "80:0,1"], "three comma-separated"),
        (["shape", "--moment", "eighty:0,1,0"], "arc length"),
        (["shape", "--tip-force", "0,inf,0"], "--tip-force"),
        (["shape", "--links", "0"], "--links"),
        (["shape", "--links", "two"], "--links"),
        (["shape", "--model", "cc", "--tip-force", "0,0,1"], "forces"),
        (["shape", "--moment", "160:0,1e9,0"], "more than 20 links"),
        (["shape", "--model", "beam"], "--model"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: Any, needle: Any) -> None:
    p = run(*args, check=False)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert needle in lines[0]
    # The README's promise: `tendril: error: <field>: <what is wrong>`, the field first.
    assert re.match(r"tendril: error: -?-?[\w./\[\]-]+: ", lines[0]), lines[0]
    assert "Traceback" not in p.stderr


def test_bad_config_file_names_field(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[[segments]]\nlength_mm = -1.0\ntendons = []\n")
    p = run("shape", "--config", str(f), check=False)
    assert p.returncode == 2
    assert "segments[0].length_mm" in p.stderr


def _with(tmp_path: Path) -> Path:
    f = tmp_path / "t.toml"
    f.write_text('preset = "testbed"\n')
    return f


def test_a_spatial_layout_shows_but_is_not_steered(tmp_path: Path) -> None:
    """Four tendons per segment (0°, 90°, 180°, 270°): `config show` and `shape` take it;
    `experiment` and `bench steering` refuse it by name (they ended in a traceback from the tip
    force estimate)."""
    seg = (
        "[[segments]]\nlength_mm = 80.0\ntendons = [\n"
        + "".join(
            f"  {{ offset_mm = 7.5, angle_deg = {a}.0, stiffness_N_per_mm = 5.0 }},\n"
            for a in (0, 90, 180, 270)
        )
        + "]\n"
    )
    f = tmp_path / "spatial.toml"
    f.write_text(seg + seg)
    shown = run("config", "show", "--config", str(f)).stdout
    assert "segment 2 tendon at 7.5 mm, 270°" in shown, shown
    assert "y=" in run("shape", "--config", str(f), "--moment", "80:20,30,0").stdout
    # the shipped preset: the same layout (the testbed's stiffnesses), by name
    shown = run("config", "show", "--preset", "spatial").stdout
    assert shown.startswith("spatial") and "segment 2 tendon at 6 mm, 270°" in shown, shown
    p = run("config", "show", "--preset", "spatial", "--config", str(_with(tmp_path)), check=False)
    assert p.returncode == 2 and "preset: --preset spatial, but t.toml says" in p.stderr, p.stderr
    for cmd in (
        ["experiment", "case1", "--config", str(f)],
        ["bench", "steering", "--paths", "1", "--config", str(f)],
        ["experiment", "case1", "--preset", "spatial"],
    ):
        p = run(*cmd, check=False)
        assert p.returncode == 2, (cmd, p.stderr)
        assert "Traceback" not in p.stderr, p.stderr
        said = p.stderr.strip().splitlines()[-1]
        assert said.startswith("tendril: error: segments[0].tendons: 4 tendons"), said
        assert "planar" in said, said


def test_validate_json_and_plot(tmp_path: Path) -> None:
    png = tmp_path / "fig9b.png"
    p = run("validate", "--json", "--max-links", "24", "--plot", str(png))
    d = json.loads(p.stdout)
    rows = {r["links"]: r for r in d["table"]}
    assert rows[20]["max_mm"] <= 0.15
    assert rows[10]["mean_mm"] / rows[20]["mean_mm"] == pytest.approx(4.0, rel=0.1)
    assert 1.8 < d["order"] < 2.2
    assert len(d["cases"]) == 13
    assert png.stat().st_size > 10_000
    assert "rigid-link" in p.stderr  # progress is shown


def test_bench_statics_json_keys() -> None:
    d = json.loads(run("bench", "statics", "--json", "--repeats", "20").stdout)
    assert {"links", "warm_ms", "cold_ms", "fsolve_ms", "ratio"} <= set(d)
    assert d["links"] == 20
    assert d["ratio"] == pytest.approx(d["fsolve_ms"] / d["warm_ms"])
    assert d["max_solution_difference_rad"] < 1e-6  # both solved the same equations


# -- FBG ----------------------------------------------------------------------------------------


def strain_rows(*kappas: tuple[float, float]) -> list[str]:
    """CSV rows for per-station curvature (κx, κy) in 1/mm, fibres of the testbed preset."""
    import math

    rows = []
    for kx, ky in kappas:
        vals = []
        for _station in range(4):
            for ang in (0.0, 120.0, 240.0):
                a = math.radians(ang)
                dx, dy = 0.45 * math.cos(a), 0.45 * math.sin(a)
                vals.append(f"{1e6 * (dy * kx - dx * ky):.6f}")
        rows.append(",".join(vals))
    return rows


def test_reconstruct_reads_csv_with_header_and_comments(tmp_path: Path) -> None:
    f = tmp_path / "s.csv"
    header = "s1a,s1b,s1c,s2a,s2b,s2c,s3a,s3b,s3c,s4a,s4b,s4c"
    f.write_text("# two samples\n" + header + "\n" + "\n".join(strain_rows((0, 0), (0, 0.005))))
    out = json.loads(run("reconstruct", "--strains", str(f), "--json").stdout)
    assert [r["row"] for r in out["rows"]] == [3, 4]
    assert out["rows"][0]["tip_mm"] == pytest.approx([0, 0, 160], abs=1e-9)
    # κy = 1/200 mm bends toward +x: a 0.8 rad arc of radius 200 mm
    import math

    tip = out["rows"][1]["tip_mm"]
    assert tip[0] == pytest.approx(200 * (1 - math.cos(0.8)), abs=1e-6)
    assert tip[2] == pytest.approx(200 * math.sin(0.8), abs=1e-6)
    assert len(out["rows"][1]["points_mm"]) == len(out["s_mm"]) == 81
    text = run("reconstruct", "--strains", str(f), "--method", "paper").stdout
    assert text.startswith("row 3: tip_mm 0.000 0.000 160.000")
    # People get the first two points and the tip (the last point), not 81 of them.
    points_line = text.splitlines()[1]
    assert "81 points; all with --json" in points_line
    assert points_line.count(";") == 4 and points_line.endswith("0.000 0.000 160.000")


def test_reconstruct_model_prints_tip_force_and_sigma(tmp_path: Path) -> None:
    f = tmp_path / "s.csv"
    f.write_text("\n".join(strain_rows((0.001, 0.004))))
    out = json.loads(run("reconstruct", "--strains", str(f), "--method", "model", "--json").stdout)
    row = out["rows"][0]
    assert len(row["tip_force_N"]) == 3 and len(row["tip_force_sigma_N"]) == 3
    assert all(s > 0 for s in row["tip_force_sigma_N"])
    text = run("reconstruct", "--strains", str(f), "--method", "model").stdout
    assert "tip_force_N" in text and "±" in text


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("0,0,0\n", "row 1: expected 12 values, got 3"),
        ("0,0,0,0,0,0,0,0,0,0,0,0\n\n0,0,0,0,0,0,0,0,inf,0,0,0\n", "row 3, station 3, fibre c"),
        ("0,0,0,0,0,0,0,0,0,0,0,0\n0,0,0,0,nan,0,0,0,0,0,0,0\n", "row 2, station 2, fibre b"),
        ("0,0,0,0,0,0,0,0,0,0,0,x\n", "row 1, station 4, fibre c: not a number: 'x'"),
        ("# nothing\n", "holds no samples"),
    ],
)
def test_reconstruct_rejects_bad_rows_naming_them(
    tmp_path: Path, content: Any, message: Any
) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(content)
    p = run("reconstruct", "--strains", str(f), check=False)
    assert p.returncode == 2
    assert message in p.stderr and "Traceback" not in p.stderr


def test_reconstruct_drops_a_dead_grating_with_a_warning(tmp_path: Path) -> None:
    f = tmp_path / "s.csv"
    rows = strain_rows((0, 0.004), (0, 0.004))
    cells = rows[1].split(",")
    cells[4] = "30000"
    f.write_text(rows[0] + "\n" + ",".join(cells) + "\n")
    p = run("reconstruct", "--strains", str(f), "--json")
    out = json.loads(p.stdout)
    assert out["rows"][0]["dropped_stations"] == [] and out["rows"][1]["dropped_stations"] == [2]
    assert out["rows"][1]["tip_mm"] == pytest.approx(out["rows"][0]["tip_mm"], abs=1e-9)
    assert "warning: station 2 (60 mm) dropped in 1 of 2 samples" in p.stderr


def test_reconstruct_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    p = run("reconstruct", "--strains", str(tmp_path / "none.csv"), check=False)
    assert p.returncode == 2 and "cannot read" in p.stderr


def test_bench_fbg_json_reports_methods_and_baselines() -> None:
    out = json.loads(run("bench", "fbg", "--json", "--repeats", "1").stdout)
    for key in ("interp_per_s", "model_per_s", "paper_per_s"):
        assert out[key] > 0
    assert set(out["baseline_per_s"]) == {"interp", "paper", "model"}
    # vectorising over samples must beat calling once per sample by a wide margin
    assert out["ratio"]["interp"] > 3 and out["ratio"]["paper"] > 3


def test_fbg_table_model_meets_its_bounds_on_representable_shapes() -> None:
    rows = json.loads(run("fbg-table", "--draws", "20", "--json").stdout)
    model = [r for r in rows if r["method"] == "model"]
    assert {r["case"] for r in model} >= {"helix κ=1/200 mm, half a turn", "Fig. 9 unloaded"}
    for r in model:
        if r["force_error_N"] is None:
            continue  # the helix: not representable by segment-end moments and a tip force
        assert r["tip_error_mm"] <= 0.1, r["case"]
        assert r["force_error_N"] <= 0.002, r["case"]  # every force here is ≤ 0.2 N
    interp = {r["case"]: r for r in rows if r["method"] == "interp"}
    assert interp["arc κ=1/200 mm at 45°"]["tip_error_mm"] < 1e-9


# -- experiments (§VI-B, §VI-C) on the simulated testbed ----------------------------------------


@pytest.mark.parametrize(
    ("case", "mean_mm", "max_mm"), [("case1", 0.24, 1.37), ("case2", 0.09, 0.52)]
)
def test_experiment_meets_table_ii(case: Any, mean_mm: Any, max_mm: Any, tmp_path: Path) -> None:
    p = run("experiment", case, "--json", "--plot", str(tmp_path))
    modes = json.loads(p.stdout)["modes"]
    cl, ol, noa = modes["cl"], modes["ol"], modes["cl-noa"]
    assert cl["mean_error_mm"] <= mean_mm and cl["max_error_mm"] <= max_mm  # the paper's CL
    assert ol["mean_error_mm"] > 3 * cl["mean_error_mm"]  # open loop clearly worse
    assert not cl["collided"] and cl["min_obstacle_distance_mm"] > 0.0
    assert noa["collided"] and noa["min_obstacle_distance_mm"] < 0.0
    assert (tmp_path / f"{case}.png").stat().st_size > 20_000
    assert "%" in p.stderr  # the progress bar


@pytest.mark.parametrize(
    ("case", "paper_mm"), [("validation-single", 6.51), ("validation-double", 6.34)]
)
def test_validation_runs_show_the_papers_open_loop_error(case: Any, paper_mm: Any) -> None:
    modes = json.loads(run("experiment", case, "--json").stdout)["modes"]
    err = modes["validation"]["max_error_mm"]
    assert 0.85 * paper_mm <= err <= 1.15 * paper_mm


def test_experiment_list_and_bad_input(tmp_path: Path) -> None:
    listed = run("experiment", "--list").stdout
    for name in ("case1", "case2", "validation-single", "validation-double"):
        assert name in listed
    bad = tmp_path / "far.json"
    bad.write_text(
        json.dumps(
            {
                "name": "far",
                "trajectory": {"waypoints_mm": [[0, 160], [0, 400]]},
            }
        )
    )
    p = run("experiment", str(bad), check=False)
    assert p.returncode == 2 and "trajectory.waypoints_mm[1]" in p.stderr and "%" not in p.stderr
    fast = {"waypoints_mm": [[0, 160], [-10, 170]], "speed_mm_per_s": 90}
    bad.write_text(json.dumps({"name": "x", "trajectory": fast}))
    p = run("experiment", str(bad), check=False)
    assert p.returncode == 2 and "trajectory.speed_mm_per_s: 90 mm/s exceeds the limit" in p.stderr
    p = run("experiment", "nope", check=False)
    assert p.returncode == 2 and "neither a shipped scenario" in p.stderr


def test_bench_control_json() -> None:
    out = json.loads(run("bench", "control", "--json", "--ticks", "300").stdout)
    assert out["links"] == 20
    assert 0 < out["tick_p50_ms"] <= out["tick_p99_ms"]
    assert out["baseline_p50_ms"] > 0


def test_bench_apply_times_the_served_consoles_previews_against_them_alone() -> None:
    """`tendril bench apply`: drawn paths applied to a served console, each preview's time
    from Apply's own answer, against the same previews alone (the baseline, in the run)."""
    out = json.loads(run("bench", "apply", "--paths", "2", "--max-s", "15", "--json").stdout)
    assert out["paths"] == 2 and len(out["rows"]) == 2
    for row in out["rows"]:
        assert 0 < row["duration_s"] <= 15.0
        assert 0 < row["preview_ms"] <= row["apply_wall_ms"] + 1.0  # inside Apply's time
        assert row["alone_ms"] > 0
    assert out["x_real_time_console_p5"] <= out["x_real_time_console_p50"]
    assert out["x_real_time_alone_p50"] > 1.0 and out["x_real_time_console_p50"] > 1.0
    assert out["loop_overruns"] >= 0
    p = run("bench", "apply", "--paths", "0", check=False)
    assert p.returncode == 2 and "--paths: must be within 1 … 200, got 0" in p.stderr


def test_bench_steering_worst_is_a_scenario_file_experiment_runs(tmp_path: Path) -> None:
    """The README: `worst` is "the scenario file of the worst run, to reproduce it". Saved alone
    it was refused (`max_error_mm: unknown field`); now `tendril experiment` runs it."""
    from collections import Counter

    import numpy as np

    from core.params import testbed
    from lab.bench_steering import random_scenario, summarize_steering

    rng = np.random.default_rng(0)
    rows = []
    for k, mx in enumerate((0.4, 1.1, 0.7)):
        data = random_scenario(rng, testbed())
        data["name"] = f"drawn-0-{k}"
        rows.append(
            {
                "scenario": data,
                "mean_error_mm": mx / 4,
                "max_error_mm": mx,
                "preview_max_error_mm": mx,
                "model_preview_max_error_mm": mx,
                "min_obstacle_distance_mm": None,
                "collided": False,
            }
        )
    out = summarize_steering(rows, Counter(), len(rows))
    assert out["worst"]["name"] == "drawn-0-1" and out["worst_max_error_mm"] == 1.1
    assert "max error 1.100 mm" in out["worst"]["description"]
    f = tmp_path / "worst.json"
    f.write_text(json.dumps(out["worst"]))
    p = run("experiment", str(f), "--mode", "cl", "--json")
    ran = json.loads(p.stdout)
    # the worst path itself ran (not a shipped scenario, not refused), closed loop, to its end
    assert ran["scenario"] == "drawn-0-1" and set(ran["modes"]) == {"cl"}
    assert ran["modes"]["cl"]["repeats"] == 1 and not ran["modes"]["cl"]["collided"]
