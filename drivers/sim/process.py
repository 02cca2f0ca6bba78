"""The simulated devices in a process of their own (``python -m drivers.sim.process``).

The simulated testbed's physics and devices cost CPU a real testbed does not; in the loop's
process they stall it (measured: with the physics thread beside a 1 kHz loop, TPDO answers
arrived more than 3 SYNCs late within the first 10 ms). Here they run apart and are reached
the way real devices are: CAN frames over :class:`~drivers.canbus.UdpPairBus`, FBG datagrams
over UDP, both on 127.0.0.1.

Protocol with the parent, one JSON object per line: the parent writes the set-up on stdin
(``{"manipulator": …, "devices": …, "can_ports": {bus: A}, "fbg_port": P}``: a pair bus
per configured CAN bus); the child answers
``{"ready": true}`` once its drives listen, then takes commands (``{"inject_drive": name,
"fault": f, "code": c}``, ``{"inject_fbg": f}``, ``{"loads": {environment, tip_loads,
obstacles}}`` (what the shaft can touch: core.scenario.loads_from_dict), ``{"status": true}``)
and answers each with
one line (``{"ok": …}`` or ``{"error": "…"}``). End of stdin (the parent closed it, or died)
or SIGTERM stops the child.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from core.contact import ExternalLoads
from core.params import Manipulator, manipulator_from_dict
from drivers.base import Device
from drivers.canbus import UdpPairBus
from drivers.config import DeviceSettings, devices_from_dict
from drivers.errors import DeviceFaultError, SimStartError

__all__ = ["SimProcess", "SimStartError", "main"]


def _settings_dict(settings: DeviceSettings) -> dict[str, Any]:
    from dataclasses import asdict

    return asdict(settings)


class SimProcess(Device):
    """The parent's handle on the simulated devices' process (a
    :class:`drivers.backends.Simulator`)."""

    in_process = False

    def __init__(
        self,
        manip: Manipulator,
        settings: DeviceSettings,
        can_ports: dict[str, int],
        fbg_port: int,
        fbg_source_port: int = 0,
        can_source_ports: dict[str, int] | None = None,
    ) -> None:
        super().__init__("sim-testbed")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "drivers.sim.process"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        self._lock = threading.Lock()
        setup = {
            "manipulator": manip.to_dict(),
            "devices": _settings_dict(settings),
            "can_ports": can_ports,
            "fbg_port": fbg_port,
            "fbg_source_port": fbg_source_port,
            "can_source_ports": can_source_ports or {},
        }
        try:
            reply = self._call(setup, timeout_s=30.0)
        except DeviceFaultError as e:
            try:
                code = self._proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=5.0)
                raise e from None
            raise SimStartError(
                self.name, f"ended before it was ready (exit code {code})", code
            ) from e
        if not reply.get("ready"):
            raise DeviceFaultError(self.name, f"did not start: {reply}")
        #: the simulated Hyperion's (command, stream) ports, when the interrogator is one
        hp = reply.get("hyperion_ports")
        self._hyperion_ports: tuple[int, int] | None = (int(hp[0]), int(hp[1])) if hp else None

    def _call(self, msg: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
        with self._lock:
            if self._proc.poll() is not None:
                raise DeviceFaultError(self.name, f"process exited with {self._proc.returncode}")
            assert self._proc.stdin is not None and self._proc.stdout is not None
            try:
                self._proc.stdin.write(json.dumps(msg) + "\n")
                self._proc.stdin.flush()
            except BrokenPipeError as e:
                raise DeviceFaultError(self.name, "process is gone") from e
            result: list[str] = []
            reader = threading.Thread(target=lambda: result.append(self._proc.stdout.readline()))  # type: ignore[union-attr]
            reader.start()
            reader.join(timeout_s)
            if not result or not result[0]:
                raise DeviceFaultError(
                    self.name, f"no answer to {next(iter(msg))!r} in {timeout_s} s"
                )
            reply: dict[str, Any] = json.loads(result[0])
        if "error" in reply:
            raise DeviceFaultError(self.name, str(reply["error"]))
        return reply

    def inject_drive(self, name: str, fault: str, code: int = 0x2310) -> None:
        self._call({"inject_drive": name, "fault": fault, "code": code})

    def inject_fbg(self, fault: str, index: int = 0, scans: int = 1) -> None:
        self._call({"inject_fbg": fault, "index": index, "scans": scans})

    def set_loads(self, loads: dict[str, Any]) -> None:
        """What the shaft can touch (a scenario's ``environment``, ``tip_loads`` and stiff
        ``obstacles``; validated in the child, a bad field refused with its name)."""
        self._call({"loads": loads})

    def set_world(self, loads: ExternalLoads) -> None:
        self.set_loads(loads.to_dict())

    def strains_ue(self) -> np.ndarray:
        raise DeviceFaultError(self.name, "the synthetic strain source needs in-process simulation")

    def serve_interrogator(self, port: int, host: str, rate_hz: float, source_port: int) -> None:
        """Nothing to do: the process sends to the port it was given when it started."""

    def hyperion_ports(self, host: str, rate_hz: float, channels: Sequence[int]) -> tuple[int, int]:
        if self._hyperion_ports is None:
            raise DeviceFaultError(self.name, "no simulated Hyperion was started")
        return self._hyperion_ports

    def status(self) -> dict[str, Any]:
        return self._call({"status": True})["ok"]  # type: ignore[no-any-return]

    def _shutdown(self) -> None:
        try:
            if self._proc.stdin is not None:
                self._proc.stdin.close()
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(timeout=5.0)
        if self._proc.stdout is not None:
            self._proc.stdout.close()


def main() -> int:
    from drivers.sim.rig import SimRig

    # The drives must answer each SYNC within a tick while the physics thread computes: hand
    # the GIL over every 0.2 ms instead of the default 5 ms.
    sys.setswitchinterval(0.0002)
    # Scheduling (where allowed, e.g. root or CAP_SYS_NICE): SCHED_FIFO 5, under the loop's 10,
    # on the CPUs the loop leaves (below). The simulated devices stand in for hardware with
    # CPUs of their own, which no load on the host delays; at normal priority (nice 5, 0, −5,
    # −10 were all tried) a burst of the server or of browsers starting pages starved their
    # heartbeats past the 150 ms consumer time and the loop faulted. They did once inherit the
    # loop's FIFO 10 and starved the server (telemetry p99 0.1–0.6 s at 1 kHz); the server has
    # since become cheap enough (orjson) to share the CPU with them. Without the right: nice 0.
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
    except (OSError, AttributeError):
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    others = os.environ.get("TENDRIL_NON_RT_CPUS")
    if others:  # keep off the real-time loop's CPU (set by the loop's worker, our parent)
        os.sched_setaffinity(0, {int(c) for c in others.split(",")})
    signal.signal(signal.SIGTERM, lambda *_: sys.stdin.close())
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when we stop

    def say(obj: dict[str, Any]) -> None:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()

    line = sys.stdin.readline()
    if not line:
        return 0
    setup = json.loads(line)
    manip = manipulator_from_dict(setup["manipulator"])
    settings = devices_from_dict(setup["devices"])
    axes = settings.axes_for(manip)
    sources = setup.get("can_source_ports") or {}
    buses: dict[str, Any] = {
        name: UdpPairBus(
            peer_port=int(port),
            port=int(sources.get(name) or 0),
            bitrate=settings.bus_settings(name).bitrate,
        )
        for name, port in setup["can_ports"].items()
    }
    rig = SimRig(
        manip, axes, bus=buses, seed=settings.seed, physics_rate_hz=settings.physics_rate_hz
    )
    ready: dict[str, Any] = {"ready": True}
    if settings.interrogator.protocol == "hyperion" and settings.strain_source == "udp":
        sim = rig.start_hyperion(
            settings.interrogator.host,
            settings.interrogator.sim_rate_hz,
            settings.interrogator.channels,
        )
        ready["hyperion_ports"] = list(sim.ports)
    elif setup.get("fbg_port"):
        rig.start_interrogator(
            int(setup["fbg_port"]),
            settings.interrogator.host,
            settings.interrogator.sim_rate_hz,
            source_port=int(setup.get("fbg_source_port") or 0),
        )
    # The start-up heap (numpy, scipy, canopen's object dictionaries) out of the collector's
    # reach, as the loop's worker does: a full collection walks it holding the GIL, and every
    # simulated device of this process waits meanwhile (their heartbeats among them).
    gc.collect()
    gc.freeze()
    say(ready)
    try:
        for raw in sys.stdin:
            try:
                cmd = json.loads(raw)
                if "inject_drive" in cmd:
                    rig.inject_drive(
                        cmd["inject_drive"], cmd["fault"], int(cmd.get("code", 0x2310))
                    )
                    say({"ok": True})
                elif "inject_fbg" in cmd:
                    rig.inject_fbg(
                        cmd["inject_fbg"], int(cmd.get("index", 0)), int(cmd.get("scans", 1))
                    )
                    say({"ok": True})
                elif "loads" in cmd:
                    from core.scenario import loads_from_dict

                    rig.set_loads(loads_from_dict(cmd["loads"]))
                    say({"ok": True})
                elif "status" in cmd:
                    say({"ok": rig.status()})
                else:
                    say({"error": f"unknown command {sorted(cmd)}"})
            except (KeyError, ValueError, TypeError, DeviceFaultError) as e:
                say({"error": str(e)})
    except (ValueError, OSError):
        pass  # stdin closed by SIGTERM
    finally:
        rig.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
