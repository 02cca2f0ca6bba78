"""The bring-up check of a rig (``tendril doctor``): what a lab checks before a session, line
by line, each with what was expected, what was found, and what to do when they differ.

1. each CAN bus's cyclic load fits its budget (``can.max_load``);
2. the devices open (the interrogator connects, each bus opens; the drives are not configured
   yet, so that each node is checked on its own);
3. the interrogator answers (a Hyperion's handshake: ready, serial number, channels, scan
   speed) and streams at its rate;
4. each grating's reading sits in its window around λ₀;
5. each drive answers at its node id with a CiA 402 device type (0x1000) and the identity
   configured (0x1018 vendor-ID and product code, when given);
6. configured, each drive's PDO mapping reads back as written (0x1400/0x1600 RPDO1,
   0x1800/0x1A00 TPDO1);
7. each drive's heartbeat arrives and says operational.

A line that cannot be checked because an earlier one failed says so (not ok). Nothing moves:
the drives stay disabled.
"""

from __future__ import annotations

import contextlib
import math
import struct
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import canopen
import numpy as np

from core.errors import ParameterError
from core.params import Manipulator
from drivers.cia402.buses import DriveBuses
from drivers.cia402.master import DriveNetwork, nmt_label
from drivers.cia402.od import DEVICE_TYPE_402_SERVO
from drivers.cia402.protocol import MODE_CSP, NmtState, cob_rpdo1, cob_tpdo1
from drivers.cia402.roles import CanopenAxes
from drivers.config import DeviceSettings
from drivers.devices import Devices, bus_budgets, open_devices
from drivers.errors import DeviceFaultError
from drivers.interrogator.peaks import PeakAssigner

__all__ = ["CheckLine", "bring_up_check"]


@dataclass(frozen=True)
class CheckLine:
    what: str
    expected: str
    found: str
    ok: bool
    #: what to do when not ok ("" when ok)
    fix: str = ""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _line(
    out: list[CheckLine], what: str, expected: str, found: str, ok: bool, fix: str = ""
) -> bool:
    out.append(CheckLine(what, expected, found, ok, "" if ok else fix))
    return ok


def _budget(manip: Manipulator, settings: DeviceSettings, out: list[CheckLine]) -> None:
    if settings.drives != "canopen":
        return
    limit = settings.can.max_load
    for name, load in bus_budgets(manip, settings).items():
        bus = settings.bus_settings(name)
        ok = load.fraction <= limit
        top = load.max_rate_hz(limit, settings.can.heartbeat_ms)
        _line(
            out,
            f"CAN bus {name or 'can'} ({bus.interface} {bus.channel}): load",
            f"≤ {100 * limit:.0f} % of {bus.bitrate / 1e6:g} Mbit/s",
            f"{load.axes} axes at {load.rate_hz:g} Hz: {100 * load.fraction:.0f} %",
            ok,
            f"at most {top:.0f} Hz with these axes on it: move axes to another bus "
            "([[devices.buses]], an axis's bus), lower control.rate_hz or raise "
            "can.cycle_divider",
        )


