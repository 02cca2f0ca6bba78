"""The CLI as a user runs it: a real process, its output and exit code."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MPLBACKEND="Agg")
    p = subprocess.run(
        [sys.executable, "-m", "server.cli", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    if check:
        assert p.returncode == 0, p.stderr
    return p


def test_config_show_json_has_fbg_layout():
    d = json.loads(run("config", "show", "--json").stdout)
    assert d["fbg"]["stations_mm"] == [20.0, 60.0, 100.0, 140.0]
    assert [f["name"] for f in d["fbg"]["fibres"]] == ["a", "b", "c"]
    assert all({"radius_mm", "angle_deg"} <= set(f) for f in d["fbg"]["fibres"])
    assert d["fbg"]["strain_order"][:4] == ["s1a", "s1b", "s1c", "s2a"]
    assert d["length_mm"] == 160.0


@pytest.mark.parametrize("model", ["rigid", "cosserat"])
def test_shape_json(model):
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


def test_positive_y_moment_bends_toward_plus_x():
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
def test_bad_input_is_one_line_and_exit_2(args, needle):
    p = run(*args, check=False)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert needle in lines[0]
    assert "Traceback" not in p.stderr


def test_bad_config_file_names_field(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[[segments]]\nlength_mm = -1.0\ntendons = []\n")
    p = run("shape", "--config", str(f), check=False)
    assert p.returncode == 2
    assert "segments[0].length_mm" in p.stderr


def test_validate_json_and_plot(tmp_path):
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


def test_bench_statics_json_keys():
    d = json.loads(run("bench", "statics", "--json", "--repeats", "20").stdout)
    assert {"links", "warm_ms", "cold_ms", "fsolve_ms", "ratio"} <= set(d)
    assert d["links"] == 20
    assert d["ratio"] == pytest.approx(d["fsolve_ms"] / d["warm_ms"])
    assert d["max_solution_difference_rad"] < 1e-6  # both solved the same equations
