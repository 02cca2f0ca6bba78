"""The real-time loop's interlocks, tick by tick at 100 Hz over the simulated devices (in
process: python-can's virtual bus, FBG datagrams over UDP on loopback): stale FBG data, a
drive's fault, tracking error over its bound. Each stops motion and says why. A stall of the
loop itself is not blamed on the sensor, and a sensor that died meanwhile is still found."""

from __future__ import annotations

import time

import numpy as np
import pytest

from core.params import testbed
from drivers.cia402.protocol import State
from drivers.config import DeviceSettings
from drivers.devices import open_devices
from server.rt.loop import LoopLimits, RealtimeLoop
from tests.loop_helpers import wave_path

RATE_HZ = 100.0
PERIOD_S = 1.0 / RATE_HZ


class Harness:
    """A :class:`RealtimeLoop` on the simulated devices, ticked by the test at its rate."""

    def __init__(self, limits: LoopLimits | None = None) -> None:
        self.manip = testbed()  # 100 Hz
        self.dev = open_devices(self.manip, DeviceSettings(sim_process=False))
        self.dev.tendons.home()
        self.out: list[tuple[str, dict]] = []
        self.loop = RealtimeLoop(
            self.manip, self.dev, lambda kind, p: self.out.append((kind, p)), limits
        )
        self.t_next = time.monotonic_ns()

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.loop.tick(time.monotonic_ns())
            self.t_next += int(PERIOD_S * 1e9)
            rest = self.t_next - time.monotonic_ns()
            if rest > 0:
                time.sleep(rest / 1e9)
            else:
                self.t_next = time.monotonic_ns()

    def command(self, op: str, **kw) -> dict:
        self.loop.submit({"op": op, "id": op, **kw})
        self.tick()
        return next(p for k, p in reversed(self.out) if k == "reply" and p["id"] == op)

    def start(self) -> None:
        """Idle → armed → (ramp to the start pose) → start on the wave path, as soon as the
        loop takes it (an interlock may stop the run from its first tick)."""
        self.tick(20)  # FBG samples arriving
        assert self.command("trajectory", path=wave_path(20.0))["ok"]
        assert self.command("arm")["ok"]
        for _ in range(500):
            if self.command("start")["ok"] or self.loop.state != "armed":
                break

    def run(self) -> None:
        """:meth:`start`, and running for 20 ticks."""
        self.start()
        assert self.loop.state == "running", self.loop.reason
        self.tick(20)

    def hold_fbg(self):
        """Freeze what the loop reads from the interrogator, as when its receiver has not run
        (the samples wait unread); returns a function that lets it go."""
        strain = self.dev.strain
        frozen = strain.latest()
        strain.latest = lambda: frozen
        self.tick()  # the loop has read it: from here on, nothing new
        return lambda: vars(strain).pop("latest")

    def drives_enabled(self) -> list[bool]:
        return [d.state == State.OPERATION_ENABLED for d in self.dev.rig.drives]

    def close(self) -> None:
        self.dev.close()


@pytest.fixture
def rig():
    h = Harness()
    yield h
    h.close()


def test_stale_fbg_data_is_a_fault_within_its_bound(rig):
    rig.run()
    assert all(rig.drives_enabled())
    rig.dev.rig.interrogator.close()  # the interrogator falls silent
    t0 = time.monotonic()
    while rig.loop.state == "running" and time.monotonic() - t0 < 2.0:
        rig.tick()
    assert rig.loop.state == "fault"
    assert rig.loop.reason.startswith("FBG data stale (")
    assert (time.monotonic() - t0) * 1e3 <= rig.loop.limits.stale_ms + 3 * PERIOD_S * 1e3
    time.sleep(0.05)
    assert not any(rig.drives_enabled())  # a fault disables the drives
    events = [p for k, p in rig.out if k == "event" and p["kind"] == "fault"]
    assert events and events[-1]["message"] == rig.loop.reason


def test_a_stall_of_the_loop_is_not_blamed_on_the_sensor(rig):
    """The loop's CPU taken for 3 stale bounds: the first tick back reads what the receiver
    had before (it has not run yet). The run goes on."""
    rig.run()
    let_go = rig.hold_fbg()
    time.sleep(3 * rig.loop.limits.stale_ms / 1e3)  # away: no tick
    rig.t_next = time.monotonic_ns()
    rig.tick()  # back, before the receiver
    let_go()
    rig.tick(30)
    assert rig.loop.state == "running", rig.loop.reason
    assert rig.loop.away_ns / 1e6 >= 3 * rig.loop.limits.stale_ms - PERIOD_S * 1e3


def test_a_sensor_that_died_while_the_loop_was_away_is_found_within_the_bound(rig):
    rig.run()
    rig.hold_fbg()  # and never let go: no new sample after this
    time.sleep(3 * rig.loop.limits.stale_ms / 1e3)
    rig.t_next = time.monotonic_ns()
    back = time.monotonic()
    while rig.loop.state == "running" and time.monotonic() - back < 2.0:
        rig.tick()
    assert rig.loop.state == "fault"
    assert "ms of it the loop away)" in rig.loop.reason, rig.loop.reason
    assert (time.monotonic() - back) * 1e3 <= rig.loop.limits.stale_ms + 3 * PERIOD_S * 1e3


def test_a_drive_fault_stops_motion_and_names_the_drive(rig):
    rig.run()
    rig.dev.rig.drive("tendon1").inject("emcy", 0x2310)
    for _ in range(20):
        rig.tick()
        if rig.loop.state != "running":
            break
    assert rig.loop.state == "fault"
    assert rig.loop.reason.startswith("tendon1: EMCY 0x2310"), rig.loop.reason
    # reset clears it, the loop is idle again and the drives can be armed anew
    assert rig.command("reset")["ok"]
    assert rig.loop.state == "idle"


def test_tracking_error_over_its_bound_is_a_fault():
    h = Harness(LoopLimits(max_error_mm=0.02))
    try:
        h.start()
        for _ in range(500):
            if h.loop.state != "running":
                break
            h.tick()
        assert h.loop.state == "fault"
        err = float(h.loop.reason.split()[2])
        assert h.loop.reason == f"tracking error {err:.1f} mm above 0.02 mm"
        last = [p for k, p in h.out if k == "tick"][-1]
        assert last["state"] == "fault" and np.hypot(*last["error_mm"]) == pytest.approx(
            err, abs=0.05
        )
    finally:
        h.close()