def _interrogator(
    manip: Manipulator, settings: DeviceSettings, dev: Devices, out: list[CheckLine]
) -> None:
    ic = settings.interrogator
    rx = dev.strain
    info: dict[str, Any] = dict(getattr(rx, "info", None) or {})
    if info:
        _line(
            out,
            "interrogator: Hyperion handshake",
            "ready; serial, channels, scan speed",
            f"ready {info['ready']}, serial {info['serial_number']}, {info['channel_count']} "
            f"channels, {info['laser_scan_speed_hz']} Hz, firmware "
            f"{info['firmware_version'] or '?'}",
            bool(info["ready"]),
            "the instrument is not ready: wait for its start-up, or check it in its own tool",
        )
        want_hz = float(info["laser_scan_speed_hz"])
    else:
        want_hz = ic.sim_rate_hz if settings.simulate else manip.control.rate_hz
    rx.drain()
    n0 = rx.statistics().get("received", 0)
    t0 = time.monotonic()
    time.sleep(1.0)
    n1 = rx.statistics().get("received", 0)
    rate = (n1 - n0) / (time.monotonic() - t0)
    where = (
        f"{ic.host}:{ic.stream_port}"
        if ic.protocol == "hyperion"
        else f"UDP port {getattr(rx, 'address', ('', ic.port))[1]}"
    )
    ok = _line(
        out,
        f"interrogator: stream ({ic.protocol}, {where})",
        f"≥ {0.9 * want_hz:.0f} samples/s"
        + ("" if info or settings.simulate else " (the loop's rate)"),
        f"{rate:.0f} samples/s",
        rate >= 0.9 * want_hz,
        "no samples: is the interrogator on, and sending to this host and port "
        "(devices.interrogator host, port, source; a firewall)?"
        if rate == 0
        else "too few samples: the interrogator's rate is below the loop's; set it higher",
    )
    samples = rx.drain()
    lam0 = np.array(manip.fbg.reference_wavelengths_nm, dtype=float)
    n = len(lam0)
    try:
        window = PeakAssigner(
            manip.fbg, ic.channels, ic.reference_channel, ic.peak_window_nm, ic.plausible_nm
        ).window_nm
    except ParameterError:
        window = ic.plausible_nm
    if not ok or not samples:
        for k in range(n):
            _line(
                out,
                _grating(manip, k),
                f"λ₀ {lam0[k]:.3f} ± {window:.2f} nm",
                "not checked (no samples)",
                False,
                "get the stream going first (the line above)",
            )
        return
    lam = np.array([s.wavelengths_nm[:n] for s in samples], dtype=float)
    for k in range(n):
        col = lam[:, k]
        good = col[np.isfinite(col)]
        gone = len(col) - len(good)
        if not len(good):
            _line(
                out,
                _grating(manip, k),
                f"λ₀ {lam0[k]:.3f} ± {window:.2f} nm",
                f"no peak in its window in {len(col)} samples",
                False,
                "the grating is dark or its λ₀ is wrong: check the fibre's connector and "
                "channel (devices.interrogator.channels), set fbg.reference_wavelengths_nm "
                "from the instrument's peaks, then tare",
            )
            continue
        med = float(np.median(good))
        off = med - lam0[k]
        _line(
            out,
            _grating(manip, k),
            f"λ₀ {lam0[k]:.3f} ± {window:.2f} nm",
            f"{med:.3f} nm ({off:+.3f})" + (f", missing in {gone} of {len(col)}" if gone else ""),
            abs(off) <= window and gone == 0,
            "outside its window: the shaft is bent (straighten it) or λ₀ is not this "
            "grating's (fbg.reference_wavelengths_nm); then tare",
        )


def _grating(manip: Manipulator, k: int) -> str:
    nf = len(manip.fbg.fibres)
    st, fib = divmod(k, nf)
    return (
        f"grating {k} (station {st + 1} at {manip.fbg.stations_mm[st]:g} mm, fibre "
        f"{manip.fbg.fibres[fib].name})"
    )


def _networks(dev: Devices) -> list[DriveNetwork]:
    t = dev.tendons
    if not isinstance(t, CanopenAxes):
        return []
    net = t.network
    return list(net.networks) if isinstance(net, DriveBuses) else [net]


def _u32(node: canopen.RemoteNode, index: int, sub: int) -> int:
    return int(struct.unpack("<I", node.sdo.upload(index, sub)[:4].ljust(4, b"\0"))[0])


def _u8(node: canopen.RemoteNode, index: int, sub: int) -> int:
    return int(node.sdo.upload(index, sub)[0])


def _identities(dev: Devices, out: list[CheckLine]) -> bool:
    all_ok = True
    for net in _networks(dev):
        for ax in net.axes:
            s, nid = ax.s, ax.s.node_id
            node = net.nodes[nid]
            want = "CiA 402 (0x1000 = 0x…0192)"
            if s.vendor_id:
                want += f", vendor 0x{s.vendor_id:08X}"
            if s.product_code:
                want += f", product 0x{s.product_code:08X}"
            what = f"drive {s.name}: node {nid}{f' on bus {s.bus}' if s.bus else ''}"
            try:
                dtype = _u32(node, 0x1000, 0)
                ident = [_u32(node, 0x1018, i) for i in (1, 2, 3, 4)]
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as e:
                all_ok &= _line(
                    out,
                    what,
                    want,
                    f"no answer ({e})",
                    False,
                    f"nothing answers at node {nid}: check the drive's node id (its DIP "
                    "switches or its own tool), its power and the bus wiring and termination; "
                    "or set this axis's node_id",
                )
                continue
            ok = dtype & 0xFFFF == DEVICE_TYPE_402_SERVO & 0xFFFF
            ok &= not s.vendor_id or ident[0] == s.vendor_id
            ok &= not s.product_code or ident[1] == s.product_code
            all_ok &= _line(
                out,
                what,
                want,
                f"device type 0x{dtype:08X}, vendor 0x{ident[0]:08X}, product 0x{ident[1]:08X}"
                f", revision 0x{ident[2]:08X}, serial {ident[3]}",
                ok,
                "another device answers at this node id: set the axis's node_id (or its "
                "vendor_id / product_code) to the drive's",
            )
    return all_ok


