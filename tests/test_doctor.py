"""``tendril doctor``, the bring-up check: every line ok on the simulated testbed (Tendril's
datagram and a simulated Hyperion); a wrong node id, a grating out of its window and the
simulated devices killed each fail the line that names them, with what to do; the shipped
example configurations load and fit their buses."""

from __future__ import annotations

import io
import json
import subprocess
from contextlib import redirect_stdout
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from core.params import testbed
from drivers.config import DeviceSettings, InterrogatorSettings, default_axes, load_config
from drivers.devices import check_bus_budget, open_devices
from drivers.doctor import CheckLine, bring_up_check

EXAMPLES = Path(__file__).resolve().parent.parent / "docs" / "examples"


def failing(lines: list[CheckLine]) -> list[CheckLine]:
    return [x for x in lines if not x.ok]


def test_every_line_is_ok_on_the_simulated_testbed_and_the_cli_says_so() -> None:
    from cli import main

    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["doctor", "--json"])
    out = json.loads(buf.getvalue())
    assert rc == 0 and out["ok"] is True, failing([CheckLine(**x) for x in out["lines"]])
    whats = [x["what"] for x in out["lines"]]
    assert sum(w.startswith("grating ") for w in whats) == 12
    assert sum(": node " in w for w in whats) == 5  # each drive's identity
    assert sum(w.endswith("PDO mapping") for w in whats) == 5
    assert sum(w.endswith("heartbeat") for w in whats) == 5
    assert any(w.startswith("CAN bus can") for w in whats)


def test_a_simulated_hyperion_passes_its_handshake() -> None:
    settings = DeviceSettings(interrogator=InterrogatorSettings(protocol="hyperion"))
    lines = bring_up_check(testbed(), settings)
    assert not failing(lines), failing(lines)
    hs = next(x for x in lines if x.what == "interrogator: Hyperion handshake")
    assert "serial 1550042" in hs.found and "1000 Hz" in hs.found


def test_a_wrong_node_id_fails_its_drive_and_says_what_to_do() -> None:
    manip = testbed()
    axes = list(default_axes(manip))
    axes[2] = replace(axes[2], sim_node_id=9)  # the rig's drive answers at 9, not at 3
    lines = bring_up_check(manip, DeviceSettings(axes=tuple(axes)))
    bad = failing(lines)
    assert [x.what for x in bad] == ["drive tendon2: node 3", "drives configured"]
    assert "no answer" in bad[0].found and "node id" in bad[0].fix


def test_a_grating_outside_its_window_fails_its_line_alone() -> None:
    manip = testbed()
    lam = list(manip.fbg.reference_wavelengths_nm)
    lam[5] += 6.0  # the fibre reflects 6 nm above the configured λ₀ (beyond the ±4.5 window)
    manip = replace(manip, fbg=replace(manip.fbg, unstrained_wavelengths_nm=tuple(lam)))
    lines = bring_up_check(manip, DeviceSettings())
    bad = failing(lines)
    assert [x.what for x in bad] == ["grating 5 (station 2 at 60 mm, fibre c)"]
    assert "+5.9" in bad[0].found and "reference_wavelengths_nm" in bad[0].fix


def test_the_simulated_devices_killed_fail_the_stream_and_every_drive() -> None:
    def killed(manip: Any, settings: Any, configure: bool = True) -> Any:
        dev = open_devices(manip, settings, configure=configure)
        proc: subprocess.Popen[str] = dev.rig._proc  # type: ignore[union-attr]
        proc.kill()
        proc.wait(5)
        return dev

    lines = bring_up_check(testbed(), DeviceSettings(), opener=killed)
    bad = {x.what: x for x in failing(lines)}
    stream = next(w for w in bad if w.startswith("interrogator: stream"))
    assert bad[stream].found == "0 samples/s" and "is the interrogator on" in bad[stream].fix
    assert all(
        f"drive {a}: node {k + 1}" in bad
        for k, a in enumerate(("tendon0", "tendon1", "tendon2", "tendon3", "insertion"))
    )


def test_devices_that_are_not_there_fail_at_open_or_at_their_line() -> None:
    settings = DeviceSettings(
        simulate=False, interrogator=InterrogatorSettings(protocol="hyperion", command_port=1)
    )
    lines = bring_up_check(testbed(), settings)
    assert [x.what for x in lines][-1] == "devices open"
    assert not lines[-1].ok and "no answer on the command port" in lines[-1].found


@pytest.mark.parametrize("name", ["testbed-two-buses.toml", "lab-rig.toml"])
def test_the_shipped_examples_load_and_fit_their_buses(name: str) -> None:
    manip, devices = load_config(EXAMPLES / name)
    assert len(devices.bus_names(manip)) == 2
    rate = 1000.0 if name.startswith("testbed") else manip.control.rate_hz
    check_bus_budget(replace(manip, control=replace(manip.control, rate_hz=rate)), devices)
    if name == "lab-rig.toml":
        assert devices.interrogator.protocol == "hyperion" and not devices.simulate
        assert {a.vendor_id for a in devices.axes} == {0xFB, 0x9A}
    else:  # and its doctor passes on the simulated testbed, 1 kHz budget included
        lines = bring_up_check(
            replace(manip, control=replace(manip.control, rate_hz=rate)), devices
        )
        assert not failing(lines), failing(lines)
        assert [x.found for x in lines if x.what.startswith("CAN bus")] == [
            "3 axes at 1000 Hz: 81 %",
            "2 axes at 1000 Hz: 56 %",
        ]


def test_on_two_buses_each_axis_gets_its_own_set_point_and_each_bus_its_sync() -> None:
    """The roles see one network: set-points staged by role reach the right drive on the right
    bus (each bus's RPDOs, then its SYNC), and the feedback comes back in the axes' order."""
    import time

    from drivers.cia402.buses import DriveBuses
    from drivers.cia402.roles import CanopenAxes

    manip, devices = load_config(EXAMPLES / "testbed-two-buses.toml")
    with open_devices(manip, replace(devices, sim_process=False)) as dev:
        assert isinstance(dev.tendons, CanopenAxes)
        net = dev.tendons.network
        assert isinstance(net, DriveBuses) and len(net.networks) == 2
        dev.tendons.home()
        dev.stage.home()
        dev.tendons.enable()
        goal = [0.3, -0.2, 0.5, -0.4]  # tendons 0, 1 on bus can; 2, 3 on bus b
        for k in range(1, 101):  # ramped (a jump is a following error)
            dev.command([g * k / 100 for g in goal], 0.2 * k / 100)
            time.sleep(0.01)
        time.sleep(0.2)
        dev.command(goal, 0.2)
        time.sleep(0.1)
        got = [f.position_mm for f in dev.tendons.feedback()]
        assert got == pytest.approx(goal, abs=0.02)
        assert dev.stage.feedback()[0].position_mm == pytest.approx(0.2, abs=0.02)
        assert [f.name for f in dev.tendons.feedback()] == [f"tendon{k}" for k in range(4)]
        a, b = (n.sync_count for n in net.networks)
        assert a == b >= 100  # one SYNC per bus per tick
