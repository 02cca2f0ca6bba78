"""Where the processes run on a small machine: the real-time worker takes the last CPU, the
others keep off it (``server/rt/worker.py`` reads the variables set here when it starts)."""

from __future__ import annotations

import os

__all__ = ["leave_last_cpu_to_the_loop"]


def leave_last_cpu_to_the_loop() -> None:
    """The server process keeps off the CPU the real-time worker takes (see rt/worker.py);
    ``TENDRIL_RT_CPU=none`` leaves the placement to the OS."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) >= 2 and os.environ.get("TENDRIL_RT_CPU", "") != "none":
        os.environ["TENDRIL_RT_CPU"] = str(cpus[-1])  # read by the worker when it starts
        os.environ["TENDRIL_NON_RT_CPUS"] = ",".join(str(c) for c in cpus[:-1])
        os.sched_setaffinity(0, set(cpus[:-1]))
