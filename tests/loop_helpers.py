"""A bare closed loop over the device roles (read → sense → control → write), for the drivers'
integration tests. The server's real-time loop adds lifecycle, interlocks and recording."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.controller import Controller
from core.fbg import LoopSensor
from core.params import Manipulator
from core.trajectory import timed_path
from drivers.devices import Devices


@dataclass
class LoopResult:
    ticks: int
    late_ticks: int  # ticks that started more than one period late
    errors_mm: list[float] = field(default_factory=list)
    fault: str | None = None
    fault_tick: int | None = None


def wave_path(seconds: float) -> Any:
    """Back and forth through the workspace: 4 s per leg, repeated for ``seconds``."""
    pts = [[0, 0, 160.0], [-10, 0, 162.0], [0, 0, 158.0], [10, 0, 162.0]]
    legs = max(2, int(seconds / 4.0))
    way = np.array([pts[k % 4] for k in range(legs + 1)], dtype=float)
    return timed_path("polyline", way, seconds, (0.2, 0.8))


def run(
    manip: Manipulator,
    dev: Devices,
    rate_hz: float,
    seconds: float,
    on_tick: Any = None,
) -> LoopResult:
    ctl = Controller(manip, "cl", gain_per_s=30.0)
    sensor = LoopSensor(manip, planar=True)
    path = wave_path(seconds)
    dt = 1.0 / rate_hz
    out = LoopResult(0, 0)
    # As the server's worker does (server/rt/worker.py): the drivers' receiver threads get the
    # GIL within 0.5 ms of the loop thread, not 5 ms. A loop behind its schedule runs flat out,
    # and at the default interval the CAN notifier then handled one frame every 5 ms, fewer than
    # arrive at 1 kHz: heartbeats queued up past the 150 ms consumer time (seen in CI).
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    try:
        return _run(ctl, sensor, path, dev, dt, seconds, on_tick, out)
    finally:
        sys.setswitchinterval(switch)


def _run(
    ctl: Any, sensor: Any, path: Any, dev: Any, dt: Any, seconds: Any, on_tick: Any, out: LoopResult
) -> LoopResult:
    t0 = time.monotonic()
    tick = 0
    while tick * dt < seconds:
        t = tick * dt
        if time.monotonic() - (t0 + t) > dt:
            out.late_ticks += 1
        if on_tick is not None:
            on_tick(tick)
        try:
            dev.tendons.feedback()
            dev.stage.feedback()
            _sample, strain = dev.strain.latest_strain_ue()
            meas = sensor.points_xz(strain, float(ctl.q[0]))
            x, v = path.at(t)
            step = ctl.step_xz(t, x, v, meas, sensor.s_nodes_mm)
            dev.command(step.tendons.pull_in_mm, float(step.q[0]))
        except Exception as e:
            out.fault, out.fault_tick = str(e), tick
            break
        out.errors_mm.append(float(np.linalg.norm(step.error_mm)))
        tick += 1
        delay = t0 + tick * dt - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    out.ticks = tick
    return out
