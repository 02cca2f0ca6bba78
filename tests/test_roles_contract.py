"""One contract per hardware role, run against every backend (python-can back2back style).

Tendon drives and insertion stage: ``canopen`` with simulated CiA 402 drives in-process on the
virtual bus, ``canopen`` with the simulated drives in their own process over the UDP pair bus,
and ``ideal``. Strain source: ``udp`` (simulated interrogator → receiver) and ``synthetic``."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from core.params import testbed
from drivers.config import DeviceSettings
from drivers.devices import open_devices
from drivers.errors import DeviceFaultError
from drivers.roles import IdealAxes

DRIVE_BACKENDS = {
    "canopen-virtual": DeviceSettings(sim_process=False),
    "canopen-process": DeviceSettings(sim_process=True),
    "ideal": DeviceSettings(drives="ideal"),
}


def wait_for(cond: Any, timeout: Any = 3.0) -> Any:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return True
        time.sleep(0.002)
    return False


@pytest.fixture(params=list(DRIVE_BACKENDS), scope="module")
def devices(request: Any) -> Any:
    dev = open_devices(testbed(), DRIVE_BACKENDS[request.param])
    yield request.param, dev
    dev.close()


def inject(backend: Any, dev: Any, axis_name: Any) -> None:
    if backend == "ideal":
        tendons: IdealAxes = dev.tendons
        tendons.inject(
            tendons.names.index(axis_name), "EMCY 0x2310 continuous over-current", "emcy"
        )
    else:
        dev.rig.inject_drive(axis_name, "emcy", 0x2310)


def follow(
    dev: Any, pull: Any, q1: Any, seconds: Any = 0.4, period: Any = 0.002, speed: Any = 10.0
) -> None:
    """Ramp to the targets at ``speed`` mm/s (a CSP drive faults on a step beyond its
    following-error window, as a real one does), then hold them, one set-point per tick."""
    start = np.concatenate([dev.tendons.positions_mm(), dev.stage.positions_mm()])
    goal = np.array([*pull, q1], dtype=float)
    ramp_s = float(np.max(np.abs(goal - start))) / speed
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < ramp_s + seconds:
        x = start + (goal - start) * min(1.0, t / ramp_s if ramp_s > 0 else 1.0)
        dev.tendons.command(x[:-1])
        dev.stage.command([x[-1]])
        time.sleep(period)


def test_drives_home_enable_follow_and_report(devices: Any) -> None:
    backend, dev = devices
    dev.tendons.disable()
    dev.stage.disable()
    dev.tendons.home()
    dev.stage.home()
    assert np.allclose(dev.tendons.positions_mm(), 0.0, atol=1e-3)
    dev.tendons.enable()
    dev.stage.enable()
    target = [1.5, 0.0, -0.75, 0.25]
    follow(dev, target, 2.0)
    assert np.allclose(dev.tendons.positions_mm(), target, atol=1e-3)
    assert dev.stage.positions_mm() == pytest.approx([2.0], abs=1e-3)
    fb = dev.tendons.feedback()
    assert [f.name for f in fb] == list(dev.tendons.names)
    assert all(f.state.value == "operation enabled" for f in fb)
    if backend != "ideal":
        # tensions come back from the simulated testbed through torque actual (‰ → N)
        assert wait_for(lambda: dev.tendons.feedback()[0].tension_N > 3.0)
    follow(dev, [0, 0, 0, 0], 0.0)


def test_one_roles_set_points_go_out_at_the_ticks_commit(devices: Any) -> None:
    """The tendon drives commanded, the stage not (a tick that has no stage set-point): the
    tendons still move, at the commit (on CAN: one SYNC, not held for the other role)."""
    _, dev = devices
    dev.tendons.disable()
    dev.stage.disable()
    dev.tendons.home()
    dev.stage.home()
    dev.tendons.enable()
    dev.stage.enable()
    start = dev.tendons.positions_mm()
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < 0.4:
        dev.tendons.command([min(t, 0.05) * 4.0, 0.0, 0.0, 0.0])  # a 4 mm/s ramp to 0.2 mm
        dev.tendons.commit()
        time.sleep(0.002)
    assert wait_for(lambda: abs(dev.tendons.positions_mm()[0] - start[0] - 0.2) < 2e-3)
    follow(dev, [0.0, 0, 0, 0], 0.0, seconds=0.1)


def test_bad_set_points_are_refused_with_a_clear_error(devices: Any) -> None:
    _, dev = devices
    dev.tendons.enable()
    with pytest.raises(ValueError, match="4"):
        dev.tendons.command([1.0, 2.0])


def test_a_drive_fault_names_the_drive_and_stops_set_points(devices: Any) -> None:
    backend, dev = devices
    dev.tendons.enable()
    dev.stage.enable()
    follow(dev, [0.2, 0, 0, 0], 0.0, seconds=0.05)
    inject(backend, dev, "tendon2")
    with pytest.raises(DeviceFaultError, match=r"tendon2: .*(EMCY 0x2310|over-current)") as err:
        for _ in range(250):  # the fault reaches the loop within a tick or two
            dev.tendons.feedback()
            time.sleep(0.002)
    assert err.value.device == "tendon2"
    assert err.value.code == "emcy", err.value.code
    with pytest.raises(DeviceFaultError) as again:
        dev.tendons.command([0.3, 0, 0, 0])
    assert again.value.device == "tendon2"
    dev.tendons.disable()
    dev.tendons.reset_faults()
    dev.stage.reset_faults()
    dev.tendons.enable()
    dev.stage.enable()
    follow(dev, [0.0, 0, 0, 0], 0.0, seconds=0.1)
    assert np.allclose(dev.tendons.positions_mm(), 0.0, atol=1e-3)


def test_close_is_idempotent_and_a_closed_role_says_so() -> None:
    for settings in DRIVE_BACKENDS.values():
        dev = open_devices(testbed(), settings)
        with dev:
            dev.tendons.enable()
        dev.close()  # second close: no error
        with pytest.raises(DeviceFaultError, match="closed"):
            dev.tendons.command([0, 0, 0, 0])
        with pytest.raises(DeviceFaultError, match="closed"):
            dev.strain.latest()


@pytest.mark.parametrize("backend", ["udp", "synthetic"])
def test_strain_source_contract(backend: Any) -> None:
    settings = DeviceSettings(drives="ideal", strain_source=backend)
    with open_devices(testbed(), settings) as dev:
        assert wait_for(lambda: dev.strain.latest() is not None)
        s1 = dev.strain.latest()
        assert s1 is not None
        assert len(s1.wavelengths_nm) == testbed().fbg.wavelength_count
        assert wait_for(lambda: (s := dev.strain.latest()) is not None and s.sequence > s1.sequence)
        got = dev.strain.latest_strain_ue()
        assert got is not None
        _sample, strain = got
        assert strain.shape == (12,)
        # straight: no bending beyond noise; each station's mean is the shaft's axial strain,
        # the tendons' pretension compressing it (four tendons at the proximal stations, two
        # at the distal ones: about −77 and −40 µε)
        per_station = strain.reshape(4, 3)
        eps0 = per_station.mean(axis=1)
        assert np.all(np.abs(per_station - eps0[:, None]) < 50)
        assert np.all((eps0 > -150) & (eps0 < -20)) and eps0[0] < eps0[3]
        drained = dev.strain.drain()
        assert drained and [d.sequence for d in drained] == sorted(d.sequence for d in drained)
        st: dict[str, Any] = dev.strain.statistics()
        assert st["received"] >= len(drained) and st["missing"] == 0
    with pytest.raises(DeviceFaultError, match="closed"):
        dev.strain.latest()
