"""The real-time worker process: opens the devices, runs :class:`RealtimeLoop` at its rate.

A 1 kHz thread beside uvicorn in one process missed 19 % of its deadlines, and 0.3 % in a
process of its own (measured before the first server was built), so the loop lives here.
Commands arrive on ``cmd_q``;
snapshots, events and replies leave on a pipe (:class:`PipeEmitter`) written by the loop thread
itself, non-blocking: a full pipe drops the message and counts it, it never blocks the loop.
The garbage collector is frozen and disabled in the loop; young objects are collected only in
a tick's slack; the process asks for a higher priority
(nice −10). SIGINT is ignored (the server decides when
the loop stops); ``Shutdown()`` or SIGTERM stop it, disabling the drives.
"""

from __future__ import annotations

import contextlib
import fcntl
import gc
import logging
import os
import pickle
import queue
import select
import signal
import struct
import sys
import threading
import time
import traceback
from dataclasses import asdict, replace
from typing import Any

from typing_extensions import TypedDict

from core.params import Manipulator, manipulator_from_dict
from drivers.config import DeviceSettings, devices_from_dict
from drivers.devices import open_devices
from server.rt.envelope import Event, EventOut, ExitOut, FatalOut, LoopMessage, ReadyOut
from server.rt.loop import RealtimeLoop
from server.rt.protocol import EventKind, JsonObject, LoopLimits, Shutdown

__all__ = ["WorkerSetup", "main", "setup_message"]

log = logging.getLogger(__name__)


class WorkerSetup(TypedDict):
    """What the worker needs, as plain data (pickled into the spawned process): the tables
    of ``core.params.manipulator_from_dict`` and ``drivers.config.devices_from_dict``, and
    the interlock bounds."""

    manipulator: JsonObject
    devices: JsonObject
    limits: LoopLimits


def setup_message(manip: Manipulator, devices: DeviceSettings, limits: LoopLimits) -> WorkerSetup:
    """What the worker needs (:class:`WorkerSetup`)."""
    return WorkerSetup(manipulator=manip.to_dict(), devices=asdict(devices), limits=limits)


def _raise_priority() -> None:
    """Ask the OS to run this process first when it is runnable (SCHED_FIFO priority 10, else
    nice −10; both need the right to, e.g. root or CAP_SYS_NICE; otherwise it runs at normal
    priority and says so), and give it
    the last CPU to itself (the server and the simulated devices keep to the others;
    ``TENDRIL_RT_CPU=none`` leaves the placement to the OS)."""
    try:  # real-time scheduling when allowed (root / CAP_SYS_NICE), else a better nice
        # RESET_ON_FORK: the simulated devices' process (our child) must not inherit FIFO; it
        # did, and at real-time priority it starved the server on the other CPU (telemetry
        # p99 of 0.1–0.6 s at 1 kHz, recording drops)
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(10))
    except (PermissionError, OSError, AttributeError):
        try:
            os.nice(-10)
        except PermissionError:
            log.warning("real-time loop: no permission to raise priority; running at nice 0")
    chosen = os.environ.get("TENDRIL_RT_CPU", "")
    if chosen.isdigit():  # the server chose (and keeps off it)
        os.sched_setaffinity(0, {int(chosen)})
        return
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) >= 2 and chosen != "none":
        os.sched_setaffinity(0, {cpus[-1]})
        os.environ["TENDRIL_NON_RT_CPUS"] = ",".join(str(c) for c in cpus[:-1])


def _helpers_realtime() -> None:
    """The devices' threads of this process (UDP receiver, CAN notifier, heartbeat consumer)
    at FIFO 9, just below the loop's 10. They were created after the loop took FIFO with
    RESET_ON_FORK, which made them normal threads: a browser busy on the same CPU then starved
    the drives' heartbeat consumer past its 150 ms and the loop faulted at start-up. Does
    nothing where FIFO is not allowed (the loop then is not FIFO either)."""
    if os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK != os.SCHED_FIFO:
        return
    me = threading.get_native_id()
    for tid in os.listdir("/proc/self/task"):
        if int(tid) != me:
            with contextlib.suppress(OSError):  # a thread that just ended
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(9))


