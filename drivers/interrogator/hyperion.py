"""The strain source from a Luna (formerly Micron Optics) Hyperion interrogator: si155, si255
and the x55 instruments running Hyperion firmware, the protocol of Luna's public Hyperion API 2.x
(:mod:`drivers.interrogator.hyperion_protocol`). Older Micron Optics firmware (the sm125/sm130
generation and x55 units not updated to Hyperion firmware) speaks another protocol and is not
covered.

At open, on the command port (TCP 51971): ``#isready`` (refused unless ready),
``#GetSerialNumber``, ``#GetDutChannelCount`` (refused when the fibres' channels are not all
there), ``#GetMaximumPeakCountPerDutChannel``, ``#GetLaserScanSpeed`` and
``#GetFirmwareVersion`` (optional): all of it in :attr:`info` (the status and the recording's
metadata). Then the peak stream (TCP 51972), read as Luna's ``HCommTCPPeaksStreamer`` reads it:
an 8-byte response header, then a peaks frame; each frame's peaks are assigned to the gratings
by wavelength window (:class:`~drivers.interrogator.peaks.PeakAssigner`). The sample's stamp is
the instrument's timestamp (its UTC clock, ns); its sequence number is the frame's count on
this receiver (the stream has none of its own: TCP keeps order and drops nothing while
connected). A dropped connection is opened again (``reconnects``); meanwhile no new sample
comes and the loop's staleness interlock acts, as it does for a silent UDP interrogator.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time
from typing import Any

from core.params import FBGLayout
from drivers.errors import DeviceFaultError, MalformedDatagramError
from drivers.interrogator.datagram import Sample
from drivers.interrogator.hyperion_protocol import (
    COMMAND_PORT,
    RESPONSE,
    STREAM_PEAKS_PORT,
    encode_request,
    parse_peaks,
)
from drivers.interrogator.peaks import PeakAssigner
from drivers.interrogator.receiver import SampleReceiver

__all__ = ["HyperionInterrogator", "hyperion_command", "hyperion_info"]

#: a response's message and content at most (a peaks frame of an si255 is ~40 kB)
MAX_RESPONSE = 1 << 20


def _read_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("the instrument closed the connection")
        buf += chunk
    return bytes(buf)


def _read_response(sock: socket.socket) -> tuple[int, str, bytes]:
    status, _type, mlen, clen = RESPONSE.unpack(_read_exact(sock, RESPONSE.size))
    if clen > MAX_RESPONSE:
        raise MalformedDatagramError("size", f"a response of {clen} bytes")
    message = _read_exact(sock, mlen).decode("ascii", "replace") if mlen else ""
    content = _read_exact(sock, clen) if clen else b""
    return status, message, content


def hyperion_command(
    sock: socket.socket, command: str, argument: str = ""
) -> tuple[int, str, bytes]:
    """One command on an open command connection: (status, message, content)."""
    sock.sendall(encode_request(command, argument))
    return _read_response(sock)


def hyperion_info(host: str, port: int = COMMAND_PORT, timeout_s: float = 2.0) -> dict[str, Any]:
    """The command port's handshake: ready, serial number, channel count, peaks per channel,
    laser scan speed (Hz), firmware version ("" when the instrument does not say). Raises
    :class:`DeviceFaultError` naming what failed."""
    where = f"Hyperion at {host}:{port}"
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as s:

            def ask(cmd: str, fmt: str | None, required: bool = True) -> Any:
                status, message, content = hyperion_command(s, cmd)
                if status != 0:
                    if not required:
                        return None
                    raise DeviceFaultError("interrogator", f"{where}: {cmd} refused: {message}")
                if fmt is None:
                    return content.decode("ascii", "replace").strip("\x00 ")
                try:
                    return struct.unpack(fmt, content)[0]
                except struct.error as e:
                    raise DeviceFaultError(
                        "interrogator", f"{where}: {cmd} answered {len(content)} bytes ({e})"
                    ) from e

            ready = bool(ask("#isready", "<B"))
            info: dict[str, Any] = {"protocol": "hyperion", "address": f"{host}:{port}"}
            info["ready"] = ready
            info["serial_number"] = ask("#GetSerialNumber", None)
            info["channel_count"] = int(ask("#GetDutChannelCount", "<I"))
            info["max_peaks_per_channel"] = int(ask("#GetMaximumPeakCountPerDutChannel", "<I"))
            info["laser_scan_speed_hz"] = int(ask("#GetLaserScanSpeed", "<I"))
            info["firmware_version"] = ask("#GetFirmwareVersion", None, required=False) or ""
            return info
    except OSError as e:
        raise DeviceFaultError(
            "interrogator", f"{where}: no answer on the command port: {e}"
        ) from e


class HyperionInterrogator(SampleReceiver):
    """Connects to a Hyperion instrument at ``host`` (see the module's docstring)."""

    def __init__(
        self,
        layout: FBGLayout,
        host: str,
        command_port: int = COMMAND_PORT,
        stream_port: int = STREAM_PEAKS_PORT,
        assigner: PeakAssigner | None = None,
        plausible_nm: float = 20.0,
        name: str = "interrogator",
        timeout_s: float = 2.0,
        reconnect_s: float = 0.2,
    ) -> None:
        assigner = assigner or PeakAssigner(layout, plausible_nm=plausible_nm)
        super().__init__(layout, name, plausible_nm=plausible_nm, assigner=assigner)
        self.host, self.command_port, self.stream_port = host, command_port, stream_port
        self.timeout_s, self.reconnect_s = timeout_s, reconnect_s
        self.info = hyperion_info(host, command_port, timeout_s)
        if not self.info["ready"]:
            raise DeviceFaultError(
                "interrogator", f"the Hyperion at {host}:{command_port} is not ready (#isready)"
            )
        need = assigner.max_channel
        if self.info["channel_count"] < need:
            raise DeviceFaultError(
                "interrogator",
                f"the Hyperion at {host}:{command_port} has {self.info['channel_count']} "
                f"channels; the fibres are configured on channels up to {need} "
                "(devices.interrogator.channels)",
            )
        self.connects = 0
        self.reconnects = 0
        self.last_error = ""
        self._sock: socket.socket | None = None
        self._seq = 0
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"{name}-rx", daemon=True)
        self._thread.start()
        if not self._connected.wait(timeout_s + 1.0):
            self.close()
            raise DeviceFaultError(
                "interrogator",
                f"the Hyperion at {host}:{stream_port} did not open its peak stream: "
                f"{self.last_error or 'no answer'}",
            )

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    self._stream_once()
                except (OSError, ConnectionError) as e:
                    self.last_error = f"{type(e).__name__}: {e}"
                except MalformedDatagramError as e:  # the stream lost its framing: reconnect
                    with self._data_lock:
                        self.stats.bad(e.reason)
                    self.last_error = f"malformed frame ({e.reason})"
                if not self._stop.is_set():
                    self._stop.wait(self.reconnect_s)
        except BaseException as e:  # stored, raised on the next call: never swallowed
            self._fail(e)

    def _stream_once(self) -> None:
        sock = socket.create_connection((self.host, self.stream_port), timeout=self.timeout_s)
        self._sock = sock
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(0.2)  # wake for stop; a silent instrument is the loop's stale
            if self.connects:
                self.reconnects += 1  # opened again after a drop
            self.connects += 1
            self._connected.set()
            buf = bytearray()
            head = RESPONSE.size
            while not self._stop.is_set():
                try:
                    chunk = sock.recv(1 << 16)
                except TimeoutError:
                    continue
                if not chunk:
                    raise ConnectionError("the instrument closed the peak stream")
                now = time.monotonic_ns()
                buf += chunk
                while len(buf) >= head:
                    status, _t, mlen, clen = RESPONSE.unpack_from(buf)
                    if clen > MAX_RESPONSE:
                        raise MalformedDatagramError("size", f"a frame of {clen} bytes")
                    end = head + mlen + clen
                    if len(buf) < end:
                        break
                    content = bytes(buf[head + mlen : end])
                    del buf[:end]
                    if status != 0:
                        with self._data_lock:
                            self.stats.bad("status")
                        continue
                    try:
                        frame = parse_peaks(content)
                    except MalformedDatagramError as e:
                        with self._data_lock:
                            self.stats.bad(e.reason)
                        continue
                    self._seq += 1
                    flat = tuple(x for p in frame.peaks for x in p)
                    counts = tuple(len(p) for p in frame.peaks)
                    self._take(Sample(self._seq, frame.stamp_ns, flat, now, counts))
        finally:
            self._sock = None
            sock.close()

    def statistics(self) -> dict[str, Any]:
        out = super().statistics()
        out.update(connects=self.connects, reconnects=self.reconnects)
        return out

    def _shutdown(self) -> None:
        self._stop.set()
        s = self._sock
        if s is not None:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
        self._thread.join(timeout=2.0)
