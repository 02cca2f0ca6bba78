"""Drive faults reach the loop within one tick, name the drive and the reason, and stop the
set-points: EMCY, heartbeat loss, following error (a jammed shaft), a silent node. Ticks at
1 kHz against simulated CiA 402 drives on the virtual bus. A stall of the master itself is not
blamed on a drive, and a heartbeat lost meanwhile is still found."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from core.params import testbed
from drivers.cia402.protocol import DriveFaultKind
from drivers.config import CanSettings, DeviceSettings
from drivers.devices import open_devices
from drivers.errors import DeviceFaultError

TICK_S = 0.001


@pytest.fixture
def dev() -> Any:
    d = open_devices(testbed(), DeviceSettings(sim_process=False))
    d.tendons.home()
    d.tendons.enable()
    yield d
    d.close()


@pytest.fixture
def tight() -> Any:
    """As ``dev``, with the drives held to ``heartbeat_timeout_ms`` alone (no allowance for
    simulated drives)."""
    d = open_devices(testbed(), DeviceSettings(sim_process=False, sim_stall_allowance_ms=0))
    d.tendons.home()
    d.tendons.enable()
    yield d
    d.close()


class ReceiveStall:
    """Holds the master's CAN receive path (canopen's dispatch) while ``held``: frames wait in
    the bus's queue, as they do when the master's CPU is taken away."""

    def __init__(self, net: Any) -> None:
        self.go = threading.Event()
        self.go.set()
        dispatch = net.network.notify

        def held_dispatch(*args: Any) -> None:
            self.go.wait()
            dispatch(*args)

        net.network.notify = held_dispatch

    def hold(self) -> None:
        self.go.clear()

    def release(self) -> None:
        self.go.set()


def tick(d: Any, pull: Any, q1: Any = 0.0) -> None:
    d.tendons.feedback()
    d.stage.feedback()
    d.command(pull, q1)


def ticks(d: Any, n: Any) -> None:
    """``n`` ticks at 1 kHz, standing still."""
    for _ in range(n):
        tick(d, [0.0] * 4)
        time.sleep(TICK_S)


def run_until_fault(d: Any, drive: Any, max_ticks: Any, moving: Any = False) -> Any:
    """Tick at 1 kHz; return (ticks after the drive-side fault, the error). The drive-side
    fault time is when the simulated drive entered FAULT (or, for the master-side checks, when
    the condition began)."""
    fault_tick = None
    for k in range(max_ticks):
        pull = [0.0, 0.0, 0.005 * k if moving else 0.0, 0.0]
        try:
            tick(d, pull)
        except DeviceFaultError as e:
            return k - (fault_tick if fault_tick is not None else k), e
        if fault_tick is None and drive.state.value == "fault":
            fault_tick = k
        time.sleep(TICK_S)
    raise AssertionError("no fault reached the loop")


def rpdos_after(d: Any, drive: Any, ticks: Any = 20) -> Any:
    """RPDOs the drive receives while the loop ticks on after a fault (the frames in flight
    when it was raised drained first)."""
    time.sleep(0.05)
    before = drive.rpdo_count
    for _ in range(ticks):
        with pytest.raises(DeviceFaultError):
            tick(d, [0.0] * 4)
        time.sleep(TICK_S)
    return drive.rpdo_count - before


def test_emcy_is_a_fault_within_one_tick(dev: Any) -> None:
    for _ in range(5):
        tick(dev, [0.0] * 4)
        time.sleep(TICK_S)
    drive = dev.rig.drive("tendon1")
    drive.inject("emcy", 0x4310)
    late, err = run_until_fault(dev, drive, 50)
    assert late <= 1
    assert err.device == "tendon1" and "EMCY 0x4310" in err.reason and "temperature" in err.reason
    assert rpdos_after(dev, drive) == 0  # set-points stopped


def test_following_error_of_a_jammed_shaft(dev: Any) -> None:
    drive = dev.rig.drive("tendon2")
    drive.inject("jam")
    late, err = run_until_fault(dev, drive, 500, moving=True)
    assert late <= 1
    assert err.device == "tendon2" and "following error" in err.reason
    assert drive.following_error_flag


def test_heartbeat_loss_is_a_fault_one_tick_after_the_consumer_time(dev: Any) -> None:
    net = dev.tendons.network
    timeout_ms = net.settings.heartbeat_timeout_ms
    allowance = DeviceSettings().sim_stall_allowance_ms  # the simulated drives'
    assert timeout_ms == CanSettings().heartbeat_timeout_ms + allowance
    drive = dev.rig.drive("insertion")
    ax = next(a for a in net.axes if a.s.name == "insertion")
    drive.inject("heartbeat")
    checked_ok = None  # the last supervision call that passed
    for _ in range(1000):
        try:
            tick(dev, [0.0] * 4)
        except DeviceFaultError as e:
            err = e
            break
        checked_ok = net.checked_ns
        time.sleep(TICK_S)
    else:
        raise AssertionError("no fault reached the loop")
    assert err.device == "insertion" and "heartbeat lost" in err.reason
    # Scheduling-independent: the fault came at the first supervision call past the deadline
    # (the one before it was inside the consumer time, this one is beyond it).
    away_ns = net.away_ns - ax.heartbeat_away_ns
    age_ok_ms = (checked_ok - ax.heartbeat_ns - away_ns) / 1e6
    age_fault_ms = (net.checked_ns - ax.heartbeat_ns - away_ns) / 1e6
    assert age_ok_ms <= timeout_ms < age_fault_ms


def test_a_stall_of_the_master_is_not_blamed_on_the_drives(tight: Any) -> None:
    """The master's CPU taken for 2 consumer times: the heartbeats sent meanwhile wait unread;
    the loop, which runs before the receiver, ticks first. No drive is in fault, then or after."""
    net = tight.tendons.network
    limit_ms = net.settings.heartbeat_timeout_ms
    stall = ReceiveStall(net)
    ticks(tight, 20)
    stall.hold()
    time.sleep(2 * limit_ms / 1e3)  # away: no tick, no frame read
    try:
        tick(tight, [0.0] * 4)  # back: this tick runs before the queued frames are read
    finally:
        stall.release()
    ticks(tight, 300)
    assert net.away_ns / 1e6 >= 2 * limit_ms - net.settings.heartbeat_ms - 1


def test_a_heartbeat_lost_while_the_master_was_away_is_found_within_a_consumer_time(
    tight: Any,
) -> None:
    net = tight.tendons.network
    limit_ms = net.settings.heartbeat_timeout_ms
    stall = ReceiveStall(net)
    ticks(tight, 20)
    tight.rig.drive("insertion").inject("heartbeat")
    stall.hold()
    time.sleep(2 * limit_ms / 1e3)
    back = time.monotonic()
    stall.release()
    with pytest.raises(DeviceFaultError, match=r"heartbeat lost .* ms of it the master away") as e:
        ticks(tight, 1000)
    assert e.value.device == "insertion" and e.value.code == DriveFaultKind.HEARTBEAT
    assert (time.monotonic() - back) * 1e3 <= limit_ms + 5


def test_a_heartbeat_read_after_the_masters_return_is_as_old_as_it_is(tight: Any) -> None:
    """The other order (CI of 25 December, a loaded machine): the drive's last heartbeat waits
    unread while the master is away, and the master checks before it is read. It was stamped
    when read: as fresh as the return, the master's absence not counted before it ("heartbeat
    lost (none for 151 ms)"). Stamped by its arrival on the bus, the loss is found within a
    consumer time of the return and explained."""
    net = tight.tendons.network
    limit_ms, period_ms = net.settings.heartbeat_timeout_ms, net.settings.heartbeat_ms
    stall = ReceiveStall(net)
    ticks(tight, 20)
    stall.hold()
    time.sleep(2 * period_ms / 1e3)  # the drive's heartbeats wait in the queue
    tight.rig.drive("insertion").inject("heartbeat")  # and then stop
    time.sleep(2 * limit_ms / 1e3)
    back = time.monotonic()
    try:
        tick(tight, [0.0] * 4)  # back: this tick's check runs before the queued frames are read
    finally:
        stall.release()
    with pytest.raises(DeviceFaultError, match=r"heartbeat lost .* ms of it the master away") as e:
        ticks(tight, 1000)
    assert e.value.device == "insertion" and e.value.code == DriveFaultKind.HEARTBEAT
    assert (time.monotonic() - back) * 1e3 <= limit_ms + 5


def test_a_silent_node_is_a_fault_and_named(dev: Any) -> None:
    timeout_ms = dev.tendons.network.settings.feedback_timeout_ms
    allowance = DeviceSettings().sim_stall_allowance_ms  # the simulated drives'
    assert timeout_ms == CanSettings().feedback_timeout_ms + allowance
    drive = dev.rig.drive("tendon3")
    drive.inject("silent")
    t0 = time.monotonic()
    with pytest.raises(DeviceFaultError, match=r"tendon3: no TPDO1 for \d+ ms") as err:
        ticks(dev, 1000)
    elapsed_ms = (time.monotonic() - t0) * 1e3
    assert elapsed_ms < timeout_ms + 10
    assert err.value.device == "tendon3" and err.value.code == DriveFaultKind.FEEDBACK


def test_fault_through_the_simulated_devices_process() -> None:
    with open_devices(testbed(), DeviceSettings(sim_process=True)) as d:
        d.tendons.enable()
        for _ in range(5):
            tick(d, [0.0] * 4)
            time.sleep(TICK_S)
        assert d.rig is not None
        d.rig.inject_drive("tendon0", "emcy", 0x3210)
        with pytest.raises(
            DeviceFaultError, match=r"tendon0: EMCY 0x3210 DC link over-voltage"
        ) as e:
            for _ in range(100):
                tick(d, [0.0] * 4)
                time.sleep(TICK_S)
        assert (e.value.device, e.value.code, e.value.emcy_code) == ("tendon0", "emcy", 0x3210)
        assert d.rig is not None
        status: dict[str, Any] = d.rig.status()
        assert status["drives"]["tendon0"]["state"] == "fault"
        with pytest.raises(DeviceFaultError, match="unknown fault"):
            assert d.rig is not None
            d.rig.inject_drive("tendon0", "gremlins")
