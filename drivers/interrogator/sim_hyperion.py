"""A simulated Luna Hyperion instrument: the Hyperion protocol's command port and peak stream
(:mod:`drivers.interrogator.hyperion_protocol`) serving the simulated testbed's gratings.

* Command port: one thread per connection, any number of commands per connection (Luna's
  synchronous client opens one per command, its asyncio client keeps one). Answers
  ``#isready``, ``#GetSerialNumber``, ``#GetFirmwareVersion``, ``#GetFPGAVersion``,
  ``#GetInstrumentName``, ``#GetDutChannelCount``, ``#GetMaximumPeakCountPerDutChannel``,
  ``#GetLaserScanSpeed``, ``#GetAvailableLaserScanSpeeds``, ``#SetLaserScanSpeed``,
  ``#GetPeaks``; anything else is refused (status 1, a message), as the instrument does.
* Peak stream: every connected client gets every scan at the laser scan speed, stamped with
  the wall clock (the instrument's UTC timestamp) when the scan is made; a client that cannot
  take them (its socket full for a second) is dropped.
* Each fibre's gratings are on its channel (fibre k on channel k + 1 unless told), as peaks
  sorted by wavelength; the temperature reference grating on channel 1.
* Faults to inject (:meth:`inject`): ``dropout`` (grating k reflects nothing for n scans),
  ``spurious`` (an extra peak on channel c, 8 nm below its first grating, for n scans),
  ``disconnect`` (the stream's clients cut off).
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from core.fbg import strain_to_wavelengths_nm
from core.params import FBGLayout
from core.so3 import Array
from drivers.base import Device
from drivers.interrogator.hyperion_protocol import REQUEST, encode_peaks, encode_response
from drivers.interrogator.peaks import default_channels

__all__ = ["HYPERION_INJECTIONS", "SimHyperion"]

HYPERION_INJECTIONS = ("dropout", "spurious", "disconnect")
SCAN_SPEEDS_HZ = (100, 250, 500, 1000, 2000, 5000)


class SimHyperion(Device):
    """Listens on ``host``: ``command_port`` and ``stream_port`` (0: any free one; see
    :attr:`ports`). ``strain_ue`` gives the mechanical strains (µε) of the moment,
    ``temperature_K`` a temperature rise."""

    def __init__(
        self,
        layout: FBGLayout,
        strain_ue: Callable[[], Array],
        host: str = "127.0.0.1",
        command_port: int = 0,
        stream_port: int = 0,
        rate_hz: int = 1000,
        channels: Sequence[int] = (),
        channel_count: int = 0,
        serial: int = 155_0042,
        temperature_K: Callable[[], float] | None = None,
        name: str = "sim-hyperion",
    ) -> None:
        if not 100 <= rate_hz <= 5000:
            raise ValueError(f"rate_hz must be within 100 … 5000, got {rate_hz}")
        super().__init__(name)
        self.layout = layout
        self.rate_hz = int(rate_hz)
        self.channels = tuple(channels) or default_channels(layout)
        self.channel_count = max(channel_count or 4, max(self.channels))
        self.serial = serial
        self._strain, self._temperature = strain_ue, temperature_K
        self._cmd_srv = self._listen(host, command_port)
        self._str_srv = self._listen(host, stream_port)
        self.ports = (self._cmd_srv.getsockname()[1], self._str_srv.getsockname()[1])
        self._clients: list[socket.socket] = []
        self._clients_lock = threading.Lock()
        self._faults_lock = threading.Lock()
        self._dropout: dict[int, int] = {}  # grating → scans left
        self._spurious: dict[int, int] = {}  # channel → scans left
        self.injected = dict.fromkeys(HYPERION_INJECTIONS, 0)
        self.scans = 0
        self.commands = 0
        self._latest = b""
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._accept_commands, name=f"{name}-cmd", daemon=True),
            threading.Thread(target=self._accept_stream, name=f"{name}-accept", daemon=True),
            threading.Thread(target=self._scan, name=f"{name}-scan", daemon=True),
        ]
        for t in self._threads:
            t.start()

    @staticmethod
    def _listen(host: str, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        s.listen(8)
        s.settimeout(0.2)
        return s

    # -- the scans ------------------------------------------------------------------------------

    def peaks_now(self) -> list[list[float]]:
        """One scan's peaks per channel (sorted), faults included."""
        eps = np.asarray(self._strain(), dtype=float)
        dT = self._temperature() if self._temperature else 0.0
        lam = strain_to_wavelengths_nm(eps, self.layout, dT)[0]
        nf = len(self.layout.fibres)
        out: list[list[float]] = [[] for _ in range(self.channel_count)]
        with self._faults_lock:
            drop = {k for k, n in self._dropout.items() if n > 0}
            extra = {c for c, n in self._spurious.items() if n > 0}
            self._dropout = {k: n - 1 for k, n in self._dropout.items() if n > 1}
            self._spurious = {c: n - 1 for c, n in self._spurious.items() if n > 1}
        ng = self.layout.grating_count
        for k, w in enumerate(lam):
            if k in drop:
                continue
            ch = self.channels[k % nf] if k < ng else self.channels[0]
            out[ch - 1].append(float(w))
        lam0 = self.layout.reference_wavelengths_nm
        for c in extra:  # 8 nm below the channel's first λ₀: before every grating (a parser
            # that takes peaks in order would shift them all), in no grating's window
            mine = [lam0[k] for k in range(ng) if self.channels[k % nf] == c]
            out[c - 1].append(float(min(mine) - 8.0 if mine else 1500.0))
        return [sorted(p) for p in out]

    def _scan(self) -> None:
        try:
            t_next = time.monotonic_ns()
            while not self._stop.is_set():
                period_ns = 1_000_000_000 // self.rate_hz
                peaks = self.peaks_now()
                content = encode_peaks(self.serial, time.time_ns(), peaks)
                self._latest = content
                frame = encode_response(content)
                self.scans += 1
                with self._clients_lock:
                    clients = list(self._clients)
                for c in clients:
                    try:
                        c.sendall(frame)
                    except OSError:
                        self._drop_client(c)
                t_next += period_ns
                wait = t_next - time.monotonic_ns()
                if wait > 0:
                    self._stop.wait(wait / 1e9)
                elif wait < -100 * period_ns:
                    t_next = time.monotonic_ns()  # far behind: resynchronise, do not burst
        except BaseException as e:
            self._fail(e)

    def _drop_client(self, c: socket.socket) -> None:
        with self._clients_lock:
            if c in self._clients:
                self._clients.remove(c)
        with contextlib.suppress(OSError):
            c.close()

    def _accept_stream(self) -> None:
        while not self._stop.is_set():
            try:
                c, _ = self._str_srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            c.settimeout(1.0)  # a client that takes nothing for a second is dropped
            with self._clients_lock:
                self._clients.append(c)

    # -- the command port -----------------------------------------------------------------------

    def _accept_commands(self) -> None:
        while not self._stop.is_set():
            try:
                c, _ = self._cmd_srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(target=self._serve, args=(c,), daemon=True).start()

    def _serve(self, c: socket.socket) -> None:
        c.settimeout(30.0)
        try:
            with c:
                while not self._stop.is_set():
                    head = self._read(c, REQUEST.size)
                    if head is None:
                        return
                    _opt, _z, clen, alen = REQUEST.unpack(head)
                    body = self._read(c, clen + alen)
                    if body is None:
                        return
                    cmd = body[:clen].decode("ascii", "replace")
                    arg = body[clen:].decode("ascii", "replace")
                    self.commands += 1
                    c.sendall(self.answer(cmd, arg))
        except OSError:
            return

    @staticmethod
    def _read(c: socket.socket, n: int) -> bytes | None:
        buf = bytearray()
        while len(buf) < n:
            chunk = c.recv(n - len(buf))
            if not chunk:
                return None
            buf += chunk
        return bytes(buf)

    def answer(self, command: str, argument: str = "") -> bytes:
        """The response to one command, as the instrument gives it."""

        def u32(v: int) -> bytes:
            return struct.pack("<I", v)

        fixed: dict[str, Callable[[], bytes]] = {
            "#isready": lambda: struct.pack("<B", 1),
            "#getserialnumber": lambda: str(self.serial).encode(),
            "#getfirmwareversion": lambda: b"2.1.0.0 (simulated)",
            "#getfpgaversion": lambda: b"0.0 (simulated)",
            "#getinstrumentname": lambda: b"tendril-sim-si155",
            "#getdutchannelcount": lambda: u32(self.channel_count),
            "#getmaximumpeakcountperdutchannel": lambda: u32(64),
            "#getlaserscanspeed": lambda: u32(self.rate_hz),
            "#getavailablelaserscanspeeds": lambda: struct.pack(
                f"<{len(SCAN_SPEEDS_HZ)}i", *SCAN_SPEEDS_HZ
            ),
            "#getpeaks": lambda: self._latest or encode_peaks(self.serial, time.time_ns(), []),
        }
        key = command.lower()
        if key in fixed:
            content = fixed[key]()
            return encode_response(content, f"{command} OK")
        if key == "#setlaserscanspeed":
            try:
                speed = int(argument)
            except ValueError:
                speed = -1
            if speed not in SCAN_SPEEDS_HZ:
                return encode_response(b"", f"{argument!r} is not an available speed", 1)
            self.rate_hz = speed  # the scan thread reads it at its next period
            return encode_response(b"", f"laser scan speed set to {speed}")
        return encode_response(b"", f"unknown command {command!r}", 1)

    # -- faults ---------------------------------------------------------------------------------

    def inject(self, fault: str, index: int = 0, scans: int = 1) -> None:
        """``dropout`` of grating ``index`` (0-based, station-major) or a ``spurious`` peak on
        channel ``index`` (1-based) for ``scans`` scans; ``disconnect`` the stream's clients."""
        if fault not in HYPERION_INJECTIONS:
            raise ValueError(
                f"unknown injection {fault!r} (known: {', '.join(HYPERION_INJECTIONS)})"
            )
        if fault == "dropout":
            if not 0 <= index < self.layout.grating_count:
                raise ValueError(f"dropout: no grating {index}")
            with self._faults_lock:
                self._dropout[index] = scans
        elif fault == "spurious":
            if not 1 <= index <= self.channel_count:
                raise ValueError(f"spurious: no channel {index}")
            with self._faults_lock:
                self._spurious[index] = scans
        else:
            with self._clients_lock:
                clients, self._clients = self._clients, []
            for c in clients:
                try:
                    c.shutdown(socket.SHUT_RDWR)
                    c.close()
                except OSError:
                    pass
        self.injected[fault] += 1

    @property
    def sent(self) -> int:
        return self.scans

    def _shutdown(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        for s in (self._cmd_srv, self._str_srv):
            s.close()
        with self._clients_lock:
            for c in self._clients:
                c.close()
            self._clients = []
