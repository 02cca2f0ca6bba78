"""The acceptance run of the drivers: the controller closes the loop through the real
protocols — FBG datagrams over UDP from the simulated interrogator, CiA 402 set-points and
feedback over CAN (the UDP pair bus) to simulated drives in their own process — for 60 s at
100 Hz and at 1 kHz, with sequence faults injected into the FBG stream; and the simulated
devices' start when a port they were given is taken meanwhile."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from core.params import testbed
from drivers.cia402.roles import CanopenAxes
from drivers.config import DeviceSettings, InterrogatorSettings
from drivers.devices import open_devices
from drivers.interrogator.udp import UdpInterrogator
from tests.loop_helpers import run, wave_path

SECONDS = 60.0
# (tick, injection) — each disturbs one datagram of the FBG stream
INJECT_AT = {
    500: "drop",
    900: "duplicate",
    1300: "reorder",
    1700: "drop",
    2100: "duplicate",
    2500: "reorder",
    2900: "drop",
}


@pytest.mark.timeout(240)
@pytest.mark.parametrize("rate_hz", [100.0, 500.0])  # 500 Hz: 66 % of the 1 Mbit/s bus
def test_closed_loop_over_udp_and_can_for_a_minute(rate_hz: Any) -> None:
    manip = testbed()
    manip = replace(manip, control=replace(manip.control, rate_hz=rate_hz))
    settings = DeviceSettings(interrogator=InterrogatorSettings(sim_rate_hz=1000.0))
    with open_devices(manip, settings) as dev:
        dev.tendons.home()
        dev.tendons.enable()
        injected = dict.fromkeys(("drop", "duplicate", "reorder"), 0)
        scale = rate_hz / 100.0  # spread the injections over the run at either rate

        def on_tick(k: Any) -> None:
            fault = INJECT_AT.get(int(k / scale)) if k % int(scale) == 0 else None
            if fault is not None:
                assert dev.rig is not None
                dev.rig.inject_fbg(fault)
                injected[fault] += 1

        result = run(manip, dev, rate_hz, SECONDS, on_tick)
        assert result.fault is None
        assert result.ticks == int(SECONDS * rate_hz)
        assert isinstance(dev.tendons, CanopenAxes)
        net = dev.tendons.network
        time.sleep(0.05)
        assert dev.rig is not None
        status: dict[str, Any] = dev.rig.status()
        # no lost set-points: every RPDO and SYNC the master sent reached every drive
        for name, d in status["drives"].items():
            assert d["rpdo"] == net.sync_count, name
            assert d["sync"] == net.sync_count, name
        assert net.sync_count >= result.ticks
        # the FBG stream's faults are counted exactly as injected
        assert status["fbg_injected"] == injected
        st = dev.strain.statistics()
        assert st["missing"] == injected["drop"]
        assert st["duplicates"] == injected["duplicate"]
        assert st["reordered"] == injected["reorder"]
        assert st["malformed_total"] == 0
        # and the loop steered: tracking error small after the first leg, the true tip at the end
        errors = np.array(result.errors_mm)
        settled = errors[int(4 * rate_hz) :]
        assert np.mean(settled) < 0.5
        end = wave_path(SECONDS).at(SECONDS)[0]
        tip = np.array(status["tip_mm"])
        assert np.linalg.norm((tip - end)[[0, 2]]) < 1.0
        print(
            f"\n{rate_hz:.0f} Hz: {result.ticks} ticks, {result.late_ticks} late, "
            f"error mean {np.mean(settled):.3f} p99 {np.percentile(settled, 99):.3f} mm, "
            f"stats {st}"
        )


def test_a_rate_the_can_bus_cannot_carry_is_refused_with_the_figure() -> None:
    """5 axes at 1 kHz: each tick's RPDOs, SYNC and TPDOs take 1.3 ms of a 1 Mbit/s bus."""
    from core.errors import ParameterError
    from drivers.canbus.budget import frame_bits, tick_bits
    from drivers.devices import check_bus_budget

    assert (frame_bits(0), frame_bits(6), frame_bits(8)) == (55, 115, 135)  # stuffed, IFS
    assert tick_bits(5) == 5 * (115 + 135) + 55
    manip = testbed()
    fast = replace(manip, control=replace(manip.control, rate_hz=1000.0))
    with pytest.raises(ParameterError, match=r"5 axes at 1000 Hz need 1\.31 Mbit/s, 131 %"):
        check_bus_budget(fast, DeviceSettings())
    with pytest.raises(Exception, match="at most 531 Hz"):
        open_devices(fast, DeviceSettings())
    check_bus_budget(
        replace(manip, control=replace(manip.control, rate_hz=500.0)), DeviceSettings()
    )
    # a 1 kHz loop with the drives every second tick: 500 Hz on the bus, admitted
    from drivers.config import CanSettings

    check_bus_budget(fast, DeviceSettings(can=CanSettings(cycle_divider=2)))


def test_a_simulated_testbed_that_cannot_bind_its_port_is_started_again(monkeypatch: Any) -> None:
    """The ports the simulated devices send from are picked free in this process and bound in
    theirs; another socket can take one in between (CI: 'Address already in use', the
    process ended, a PUT /api/config answered 500). Such a start is tried again with new
    ports, and the port that failed is not trusted."""
    import socket

    from drivers import devices

    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    busy = taken.getsockname()[1]
    real, picked = devices._free_udp_port, list[int]()

    def free_port(host: str) -> int:
        picked.append(busy if not picked else real(host))  # the first pick: already taken
        return picked[-1]

    monkeypatch.setattr(devices, "_free_udp_port", free_port)
    try:
        dev = open_devices(testbed(), DeviceSettings())
        try:
            t0 = time.monotonic()
            while dev.strain.latest() is None and time.monotonic() - t0 < 5.0:
                time.sleep(0.02)
            assert dev.strain.latest() is not None  # samples from the trusted sender arrive
            assert isinstance(dev.strain, UdpInterrogator) and dev.strain.sources is not None
            trusted = {port for _, port in dev.strain.sources}
            assert busy not in trusted and len(trusted) == 1 and len(picked) >= 3
        finally:
            dev.close()
    finally:
        taken.close()