class PipeEmitter:
    """Pickled messages on the write end of a ``multiprocessing.Pipe`` (the reader uses
    ``Connection.recv_bytes``: 4-byte big-endian length, then the bytes). Written here, not by
    a feeder thread: no second thread takes the GIL for every tick. Frames up to PIPE_BUF
    (4096 bytes) are written atomically or not at all (dropped, counted); larger ones (rare
    replies) are written blocking."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.fd = conn.fileno()
        os.set_blocking(self.fd, False)
        with contextlib.suppress(OSError):  # F_SETPIPE_SZ: 1 MiB of slack for the reader
            fcntl.fcntl(self.fd, 1031, 1 << 20)
        self.drops = 0

    def __call__(self, msg: LoopMessage) -> None:
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        frame = struct.pack("!i", len(data)) + data
        if len(frame) <= select.PIPE_BUF:
            try:
                os.write(self.fd, frame)
            except BlockingIOError:
                self.drops += 1
            except BrokenPipeError:
                self.drops += 1
            return
        view = memoryview(frame)
        while view:
            try:
                view = view[os.write(self.fd, view) :]
            except BlockingIOError:
                select.select([], [self.fd], [], 0.05)
            except BrokenPipeError:
                self.drops += 1
                return


def main(setup: WorkerSetup, cmd_q: Any, out_conn: Any) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _raise_priority()
    stopping = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stopping.update(flag=True))
    emit = PipeEmitter(out_conn)

    try:
        manip = manipulator_from_dict(setup["manipulator"])
        settings = devices_from_dict(setup["devices"])
        devices = open_devices(manip, settings)
    except Exception as e:
        emit(FatalOut(f"devices did not open: {e}"))
        return
    limits = setup["limits"]
    limits = replace(limits, stale_ms=limits.stale_ms + settings.stall_allowance_ms())

    def reopen() -> Any:
        """The devices opened anew (reset after a device died), their threads placed as the
        first ones were: opened from the loop's thread, they start as normal threads on the
        loop's CPU, where the loop at FIFO 10 would starve them."""
        fresh = open_devices(manip, settings)
        _helpers_realtime()
        return fresh

    loop = RealtimeLoop(manip, devices, emit, limits, reopen=reopen)
    _helpers_realtime()
    emit(ReadyOut(loop.rate_hz, devices.info()))
    # Background threads (UDP receiver, CAN notifier) get the GIL within the switch interval.
    sys.setswitchinterval(float(os.environ.get("TENDRIL_SWITCH_S", "0.0005")))
    gc.collect()
    gc.freeze()
    gc.disable()
    period = loop.period_ns
    parent = os.getppid()
    last_error = ""
    t_next = time.monotonic_ns()
    try:
        while not stopping["flag"]:
            while True:
                try:
                    cmd = cmd_q.get_nowait()
                except queue.Empty:
                    break
                cid, command = cmd
                if isinstance(command, Shutdown):
                    stopping["flag"] = True
                    break
                loop.submit(command, cid)
            if loop.tick_count % 100 == 0 and os.getppid() != parent:
                log.error("the server process is gone: stopping the loop")
                stopping["flag"] = True
            if stopping["flag"]:
                break
            now = time.monotonic_ns()
            try:
                loop.tick(now)
            except Exception as e:  # a bug, not input: stop motion, say why, keep reporting
                if repr(e) != last_error:  # once per distinct error, not every tick
                    last_error = repr(e)
                    log.error("loop tick failed: %s", traceback.format_exc())
                loop.fault(f"internal error in the loop: {e!r}")
                loop.emit_state(now)  # the server sees the fault, not the last good tick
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
            loop.dev.close()  # the devices in use (a reset may have opened them anew)
        except Exception as e:  # report; the process ends anyway
            event: Event = {
                "kind": str(EventKind.SHUTDOWN),
                "message": f"closing devices: {e}",
                "severity": "error",
                "stamp_ns": time.monotonic_ns(),
            }
            emit(EventOut(event))
        emit(ExitOut(emit.drops, loop.tick_count))