def _pdo_mapping(dev: Devices, out: list[CheckLine]) -> None:
    for net in _networks(dev):
        target = 0x607A0020 if net.mode == MODE_CSP else 0x60C10120
        for ax in net.axes:
            nid = ax.s.node_id
            node = net.nodes[nid]
            want_r = [0x60400010, target]
            want_t = [0x60410010, 0x60640020, 0x60770010]
            try:
                r = [_u32(node, 0x1600, i) for i in range(1, _u8(node, 0x1600, 0) + 1)]
                t = [_u32(node, 0x1A00, i) for i in range(1, _u8(node, 0x1A00, 0) + 1)]
                cob_r, cob_t = _u32(node, 0x1400, 1), _u32(node, 0x1800, 1)
                tt_r, tt_t = _u8(node, 0x1400, 2), _u8(node, 0x1800, 2)
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as e:
                _line(out, f"drive {ax.s.name}: PDO mapping", "reads back", f"{e}", False, "")
                continue
            got = (r, t, cob_r & 0x7FF, cob_t & 0x7FF, tt_r, tt_t)
            want = (want_r, want_t, cob_rpdo1(nid), cob_tpdo1(nid), 1, 1)

            def fmt(m: list[int]) -> str:
                return " ".join(f"{x:08X}" for x in m)

            _line(
                out,
                f"drive {ax.s.name}: PDO mapping",
                f"RPDO1 0x{want[2]:03X} [{fmt(want_r)}], TPDO1 0x{want[3]:03X} [{fmt(want_t)}],"
                " every SYNC",
                f"RPDO1 0x{got[2]:03X} [{fmt(r)}] type {tt_r}, TPDO1 0x{got[3]:03X} [{fmt(t)}] "
                f"type {tt_t}",
                got == want,
                "the drive does not keep the mapping written: it may need its PDO "
                "configuration unlocked, or it maps fewer objects (see its manual)",
            )


def _heartbeats(dev: Devices, settings: DeviceSettings, out: list[CheckLine]) -> None:
    time.sleep(3 * settings.can.heartbeat_ms / 1000.0)
    now = time.monotonic_ns()
    limit = settings.can.heartbeat_timeout_ms
    for net in _networks(dev):
        for ax in net.axes:
            age = (now - ax.heartbeat_ns) / 1e6 if ax.heartbeat_ns else math.inf
            _line(
                out,
                f"drive {ax.s.name}: heartbeat",
                f"every {settings.can.heartbeat_ms} ms, operational",
                f"{nmt_label(ax)}, last {age:.0f} ms ago" if ax.heartbeat_ns else "none",
                age <= limit and ax.nmt is NmtState.OPERATIONAL,
                "no heartbeat: the drive ignores 0x1017 (set its heartbeat in its own tool) "
                "or the bus drops frames (termination, bit rate)",
            )


def bring_up_check(
    manip: Manipulator,
    settings: DeviceSettings,
    opener: Callable[..., Devices] = open_devices,
) -> list[CheckLine]:
    """Every line of the check (see the module's docstring), in order."""
    out: list[CheckLine] = []
    _budget(manip, settings, out)
    try:
        dev = opener(manip, settings, configure=False)
    except (DeviceFaultError, OSError) as e:
        _line(
            out,
            "devices open",
            "interrogator connected, CAN buses open",
            str(e),
            False,
            "see the message: the device named is unreachable (address, port, interface, "
            "cable, power)",
        )
        return out
    try:
        _line(out, "devices open", "interrogator connected, CAN buses open", "open", True)
        _interrogator(manip, settings, dev, out)
        if settings.drives != "canopen":
            return out
        if not _identities(dev, out):
            _line(
                out,
                "drives configured",
                "SDO set-up, PDO mapping, operational",
                "not tried (a node did not answer as expected)",
                False,
                "fix the drives' lines above first",
            )
            return out
        try:
            for net in _networks(dev):
                net.configure()
        except DeviceFaultError as e:
            _line(out, "drives configured", "SDO set-up, PDO mapping, operational", str(e), False)
            return out
        _line(out, "drives configured", "SDO set-up, PDO mapping, operational", "done", True)
        _pdo_mapping(dev, out)
        _heartbeats(dev, settings, out)
    finally:
        # drives left unconfigured (a node did not answer) do not answer the disable's SYNC:
        # closing says so, and the check has said more already
        with contextlib.suppress(DeviceFaultError):
            dev.close()
    return out
