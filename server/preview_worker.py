"""Apply's testbed preview in a process of its own (issue 29's item 6).

In the console's process the preview shared the interpreter with everything else the server
does while a run or a page is live (the loop's pump at its rate, the recorder, the WebSocket
telemetry, the 3-D scene): measured, Apply took 8–64 s for what took 2 s alone. Here it runs in
one warm worker process (spawned at the console's start, its imports done), with the GIL to
itself; the console's request thread waits for it, passing on progress (a shared double: the
run time simulated so far) and cancellation (a shared event, set when the caller's
``cancelled()`` turns true: a stop, or the operator's Cancel).

:class:`ProcessOracle` is a :class:`~core.preview.TestbedOracle` wrapping the one it is given
(``drivers/backends.py``'s, a module-level function: the worker imports it by name). A worker
that dies is replaced, and the call it was making runs in the console's process instead."""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np

from core.obstacles import Obstacle
from core.params import Manipulator
from core.planner import JointPlan
from core.preview import TestbedOracle, TestbedPreview
from core.trajectory import TimedPath, timed_path

__all__ = ["ProcessOracle"]

log = logging.getLogger(__name__)

#: how often (s) the waiting thread passes on progress and asks whether to cancel
_POLL_S = 0.05

# the worker process's ends of the shared progress and cancel flag (set by _init)
_progress: Any = None
_cancel: Any = None


def _init(progress: Any, cancel: Any, parent: int) -> None:
    global _progress, _cancel
    _progress, _cancel = progress, cancel
    _onto_the_loops_cpu()
    threading.Thread(target=_orphaned, args=(parent,), daemon=True).start()


def _orphaned(parent: int) -> None:
    """End this worker once the console that started it (``parent``, its pid) is gone (killed,
    not closed: its pool never told us; maybe before this worker got here): the worker is then
    a child of another process."""
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(0)


def _onto_the_loops_cpu() -> None:
    """Run on the real-time loop's CPU (server/rt/worker.py's choice: ``TENDRIL_RT_CPU``, else
    the last one): there the preview takes only the time the loop leaves idle (the loop, at
    SCHED_FIFO, preempts it at once), and competes with neither the server, the simulated
    devices (FIFO 5, on the other CPUs) nor the browsers. Measured with the console running
    (22 December 2026): 23–27 s paths previewed in 0.9–1.1 s here, 1.1–2.5 s elsewhere."""
    chosen = os.environ.get("TENDRIL_RT_CPU", "")
    cpus = sorted(os.sched_getaffinity(0))
    if chosen == "none" or len(cpus) < 2:
        return
    with contextlib.suppress(OSError, ValueError):
        os.sched_setaffinity(0, {int(chosen)} if chosen.isdigit() else {cpus[-1]})


def _ready(oracle: TestbedOracle) -> bool:
    """A first task: the oracle unpickled (its module imported: the simulator, numpy) before
    the first Apply needs it."""
    return callable(oracle)


_Args = tuple[Manipulator, TimedPath, float, tuple[Obstacle, ...], str, JointPlan | None]


def _run(oracle: TestbedOracle, args: _Args, max_error_mm: float | None) -> TestbedPreview:
    def at(done_s: float, of_s: float) -> None:
        _progress.value = done_s

    manip, path, insertion_mm, obstacles, mode, plan = args
    return oracle(
        manip,
        path,
        insertion_mm,
        obstacles,
        mode,
        plan,
        max_error_mm=max_error_mm,
        cancelled=_cancel.is_set,
        progress=at,
    )


class ProcessOracle:
    """``oracle`` run in a worker process (see the module's docstring); one call at a time."""

    def __init__(self, oracle: TestbedOracle) -> None:
        self.oracle = oracle
        self._ctx = mp.get_context("spawn")
        self._progress = self._ctx.Value("d", 0.0, lock=False)
        self._cancel = self._ctx.Event()
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self._start()

    def _start(self) -> None:
        self._pool = ProcessPoolExecutor(
            max_workers=1,
            mp_context=self._ctx,
            initializer=_init,
            initargs=(self._progress, self._cancel, os.getpid()),
        )
        self._pool.submit(_ready, self.oracle)

    def __call__(
        self,
        manip: Manipulator,
        path: TimedPath,
        insertion_mm: float,
        obstacles: Sequence[Obstacle] = (),
        mode: str = "cl",
        plan: JointPlan | None = None,
        max_error_mm: float | None = None,
        cancelled: Callable[[], bool] | None = None,
        progress: Callable[[float, float], None] | None = None,
    ) -> TestbedPreview:
        args: _Args = (manip, path, insertion_mm, tuple(obstacles), mode, plan)
        with self._lock:
            self._cancel.clear()
            self._progress.value = 0.0
            try:
                assert self._pool is not None
                fut: Future[TestbedPreview] = self._pool.submit(
                    _run, self.oracle, args, max_error_mm
                )
                return self._wait(fut, path.duration_s, cancelled, progress)
            except BrokenProcessPool:
                log.warning("the testbed preview's worker died: restarted; this one runs here")
                self._start()
        return self.oracle(*args, max_error_mm=max_error_mm, cancelled=cancelled, progress=progress)

    def _wait(
        self,
        fut: Future[TestbedPreview],
        of_s: float,
        cancelled: Callable[[], bool] | None,
        progress: Callable[[float, float], None] | None,
    ) -> TestbedPreview:
        while True:
            try:
                return fut.result(timeout=_POLL_S)
            except FutureTimeout:
                pass
            if progress is not None:
                progress(float(self._progress.value), of_s)
            if cancelled is not None and cancelled():
                self._cancel.set()  # the worker raises PreviewCancelled at its next check

    def warm(self, manip: Manipulator) -> None:
        """A first preview, of a 1 mm path, in the background: what the first Apply would
        build otherwise (the manipulator's planner, models and tables, in the worker)."""
        L = float(manip.length_mm)
        path = timed_path(
            "polyline", np.array([[0.0, 0.0, L], [0.0, 0.0, L + 1.0]]), 1.0, (0.1, 0.1)
        )
        assert self._pool is not None
        args: _Args = (manip, path, 0.0, (), "cl", None)
        self._pool.submit(_run, self.oracle, args, None)

    def close(self) -> None:
        """Stop the worker (a preview under way is cancelled)."""
        self._cancel.set()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
