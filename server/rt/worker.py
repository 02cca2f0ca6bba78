"""The real-time worker process: opens the devices, runs :class:`RealtimeLoop` at its rate.

DESIGN.md measured a 1 kHz thread beside uvicorn in one process missing 19 % of its deadlines
and 0.3 % in a process of its own, so the loop lives here. Commands arrive on ``cmd_q``;
snapshots, events and replies leave on ``out_q`` (bounded: a full queue drops the message and
counts it, it never blocks the loop). The garbage collector is frozen and disabled in the loop;
young objects are collected only in a tick's slack. SIGINT is ignored (the server decides when
the loop stops); ``{"op": "shutdown"}`` or SIGTERM stop it, disabling the drives.
"""

from __future__ import annotations

import gc
import logging
import os
import queue
import signal
import sys
import time
import traceback
from dataclasses import asdict
from typing import Any

from core.params import manipulator_from_dict
from drivers.config import devices_from_dict
from drivers.devices import open_devices
from server.rt.loop import LoopLimits, RealtimeLoop

__all__ = ["main", "setup_message"]

log = logging.getLogger(__name__)


def setup_message(manip: Any, devices: Any, limits: LoopLimits) -> dict[str, Any]:
    """What the worker needs, as plain data (it is pickled into the spawned process)."""
    return {"manipulator": manip.to_dict(), "devices": asdict(devices), "limits": asdict(limits)}


def main(setup: dict[str, Any], cmd_q: Any, out_q: Any) -> None:
    # At exit, do not wait for the queue's feeder to flush into a pipe nobody reads (the server
    # may be gone): what is not delivered is lost, the process ends.
    out_q.cancel_join_thread()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stopping = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stopping.update(flag=True))
    drops = {"n": 0}

    def emit(kind: str, payload: dict[str, Any]) -> None:
        try:
            out_q.put_nowait((kind, payload))
        except queue.Full:
            drops["n"] += 1

    try:
        manip = manipulator_from_dict(setup["manipulator"])
        devices = open_devices(manip, devices_from_dict(setup["devices"]))
    except Exception as e:
        emit("fatal", {"error": f"devices did not open: {e}"})
        return
    loop = RealtimeLoop(manip, devices, emit, LoopLimits(**setup["limits"]))
    emit("ready", {"rate_hz": loop.rate_hz})
    # Background threads (UDP receiver, CAN notifier, queue feeder) get the GIL within 0.5 ms.
    sys.setswitchinterval(0.0005)
    gc.collect()
    gc.freeze()
    gc.disable()
    period = loop.period_ns
    parent = os.getppid()
    t_next = time.monotonic_ns()
    try:
        while not stopping["flag"]:
            while True:
                try:
                    cmd = cmd_q.get_nowait()
                except queue.Empty:
                    break
                if cmd.get("op") == "shutdown":
                    stopping["flag"] = True
                    break
                loop.submit(cmd)
            if loop.tick_count % 100 == 0 and os.getppid() != parent:
                log.error("the server process is gone: stopping the loop")
                stopping["flag"] = True
            if stopping["flag"]:
                break
            now = time.monotonic_ns()
            try:
                loop.tick(now)
            except Exception as e:  # a bug, not input: stop motion, say why, keep reporting
                log.error("loop tick failed: %s", traceback.format_exc())
                if loop.state != "fault":
                    loop._stop("fault", f"internal error in the loop: {e!r}")
            loop.drops = drops["n"]  # type: ignore[attr-defined]
            t_next += period
            slack = t_next - time.monotonic_ns()
            if slack < -10 * period:
                t_next = time.monotonic_ns()  # far behind: resynchronise, do not burst
            elif slack > period // 2 and loop.tick_count % 500 == 0:
                gc.collect(0)
            # sleep the slack (no spinning: on a shared 2-core machine a spin takes the CPU the
            # drives' and the interrogator's processes need; nanosleep overshoots ~60 µs)
            rest = t_next - time.monotonic_ns() - 50_000
            if rest > 0:
                time.sleep(rest / 1e9)
    finally:
        gc.enable()
        try:
            devices.close()
        except Exception as e:  # report; the process ends anyway
            emit(
                "event",
                {"kind": "shutdown", "message": f"closing devices: {e}", "severity": "error"},
            )
        emit("exit", {"drops": drops["n"], "ticks": loop.tick_count})
