"""Device settings: which backend plays each hardware role, the CAN bus, the drives' units.

Read from the ``[devices]`` table of the configuration TOML (everything else in that file is
the manipulator, :mod:`core.params`). Every key is checked and a bad one is named by its path,
e.g. ``devices.axes[2].node_id: must be 1 … 127``.

Units: a tendon axis converts shaft encoder counts to tendon pull-in (mm) through its spool,
``counts_per_mm = counts_per_rev · gear_ratio / (2π · spool_radius_mm)``; the insertion axis
through its lead screw, ``counts_per_mm = counts_per_rev · gear_ratio / lead_mm``. ``direction``
= −1 flips the sign for a motor wound the other way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import tomli_w

from core.errors import ParameterError
from core.params import (
    Manipulator,
    dataclass_from_table,
    manipulator_from_config,
    read_toml,
    tuple_from_list,
)

__all__ = [
    "AxisSettings",
    "BusSettings",
    "CanSettings",
    "DeviceSettings",
    "InterrogatorSettings",
    "config_toml",
    "default_axes",
    "devices_from_dict",
    "load_config",
]

STRAIN_BACKENDS = ("udp", "synthetic")
DRIVE_BACKENDS = ("canopen", "ideal")


@dataclass(frozen=True)
class AxisSettings:
    """One CiA 402 position drive: a tendon spool or the insertion stage."""

    name: str
    node_id: int
    role: str = "tendon"  # "tendon" | "insertion"
    tendon: int = -1  # index into the manipulator's tendons (role "tendon")
    counts_per_rev: int = 2048  # 512-line encoder, quadrature
    gear_ratio: float = 33.0
    spool_radius_mm: float = 5.0
    lead_mm: float = 2.0  # insertion: travel per output revolution
    direction: int = 1
    max_speed_mm_per_s: float = 40.0
    following_error_mm: float = 1.0
    following_error_timeout_ms: int = 10
    position_window_mm: float = 0.01
    rated_torque_mNm: float = 10.0
    #: the CAN bus the drive is on: "" the ``[devices.can]`` bus, else a ``[[devices.buses]]``
    #: entry's ``name``
    bus: str = ""
    #: the identity ``tendril doctor`` expects (0x1018 vendor-ID and product code); 0: any
    vendor_id: int = 0
    product_code: int = 0
    #: simulated testbed only: the node id the simulated drive really has (0: ``node_id``),
    #: to rehearse a rig whose configuration names a wrong node
    sim_node_id: int = 0

    def __post_init__(self) -> None:
        if not self.name or not isinstance(self.name, str):
            raise ParameterError("name", "must be a non-empty string")
        if not isinstance(self.node_id, int) or not 1 <= self.node_id <= 127:
            raise ParameterError("node_id", f"must be 1 … 127, got {self.node_id!r}")
        if self.role not in ("tendon", "insertion"):
            raise ParameterError("role", f"must be tendon or insertion, got {self.role!r}")
        if self.direction not in (1, -1):
            raise ParameterError("direction", f"must be 1 or -1, got {self.direction!r}")
        if not isinstance(self.counts_per_rev, int) or self.counts_per_rev <= 0:
            raise ParameterError("counts_per_rev", "must be a positive integer")
        for k in (
            "gear_ratio",
            "spool_radius_mm",
            "lead_mm",
            "max_speed_mm_per_s",
            "following_error_mm",
            "position_window_mm",
            "rated_torque_mNm",
        ):
            v = getattr(self, k)
            if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ParameterError(k, f"must be a positive number, got {v!r}")
        for k in ("vendor_id", "product_code"):
            v = getattr(self, k)
            if not isinstance(v, int) or not 0 <= v <= 0xFFFF_FFFF:
                raise ParameterError(k, f"must be an integer 0 … 0xFFFFFFFF (0: any), got {v!r}")
        if not isinstance(self.sim_node_id, int) or not 0 <= self.sim_node_id <= 127:
            raise ParameterError("sim_node_id", f"must be 0 … 127, got {self.sim_node_id!r}")
        if not isinstance(self.bus, str):
            raise ParameterError("bus", f"must name a bus (a string), got {self.bus!r}")
        if not isinstance(self.following_error_timeout_ms, int) or not (
            0 <= self.following_error_timeout_ms <= 65535
        ):
            raise ParameterError("following_error_timeout_ms", "must be an integer 0 … 65535")

    @property
    def counts_per_mm(self) -> float:
        """Encoder counts per mm of tendon pull-in (or of stage travel)."""
        if self.role == "insertion":
            return self.counts_per_rev * self.gear_ratio / self.lead_mm
        return self.counts_per_rev * self.gear_ratio / (2.0 * math.pi * self.spool_radius_mm)

    def to_counts(self, mm: float) -> int:
        return round(self.direction * mm * self.counts_per_mm)

    def to_mm(self, counts: int) -> float:
        return self.direction * counts / self.counts_per_mm

    def torque_to_tension_N(self, torque_permille: int) -> float:
        """Tendon tension from the drive's torque actual (‰ of the motor's rated torque)."""
        out_mNm = torque_permille / 1000.0 * self.rated_torque_mNm * self.gear_ratio
        return self.direction * out_mNm / self.spool_radius_mm  # mN·m / mm = N

    def tension_to_torque(self, tension_N: float) -> int:
        out_mNm = self.direction * tension_N * self.spool_radius_mm
        permille = out_mNm / (self.rated_torque_mNm * self.gear_ratio) * 1000.0
        return int(max(-32768, min(32767, round(permille))))


@dataclass(frozen=True)
class BusSettings:
    """A further CAN bus (``[[devices.buses]]``): its name (what an axis's ``bus`` says), its
    python-can interface and channel, its bit rate (0: ``can.bitrate``). The timing (SYNC
    cycle, heartbeats, time-outs, ``max_load``) is ``[devices.can]``'s, for every bus; each bus
    has its own SYNC and its own budget."""

    name: str
    channel: str
    interface: str = ""  # "": can.interface
    bitrate: int = 0  # 0: can.bitrate

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError("name", "must be a non-empty string")
        if not isinstance(self.channel, str) or not self.channel:
            raise ParameterError("channel", "must name the interface's channel, e.g. can1")
        if not isinstance(self.interface, str):
            raise ParameterError("interface", "must name a python-can interface")
        if not isinstance(self.bitrate, int) or not (
            self.bitrate == 0 or 10_000 <= self.bitrate <= 1_000_000
        ):
            raise ParameterError("bitrate", "must be 0 (can.bitrate) or 10000 … 1000000")


@dataclass(frozen=True)
class CanSettings:
    """The CAN bus (any python-can interface) and the drives' cyclic timing."""

    interface: str = "virtual"  # python-can interface name: virtual, socketcan, pcan, kvaser, …
    channel: str = "tendril"
    bitrate: int = 1_000_000
    operation_mode: str = "csp"  # "csp" (mode 8) or "ip" (interpolated position, mode 7)
    heartbeat_ms: int = 50  # producer heartbeat time written to every drive (0x1017)
    heartbeat_timeout_ms: int = 150  # consumer: no heartbeat for this long → fault
    feedback_timeout_ms: float = 40.0  # a SYNC unanswered (no TPDO1) this long → fault
    sdo_timeout_s: float = 0.5
    #: the share of the bus the cyclic traffic may take (``drivers.canbus.budget``); above
    #: it the configuration is refused at start-up, with the figure
    max_load: float = 0.7
    #: the drives' cycle in loop ticks: set-points and SYNC every N-th tick (the loop senses
    #: and controls every tick; the drives interpolate between set-points). 2 puts the
    #: testbed's 5 axes at 500 Hz on the bus under a 1 kHz loop (66 % of 1 Mbit/s)
    cycle_divider: int = 1

    def __post_init__(self) -> None:
        if not self.interface:
            raise ParameterError("interface", "must name a python-can interface")
        if not isinstance(self.bitrate, int) or not 10_000 <= self.bitrate <= 1_000_000:
            raise ParameterError("bitrate", "must be an integer 10000 … 1000000 (classic CAN)")
        if not isinstance(self.max_load, int | float) or not 0 < self.max_load <= 1:
            raise ParameterError("max_load", "must be within 0 … 1 (a share of the bus)")
        if not isinstance(self.cycle_divider, int) or not 1 <= self.cycle_divider <= 10:
            raise ParameterError("cycle_divider", "must be an integer 1 … 10 (loop ticks)")
        if self.operation_mode not in ("csp", "ip"):
            raise ParameterError(
                "operation_mode", f"must be csp or ip, got {self.operation_mode!r}"
            )
        if not isinstance(self.heartbeat_ms, int) or not 1 <= self.heartbeat_ms <= 65535:
            raise ParameterError("heartbeat_ms", "must be an integer 1 … 65535")
        if not isinstance(self.heartbeat_timeout_ms, int) or (
            self.heartbeat_timeout_ms <= self.heartbeat_ms
        ):
            raise ParameterError(
                "heartbeat_timeout_ms",
                f"must be an integer above heartbeat_ms ({self.heartbeat_ms})",
            )
        if (
            not isinstance(self.feedback_timeout_ms, int | float)
            or not self.feedback_timeout_ms > 0
        ):
            raise ParameterError("feedback_timeout_ms", "must be a positive number (ms)")
        if not isinstance(self.bitrate, int) or self.bitrate <= 0:
            raise ParameterError("bitrate", "must be a positive integer")
        if not isinstance(self.sdo_timeout_s, int | float) or not 0 < self.sdo_timeout_s <= 10:
            raise ParameterError("sdo_timeout_s", "must be within (0, 10] s")


INTERROGATOR_PROTOCOLS = ("tendril", "hyperion")


@dataclass(frozen=True)
class InterrogatorSettings:
    """The FBG interrogator: its protocol, where its data arrive (and, simulated, how fast
    they are sent).

    ``protocol = "tendril"``: Tendril's UDP datagram (docs/protocols.md), received on
    ``host:port``. ``protocol = "hyperion"``: a Luna Hyperion instrument (si155, si255, x55 on
    Hyperion firmware) at ``host``, commands on ``command_port``, peaks on ``stream_port``
    (simulated: the simulated instrument listens on free ports of ``host`` instead). Either way
    peaks are assigned to gratings by window (``channels``, ``peak_window_nm``)."""

    protocol: str = "tendril"
    host: str = "127.0.0.1"
    port: int = 0  # 0: any free port (the simulated interrogator is told which)
    command_port: int = 51971  # hyperion: the instrument's command port
    stream_port: int = 51972  # hyperion: the instrument's peak stream
    #: the instrument's channel (1-based) of each fibre, in the layout's fibre order; empty:
    #: fibre a on 1, b on 2, …
    channels: tuple[int, ...] = ()
    #: the temperature reference grating's channel (0: the first fibre's)
    reference_channel: int = 0
    #: half-width of each grating's window around λ₀ for its peak, nm; 0: 0.45 × the closest
    #: two λ₀ on one channel (windows never overlap), at most ``plausible_nm``
    peak_window_nm: float = 0.0
    sim_rate_hz: float = 1000.0
    stale_ms: float = 50.0  # no new sample for this long → stale (an interlock in the loop)
    #: the interrogator's address, "host" or "host:port": datagrams from anyone else are
    #: dropped (counted). Empty: on the simulated testbed its own socket; on hardware, any
    #: sender (the server logs a warning: set it)
    source: str = ""
    #: a sample with a grating's wavelength farther than this from its λ₀ is not used, nm
    plausible_nm: float = 20.0

    def __post_init__(self) -> None:
        if self.protocol not in INTERROGATOR_PROTOCOLS:
            raise ParameterError(
                "protocol", f"unknown protocol {self.protocol!r} (known: tendril, hyperion)"
            )
        for k in ("port", "command_port", "stream_port"):
            v = getattr(self, k)
            if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= 65535:
                raise ParameterError(k, f"must be 0 … 65535, got {v!r}")
        for i, c in enumerate(self.channels):
            if not isinstance(c, int) or isinstance(c, bool) or not 1 <= c <= 64:
                raise ParameterError(f"channels[{i}]", f"must be a channel 1 … 64, got {c!r}")
        if not isinstance(self.reference_channel, int) or not 0 <= self.reference_channel <= 64:
            raise ParameterError("reference_channel", "must be a channel 1 … 64 (0: the first)")
        if not isinstance(self.peak_window_nm, int | float) or not (
            0 <= self.peak_window_nm <= 200
        ):
            raise ParameterError("peak_window_nm", "must be within 0 … 200 nm (0: automatic)")
        if not isinstance(self.sim_rate_hz, int | float) or not 100 <= self.sim_rate_hz <= 20000:
            raise ParameterError("sim_rate_hz", "must be within 100 … 20000 Hz")
        if not isinstance(self.stale_ms, int | float) or not self.stale_ms > 0:
            raise ParameterError("stale_ms", "must be a positive number")
        if not isinstance(self.plausible_nm, int | float) or not 0 < self.plausible_nm <= 200:
            raise ParameterError("plausible_nm", "must be within 0 … 200 nm")
        if not isinstance(self.source, str):
            raise ParameterError("source", "must be a string: host or host:port")
        self.source_address()  # checked now

    def source_address(self) -> tuple[str, int | None] | None:
        """``source`` as (host, port or None); None when it is empty."""
        if not self.source:
            return None
        host, _, port = self.source.rpartition(":") if ":" in self.source else (self.source, "", "")
        try:
            p = int(port) if port else None
        except ValueError:
            p = -1
        if not host or (p is not None and not 1 <= p <= 65535):
            raise ParameterError("source", f"must be host or host:port, got {self.source!r}")
        return host, p


@dataclass(frozen=True)
class DeviceSettings:
    """Backends by name: ``strain_source`` udp | synthetic; ``drives`` canopen | ideal.

    ``simulate = true`` (the default) also starts the simulated devices that speak the real
    protocols: the simulated interrogator sending to ``interrogator.port`` and simulated CiA 402
    nodes on the CAN bus, both moved by the simulated testbed's physics."""

    simulate: bool = True
    strain_source: str = "udp"
    drives: str = "canopen"
    interrogator: InterrogatorSettings = field(default_factory=InterrogatorSettings)
    can: CanSettings = field(default_factory=CanSettings)
    axes: tuple[AxisSettings, ...] = ()
    #: further CAN buses beside ``can`` (an axis names its bus)
    buses: tuple[BusSettings, ...] = ()
    sim_process: bool = True  # simulated devices in their own process (CAN over UdpPairBus)
    physics_rate_hz: float = 100.0  # simulated testbed: true-shape solves per second at most
    seed: int = 0  # simulated testbed: noise seed
    # Simulated devices only: added to the bounds that time them (the drives' heartbeat
    # consumer time and TPDO1 feedback timeout, the loop's FBG stale bound). They share the
    # host's CPUs, and a host can take those away: on this VM class a FIFO-20 probe on each
    # vCPU saw gaps of 100 ms with as much hypervisor steal in /proc/stat (on one vCPU or both
    # at once), and the simulated drives' heartbeats were 160 ms apart then. Devices with CPUs
    # of their own are held to the configured bounds alone.
    sim_stall_allowance_ms: int = 250

    def __post_init__(self) -> None:
        if (
            not isinstance(self.physics_rate_hz, int | float)
            or not 10 <= self.physics_rate_hz <= 2000
        ):
            raise ParameterError("physics_rate_hz", "must be within 10 … 2000 Hz")
        if not isinstance(self.sim_stall_allowance_ms, int) or not (
            0 <= self.sim_stall_allowance_ms <= 10_000
        ):
            raise ParameterError("sim_stall_allowance_ms", "must be an integer 0 … 10000 ms")
        for k in ("simulate", "sim_process"):
            if not isinstance(getattr(self, k), bool):
                raise ParameterError(k, "must be true or false")
        if self.strain_source not in STRAIN_BACKENDS:
            raise ParameterError(
                "strain_source", f"unknown backend {self.strain_source!r} (known: udp, synthetic)"
            )
        if self.drives not in DRIVE_BACKENDS:
            raise ParameterError(
                "drives", f"unknown backend {self.drives!r} (known: canopen, ideal)"
            )
        names = [b.name for b in self.buses]
        if len(set(names)) != len(names):
            raise ParameterError("buses", f"names must be unique, got {names}")
        for i, a in enumerate(self.axes):
            if a.bus and a.bus not in names:
                known = ", ".join(names) if names else "none: only [devices.can]"
                raise ParameterError(
                    f"axes[{i}].bus", f"no bus {a.bus!r} in [[devices.buses]] (known: {known})"
                )
        for bus in ["", *names]:
            ids = [a.node_id for a in self.axes if a.bus == bus]
            if len(set(ids)) != len(ids):
                on = f" on bus {bus!r}" if bus else ""
                raise ParameterError("axes", f"node ids must be unique{on}, got {ids}")
        if sum(a.role == "insertion" for a in self.axes) > 1:
            raise ParameterError("axes", "at most one insertion axis")

    def bus_settings(self, name: str) -> CanSettings:
        """The ``CanSettings`` of bus ``name`` ("": ``can`` itself): its interface, channel and
        bit rate, the timing of ``can``."""
        if not name:
            return self.can
        b = next(x for x in self.buses if x.name == name)
        return replace(
            self.can,
            interface=b.interface or self.can.interface,
            channel=b.channel,
            bitrate=b.bitrate or self.can.bitrate,
        )

    def bus_names(self, manip: Manipulator) -> list[str]:
        """The buses with axes on them, ``can`` ("") first, then in ``buses`` order."""
        used = {a.bus for a in self.axes_for(manip)}
        return [n for n in ["", *(b.name for b in self.buses)] if n in used]

    def stall_allowance_ms(self) -> int:
        """What the bounds that time the devices get added: ``sim_stall_allowance_ms`` with
        simulated devices, else 0."""
        return self.sim_stall_allowance_ms if self.simulate else 0

    def drive_timing(self) -> CanSettings:
        """The CAN settings the master supervises with: the configured heartbeat consumer time
        and feedback timeout, each widened by :meth:`stall_allowance_ms`."""
        extra = self.stall_allowance_ms()
        if not extra:
            return self.can
        return replace(
            self.can,
            heartbeat_timeout_ms=self.can.heartbeat_timeout_ms + extra,
            feedback_timeout_ms=self.can.feedback_timeout_ms + extra,
        )

    def axes_for(self, manip: Manipulator) -> tuple[AxisSettings, ...]:
        """The configured axes, or the default set (one per tendon + the stage); checked
        against the manipulator: every tendon exactly once, one insertion axis."""
        axes = self.axes or default_axes(manip)
        p = sum(len(s.tendons) for s in manip.segments)
        tendons = sorted(a.tendon for a in axes if a.role == "tendon")
        if tendons != list(range(p)):
            raise ParameterError(
                "devices.axes", f"need one tendon axis for each tendon 0 … {p - 1}, got {tendons}"
            )
        if sum(a.role == "insertion" for a in axes) != 1:
            raise ParameterError("devices.axes", "need exactly one insertion axis")
        return axes


def default_axes(manip: Manipulator) -> tuple[AxisSettings, ...]:
    """Nodes 1 … p for the tendons (in the manipulator's order), node p + 1 for the stage."""
    p = sum(len(s.tendons) for s in manip.segments)
    axes = [AxisSettings(name=f"tendon{k}", node_id=k + 1, tendon=k) for k in range(p)]
    axes.append(
        AxisSettings(
            name="insertion",
            node_id=p + 1,
            role="insertion",
            max_speed_mm_per_s=manip.insertion.max_speed_mm_per_s * 1.5,
        )
    )
    return tuple(axes)


def _int_tuple(path: str, v: Any) -> tuple[int, ...]:
    if not isinstance(v, list | tuple):
        raise ParameterError(path, f"must be a list of channels, got {v!r}")
    return tuple(v)


def devices_from_dict(data: Mapping[str, Any], path: str = "devices") -> DeviceSettings:
    def axis(p: str, v: Any) -> AxisSettings:
        return dataclass_from_table(p, v, AxisSettings)  # type: ignore[no-any-return]

    return dataclass_from_table(  # type: ignore[no-any-return]
        path,
        data,
        DeviceSettings,
        {
            "interrogator": lambda p, v: dataclass_from_table(
                p, v, InterrogatorSettings, {"channels": _int_tuple}
            ),
            "can": lambda p, v: dataclass_from_table(p, v, CanSettings),
            "axes": lambda p, v: tuple_from_list(p, v, axis),
            "buses": lambda p, v: tuple_from_list(
                p, v, lambda q, w: dataclass_from_table(q, w, BusSettings)
            ),
        },
    )


def load_config(
    path: str | Path | None, preset: str | None = None
) -> tuple[Manipulator, DeviceSettings]:
    """The manipulator and the device settings of one TOML file (None: the built-in ``preset``,
    the testbed by default, on simulated devices). ``preset`` (``--preset``): the built-in
    manipulator the file's tables are laid over, as its ``preset`` key (both given: the same)."""
    if path is None:
        return manipulator_from_config({"preset": preset or "testbed"}), DeviceSettings()
    data = read_toml(path)
    if preset is not None:
        said = data.get("preset", preset)
        if said != preset:
            raise ParameterError(
                "preset", f"--preset {preset}, but {Path(path).name} says preset = {said!r}"
            )
        data["preset"] = preset
    devices = devices_from_dict(data.pop("devices", {}))
    manip = manipulator_from_config(data)
    devices.axes_for(manip)  # checked against the manipulator now, not at the first tick
    return manip, devices


_DERIVED = ("length_mm", "bending_stiffness_Nmm2", "axial_stiffness_N")


def _toml_value(v: Any) -> Any:
    """Plain data TOML can hold: ``None`` left out (the loader's default), tuples as lists."""
    if isinstance(v, Mapping):
        return {k: _toml_value(x) for k, x in v.items() if x is not None}
    if isinstance(v, list | tuple):
        return [_toml_value(x) for x in v]
    return v


def config_toml(manip: Manipulator, devices: DeviceSettings, header: str = "") -> str:
    """The whole configuration as a TOML file that :func:`load_config` reads back to the same
    manipulator and devices (``preset = "none"``: every field written, none from a preset).
    ``header``: comment lines put first."""
    m = manip.to_dict()
    for k in _DERIVED:
        m.pop(k, None)
    m["fbg"].pop("strain_order", None)
    body = tomli_w.dumps(_toml_value({"preset": "none", **m, "devices": asdict(devices)}))
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    return "\n".join([*lines, body]) if lines else body
