"""Device settings at the edge: every bad key is named by its path; the axes are checked
against the manipulator; the TOML's [devices] table sits beside the manipulator's tables."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from core.errors import ParameterError
from core.params import testbed
from drivers.config import DeviceSettings, default_axes, devices_from_dict, load_config
from drivers.devices import make_bus
from drivers.errors import DeviceFaultError


@pytest.mark.parametrize(
    ("data", "path"),
    [
        ({"drives": "ethercat"}, "devices.drives"),
        ({"strain_source": "csv"}, "devices.strain_source"),
        ({"simulate": "yes"}, "devices.simulate"),
        ({"bogus": 1}, "devices.bogus"),
        ({"can": {"operation_mode": "pp"}}, "devices.can.operation_mode"),
        (
            {"can": {"heartbeat_ms": 100, "heartbeat_timeout_ms": 50}},
            "devices.can.heartbeat_timeout_ms",
        ),
        ({"interrogator": {"port": 70000}}, "devices.interrogator.port"),
        ({"interrogator": {"sim_rate_hz": 50}}, "devices.interrogator.sim_rate_hz"),
        ({"axes": [{"name": "a", "node_id": 0}]}, "devices.axes[0].node_id"),
        ({"axes": [{"name": "a", "node_id": 1, "direction": 2}]}, "devices.axes[0].direction"),
        (
            {"axes": [{"name": "a", "node_id": 1, "spool_radius_mm": -1}]},
            "devices.axes[0].spool_radius_mm",
        ),
        ({"axes": [{"name": "a", "node_id": 1}, {"name": "b", "node_id": 1}]}, "devices.axes"),
        ({"axes": "tendon0"}, "devices.axes"),
        ({"sim_stall_allowance_ms": -1}, "devices.sim_stall_allowance_ms"),
        ({"sim_stall_allowance_ms": 1.5}, "devices.sim_stall_allowance_ms"),
    ],
)
def test_bad_device_settings_are_named(data: Any, path: Any) -> None:
    with pytest.raises(ParameterError) as err:
        devices_from_dict(data)
    assert err.value.field == path


def test_only_simulated_devices_get_the_stall_allowance() -> None:
    sim = devices_from_dict({"can": {"heartbeat_timeout_ms": 200}, "sim_stall_allowance_ms": 300})
    assert sim.drive_timing().heartbeat_timeout_ms == 500
    assert sim.drive_timing().feedback_timeout_ms == 40 + 300
    assert sim.stall_allowance_ms() == 300
    real = devices_from_dict(
        {"simulate": False, "can": {"heartbeat_timeout_ms": 200}, "sim_stall_allowance_ms": 300}
    )
    assert real.drive_timing().heartbeat_timeout_ms == 200
    assert real.drive_timing().feedback_timeout_ms == 40
    assert real.stall_allowance_ms() == 0


def test_axes_must_cover_every_tendon_once() -> None:
    manip = testbed()
    axes = default_axes(manip)
    assert [a.node_id for a in axes] == [1, 2, 3, 4, 5] and axes[-1].role == "insertion"
    missing = DeviceSettings(axes=axes[1:])
    with pytest.raises(
        ParameterError,
        match=r"devices.axes: need one tendon axis for each tendon 0 … 3, got \[1, 2, 3\]",
    ):
        missing.axes_for(manip)


def test_config_file_with_a_devices_table(tmp_path: Path) -> None:
    f = tmp_path / "lab.toml"
    f.write_text(
        "[control]\nrate_hz = 1000.0\n\n[devices]\nsimulate = false\n"
        '[devices.can]\ninterface = "pcan"\nchannel = "PCAN_USBBUS1"\n'
    )
    manip, dev = load_config(f)
    assert manip.control.rate_hz == 1000.0
    assert dev.simulate is False and dev.can.interface == "pcan"
    f.write_text("[devices]\ndrives = 3\n")
    with pytest.raises(ParameterError, match="unknown backend 3") as e:
        load_config(f)
    assert e.value.field == "devices.drives"


def test_an_unavailable_can_interface_is_a_clear_error() -> None:
    from drivers.config import CanSettings

    with pytest.raises(
        DeviceFaultError, match=r"can bus: cannot open interface 'socketcan' channel 'vcan0'"
    ):
        make_bus(CanSettings(interface="socketcan", channel="vcan0"))
