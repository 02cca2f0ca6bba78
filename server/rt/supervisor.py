"""The server's handle on the worker process: start, command, receive, supervise, stop."""

from __future__ import annotations

import itertools
import logging
import multiprocessing as mp
import pickle
import threading
import time
from collections.abc import Callable

from core.params import Manipulator
from drivers.config import DeviceSettings
from server.errors import Refused
from server.rt.envelope import (
    DevicesOut,
    Event,
    EventOut,
    ExitOut,
    FatalOut,
    FbgOut,
    LoopMessage,
    ReadyOut,
    StatsOut,
    TickOut,
)
from server.rt.protocol import (
    Command,
    EventKind,
    InterlockCause,
    JsonObject,
    LoopLimits,
    Refusal,
    Reply,
    Shutdown,
    Snapshot,
    StatsRow,
)
from server.rt.worker import main as worker_main
from server.rt.worker import setup_message

__all__ = ["LoopProcess"]


log = logging.getLogger(__name__)


class LoopProcess:
    """Starts the worker; ``on_tick(snapshot)``, ``on_event(event)``, ``on_fbg(raw
    samples)`` and ``on_stats(rows)`` (every tick's StatsRow when the snapshots come
    decimated) are called from the pump thread for everything the loop sends (keep them
    quick)."""

    def __init__(
        self,
        manip: Manipulator,
        devices: DeviceSettings,
        limits: LoopLimits,
        on_tick: Callable[[Snapshot], None],
        on_event: Callable[[Event], None],
        start_timeout_s: float = 60.0,
        on_fbg: Callable[[FbgOut], None] | None = None,
        on_stats: Callable[[list[StatsRow]], None] | None = None,
    ) -> None:
        ctx = mp.get_context("spawn")
        self.cmd_q = ctx.Queue()
        self._out_r, self._out_w = ctx.Pipe(duplex=False)
        self.on_tick, self.on_event, self.on_fbg = on_tick, on_event, on_fbg
        self.on_stats = on_stats
        #: what the worker was started with (manipulator, devices, interlock limits; plain data)
        self.setup = setup_message(manip, devices, limits)
        self.proc = ctx.Process(
            target=worker_main,
            args=(self.setup, self.cmd_q, self._out_w),
            name="tendril-rt",
            daemon=True,
        )
        self._ids = itertools.count(1)
        self._replies: dict[int, tuple[threading.Event, list[Reply]]] = {}
        self._lock = threading.Lock()
        self.alive = False
        self.exit_info: ExitOut | None = None
        #: what the devices said of themselves at open (``Devices.info``)
        self.device_info: JsonObject = {}
        self.fatal: str | None = None
        self._ready = threading.Event()
        self._got_ready = False
        self.proc.start()
        self._out_w.close()  # the worker holds the write end; EOF when it is gone
        self._pump = threading.Thread(target=self._run, name="rt-pump", daemon=True)
        self._pump.start()
        if not self._ready.wait(start_timeout_s):
            self.close()
            raise RuntimeError(self.fatal or "the real-time loop did not start")
        if self.fatal or not self._got_ready:
            self.close()
            code = self.proc.exitcode
            raise RuntimeError(self.fatal or f"the real-time loop process ended (exit code {code})")
        self.alive = True

    def _dispatch(self, msg: LoopMessage) -> None:
        """One message from the worker, by its type (server/rt/envelope.py)."""
        match msg:
            case TickOut(snapshot=snap):
                self.on_tick(snap)
            case StatsOut(rows=rows):
                if self.on_stats is not None:
                    self.on_stats(rows)
            case FbgOut():
                if self.on_fbg is not None:
                    self.on_fbg(msg)
            case Reply():
                with self._lock:
                    waiter = self._replies.get(msg.id)
                if waiter is not None:
                    waiter[1].append(msg)
                    waiter[0].set()
            case EventOut(event=ev):
                self.on_event(ev.copy())  # a copy: the console stamps it
            case DevicesOut(info=info):
                self.device_info = info
            case ReadyOut(devices=info):
                self.device_info = info
                self._got_ready = True
                self._ready.set()
            case FatalOut(error=error):
                self.fatal = error
                self._ready.set()
            case ExitOut():
                self.exit_info = msg

    def _run(self) -> None:
        while True:
            try:
                if not self._out_r.poll(0.2):
                    if not self.proc.is_alive():
                        break
                    continue
                msg: LoopMessage = pickle.loads(self._out_r.recv_bytes())
            except (EOFError, OSError):
                break
            self._dispatch(msg)
        was_alive, self.alive = self.alive, False
        if was_alive:
            code = self.proc.exitcode
            self.on_event(
                Event(
                    kind=str(EventKind.FAULT),
                    severity="error",
                    message=f"real-time loop process ended (exit code {code}): motion "
                    "stopped; reset starts a new one",
                    cause=str(InterlockCause.LOOP_EXIT),
                    stamp_ns=time.monotonic_ns(),
                )
            )
        self._ready.set()

    def command(self, cmd: Command, timeout_s: float = 5.0) -> Reply:
        """Send a command; return the loop's (applied) reply, or raise
        :class:`~server.errors.Refused` with the loop's code (or ``no_loop`` / ``no_answer``)."""
        op = cmd.op
        if not self.alive:
            raise Refused("the real-time loop is not running", refusal=Refusal.NO_LOOP)
        cid = next(self._ids)
        ev, box = threading.Event(), list[Reply]()
        with self._lock:
            self._replies[cid] = (ev, box)
        try:
            self.cmd_q.put((cid, cmd))
            if not ev.wait(timeout_s):
                raise Refused(
                    f"{op}: no answer from the loop in {timeout_s} s", refusal=Refusal.NO_ANSWER
                )
        finally:
            with self._lock:
                self._replies.pop(cid, None)
        reply = box[0]
        if not reply.ok:
            raise Refused(f"{op}: {reply.message}", refusal=reply.code or Refusal.REFUSED)
        return reply

    def send(self, cmd: Command) -> None:
        """Fire and forget (heartbeats)."""
        if self.alive:
            self.cmd_q.put((0, cmd))

    def close(self, timeout_s: float = 10.0) -> None:
        """Shut the loop down (drives disabled in the worker), join the process and threads."""
        self.alive = False  # an intended stop: the pump must not report it as the loop dying
        if self.proc.is_alive():
            self.cmd_q.put((0, Shutdown()))
            self.proc.join(timeout_s)
            if self.proc.is_alive():
                log.error("real-time loop did not stop in %s s: terminating", timeout_s)
                self.proc.terminate()
                self.proc.join(5.0)
        self.alive = False
        self._pump.join(5.0)
        self.cmd_q.close()
        self.cmd_q.join_thread()
        self._out_r.close()
