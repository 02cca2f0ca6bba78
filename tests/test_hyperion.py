"""The Hyperion interrogator: the protocol's bytes as Luna's API lays them out, peaks assigned
to gratings by wavelength window (a dropout or a spurious peak shifts no other grating), the
driver against the simulated instrument (handshake, stream, faults, reconnect, a hostile
instrument), and the loop closed through it in the simulated devices' process."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from core.errors import ParameterError
from core.params import testbed
from drivers.config import DeviceSettings, InterrogatorSettings, devices_from_dict
from drivers.devices import open_devices
from drivers.errors import DeviceFaultError, MalformedDatagramError
from drivers.interrogator import UdpInterrogator
from drivers.interrogator.datagram import FLAG_PEAKS, TendrilParser, encode_peaks
from drivers.interrogator.hyperion import HyperionInterrogator
from drivers.interrogator.hyperion_protocol import (
    encode_peaks as hyperion_peaks,
)
from drivers.interrogator.hyperion_protocol import (
    encode_request,
    encode_response,
    parse_peaks,
)
from drivers.interrogator.peaks import PeakAssigner
from drivers.interrogator.sim_hyperion import SimHyperion
from drivers.sim import SimTestbed
from tests.loop_helpers import run

LAM0 = testbed().fbg.reference_wavelengths_nm  # 4 stations × fibres a, b, c


def wait_for(cond: Any, timeout: float = 3.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return True
        time.sleep(0.005)
    return False


def by_channel(lam: Any, drop: tuple[int, ...] = ()) -> list[list[float]]:
    """The gratings' wavelengths as an instrument reports them: per fibre's channel, sorted."""
    out: list[list[float]] = [[], [], [], []]
    for k, w in enumerate(lam):
        if k not in drop:
            out[k % 3].append(float(w))
    return [sorted(c) for c in out]


# -- the bytes -------------------------------------------------------------------------------


def test_the_peaks_frame_is_laid_out_as_lunas_api_reads_it() -> None:
    """Luna's HACQPeaksData: header 'HHIQII' (length = 24 + 2·channels, version, reserved,
    serial, seconds, nanoseconds), int16 counts, float64 peaks; commands 'BBHI' + ASCII."""
    content = hyperion_peaks(1234, 5_000_000_007, [[1530.0, 1540.0], [], [1550.25]])
    length, _version, _r, serial, sec, frac = struct.unpack_from("<HHIQII", content)
    assert (length, serial, sec, frac) == (24 + 2 * 3, 1234, 5, 7)
    assert struct.unpack_from("<3h", content, 24) == (2, 0, 1)
    assert struct.unpack_from("<3d", content, length) == (1530.0, 1540.0, 1550.25)
    frame = parse_peaks(content)
    assert frame.peaks == ((1530.0, 1540.0), (), (1550.25,))
    assert frame.stamp_ns == 5_000_000_007 and frame.serial == 1234
    assert encode_request("#GetPeaks") == struct.pack("<BBHI", 0, 0, 9, 0) + b"#GetPeaks"
    assert encode_response(b"\x01", "ok") == struct.pack("<BBHI", 0, 0, 2, 1) + b"ok\x01"


@pytest.mark.parametrize(
    ("mangle", "reason"),
    [
        (lambda b: b[:10], "short"),
        (lambda b: b[:-3], "size"),
        (lambda b: struct.pack("<H", 25) + b[2:], "count"),  # half a channel
        (lambda b: b[:24] + struct.pack("<h", -1) + b[26:], "count"),
        (lambda b: b[:-8] + struct.pack("<d", math.nan), "nonfinite"),
    ],
)
def test_a_malformed_peaks_frame_is_refused_with_its_reason(mangle: Any, reason: str) -> None:
    good = hyperion_peaks(1, 0, [[1530.0], [1531.0]])
    with pytest.raises(MalformedDatagramError) as e:
        parse_peaks(mangle(good))
    assert e.value.reason == reason


# -- peaks → gratings ------------------------------------------------------------------------


def test_a_dropped_grating_or_a_spurious_peak_shifts_no_other_grating() -> None:
    layout = testbed().fbg
    a = PeakAssigner(layout)
    lam = np.array(LAM0) + 0.3  # every grating strained the same
    assert a.assign(by_channel(lam)) == pytest.approx(tuple(lam))
    # grating 4 (station 2, fibre b) drops out: it alone is missing, the later ones stay
    out = a.assign(by_channel(lam, drop=(4,)))
    assert math.isnan(out[4])
    assert [x for k, x in enumerate(out) if k != 4] == pytest.approx(
        [x for k, x in enumerate(lam) if k != 4]
    )
    # a spurious peak between two gratings of channel 1: counted, nothing moves
    peaks = by_channel(lam)
    peaks[0] = sorted([*peaks[0], 1535.0])
    assert a.assign(peaks) == pytest.approx(tuple(lam))
    # one inside grating 6's window: grating 6 is ambiguous (dropped), the others stay
    peaks = by_channel(lam)
    peaks[0] = sorted([*peaks[0], lam[6] + 1.0])
    out = a.assign(peaks)
    assert math.isnan(out[6])
    assert sum(math.isnan(x) for x in out) == 1
    assert (a.counts.missing, a.counts.extra, a.counts.ambiguous) == (1, 1, 1)
    assert a.counts.per_grating_missing[4] == 1


def test_the_windows_follow_a_tare_and_overlapping_windows_are_refused() -> None:
    layout = testbed().fbg
    a = PeakAssigner(layout)
    assert a.window_nm == pytest.approx(4.5)  # 0.45 × the 10 nm between gratings of a fibre
    far = np.array(LAM0) + 3.0
    a.layout = replace(layout, reference_wavelengths_nm=tuple(float(x) for x in far))
    assert a.window_of(0)[1:] == pytest.approx((far[0] - 4.5, far[0] + 4.5))
    assert a.assign(by_channel(far + 4.0)) == pytest.approx(tuple(far + 4.0))
    with pytest.raises(ParameterError, match=r"overlap.*at most 5") as e:
        PeakAssigner(layout, window_nm=6.0)
    assert e.value.field.endswith("peak_window_nm"), e.value.field
    with pytest.raises(ParameterError, match="need one channel per fibre") as e:
        PeakAssigner(layout, channels=(1, 2))
    assert e.value.field.endswith("channels"), e.value.field


def test_tendrils_datagram_with_peaks_takes_the_same_assignment() -> None:
    layout = testbed().fbg
    lam = np.array(LAM0) + 0.1
    peaks = by_channel(lam, drop=(2,))
    peaks[1].append(1599.0)  # in no window
    data = encode_peaks(9, 77, peaks)
    s = TendrilParser(layout.wavelength_count).parse(data)
    assert s.peak_counts == (4, 5, 3, 0) and struct.unpack_from("<H", data, 6)[0] == FLAG_PEAKS
    with UdpInterrogator(layout) as rx:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(data, rx.address)
        assert wait_for(lambda: rx.latest() is not None)
        got = rx.latest()
        assert got is not None
        assert math.isnan(got.wavelengths_nm[2])
        assert [x for k, x in enumerate(got.wavelengths_nm) if k != 2] == pytest.approx(
            [x for k, x in enumerate(lam) if k != 2]
        )
        st = rx.statistics()
        assert (st["peaks_missing"], st["peaks_extra"], st["peaks_ambiguous"]) == (1, 1, 0)
        tx.close()


def test_the_interrogator_settings_are_checked_by_name() -> None:
    d = devices_from_dict({"interrogator": {"protocol": "hyperion", "channels": [2, 3, 4]}})
    assert d.interrogator.channels == (2, 3, 4)
    for table, msg in (
        ({"protocol": "smartscan"}, r"devices\.interrogator\.protocol: unknown protocol"),
        ({"channels": [1, 0, 2]}, r"devices\.interrogator\.channels\[1\]: must be a channel"),
        ({"command_port": 70000}, r"devices\.interrogator\.command_port: must be 0"),
        ({"peak_window_nm": -1}, r"devices\.interrogator\.peak_window_nm"),
    ):
        with pytest.raises(ParameterError, match=msg):
            devices_from_dict({"interrogator": table})


# -- the driver against the simulated instrument -------------------------------------------------


@pytest.fixture
def instrument() -> Any:
    m = testbed()
    sim = SimTestbed(m, seed=3)
    h = SimHyperion(m.fbg, sim.strains_ue, rate_hz=1000)
    yield m, h
    h.close()


def test_the_handshake_and_the_stream_at_the_scan_speed(instrument: Any) -> None:
    m, h = instrument
    with HyperionInterrogator(m.fbg, "127.0.0.1", *h.ports) as rx:
        assert rx.info["ready"] is True
        assert rx.info["serial_number"] == "1550042"
        assert rx.info["channel_count"] == 4 and rx.info["laser_scan_speed_hz"] == 1000
        n0, t0 = rx.statistics()["received"], time.monotonic()
        time.sleep(2.0)
        rate = (rx.statistics()["received"] - n0) / (time.monotonic() - t0)
        assert rate > 800  # of 1000 scans/s, on a busy 2-core machine
        samples = rx.drain()
        stamps = np.array([s.stamp_ns for s in samples[-500:]], dtype=float)
        assert abs(stamps[-1] / 1e9 - time.time()) < 1.0  # the instrument's UTC clock
        assert np.all(np.diff(stamps) > 0)
        s = rx.latest()
        assert s is not None and len(s.wavelengths_nm) == 12
        assert s.wavelengths_nm == pytest.approx(LAM0, abs=0.2)  # the testbed at rest


def test_dropouts_spurious_peaks_and_a_cut_stream_are_counted(instrument: Any) -> None:
    m, h = instrument
    with HyperionInterrogator(m.fbg, "127.0.0.1", *h.ports) as rx:
        assert wait_for(lambda: rx.statistics()["received"] > 50)
        h.inject("dropout", 7, 200)
        h.inject("spurious", 2, 100)
        assert wait_for(lambda: rx.statistics()["peaks_missing"] >= 200)
        assert wait_for(lambda: rx.statistics()["peaks_extra"] >= 100)
        time.sleep(0.1)
        st = rx.statistics()
        assert (st["peaks_missing"], st["peaks_extra"], st["peaks_ambiguous"]) == (200, 100, 0)
        got = rx.latest_strain_ue()
        assert got is not None and not np.isnan(got[1]).any()  # over: every station back
        h.inject("disconnect")
        assert wait_for(lambda: rx.statistics()["reconnects"] == 1)
        n = rx.statistics()["received"]
        assert wait_for(lambda: rx.statistics()["received"] > n + 100)  # streaming again
        rx.check()  # no failure stored


def test_an_instrument_not_ready_or_short_of_channels_is_refused(instrument: Any) -> None:
    m, h = instrument
    with pytest.raises(DeviceFaultError, match=r"channels up to 5 \(devices\.interrogator"):
        HyperionInterrogator(
            m.fbg, "127.0.0.1", h.ports[0], h.ports[1], PeakAssigner(m.fbg, channels=(1, 2, 5))
        )
    h.answer = lambda cmd, arg="": (
        encode_response(b"\x00") if cmd == "#isready" else SimHyperion.answer(h, cmd, arg)
    )
    with pytest.raises(DeviceFaultError, match="is not ready"):
        HyperionInterrogator(m.fbg, "127.0.0.1", *h.ports)
    with pytest.raises(DeviceFaultError, match="no answer on the command port"):
        HyperionInterrogator(m.fbg, "127.0.0.1", 1, h.ports[1])


def test_a_hostile_stream_is_counted_and_never_kills_the_receiver(instrument: Any) -> None:
    """An 'instrument' whose peak stream sends a bad frame, then garbage, then good frames:
    the bad frame is counted, the garbage loses the framing (the stream is opened again), and
    the good frames that follow are taken."""
    m, h = instrument
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    lam = by_channel(np.array(LAM0))

    def serve() -> None:
        c, _ = srv.accept()
        c.sendall(encode_response(b"\x00" * 10))  # a frame too short
        c.sendall(encode_response(hyperion_peaks(1, time.time_ns(), lam)))
        c.sendall(b"\xff" * 64)  # garbage: a 4 GB content length
        time.sleep(0.2)
        c.close()
        c, _ = srv.accept()
        for _ in range(20):
            c.sendall(encode_response(hyperion_peaks(1, time.time_ns(), lam)))
        time.sleep(1.0)
        c.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    with HyperionInterrogator(m.fbg, "127.0.0.1", h.ports[0], srv.getsockname()[1]) as rx:
        assert wait_for(lambda: rx.statistics()["received"] >= 21)
        st = rx.statistics()
        assert st["malformed"] == {"short": 1, "size": 1} and st["reconnects"] >= 1
        rx.check()
    t.join(2)
    srv.close()


# -- the loop through it ------------------------------------------------------------------------


@pytest.mark.timeout(120)
def test_the_loop_closes_through_a_simulated_hyperion_in_the_devices_process() -> None:
    manip = testbed()
    settings = DeviceSettings(interrogator=InterrogatorSettings(protocol="hyperion"))
    with open_devices(manip, settings) as dev:
        assert dev.info()["interrogator"]["serial_number"] == "1550042"
        dev.tendons.home()
        dev.tendons.enable()
        done: dict[str, int] = {}

        def on_tick(k: int) -> None:
            assert dev.rig is not None
            if k == 300:
                dev.rig.inject_fbg("dropout", 4, 150)  # station 2 of 4 for 0.15 s
            if k == 600:
                dev.rig.inject_fbg("spurious", 1, 150)
                done["spurious"] = 1

        result = run(manip, dev, 100.0, 12.0, on_tick)
        assert result.fault is None and done
        errors = np.array(result.errors_mm[400:])
        assert np.mean(errors) < 0.5, np.mean(errors)
        c = dev.trust_counters()
        assert (c["fbg_peaks_missing"], c["fbg_peaks_extra"]) == (150, 150)
        assert c["fbg_peaks_ambiguous"] == 0 and c["fbg_reconnects"] == 0


def test_a_grating_is_tracked_as_it_moves_beyond_its_first_window() -> None:
    """Case I moved a grating 5 nm from λ₀, out of a window fixed there (its station dropped
    3 617 times in a served run): the window follows the last assigned peak instead, never
    farther than plausible_nm from λ₀; a peak inside two tracked windows is neither's."""
    layout = testbed().fbg
    a = PeakAssigner(layout)  # ±4.5 nm
    lam = np.array(LAM0)
    for shift in np.linspace(0.0, 5.0, 101):  # 0.05 nm a sample, to 5 nm
        moved = lam.copy()
        moved[3] += shift  # station 2, fibre a: toward station 3's grating (10 nm above)
        out = a.assign(by_channel(moved))
    assert out[3] == pytest.approx(lam[3] + 5.0)
    assert a.counts.missing == 0 and a.counts.ambiguous == 0
    # grating 3's window now reaches into grating 6's: a peak between them is in both
    peaks = by_channel(np.where(np.arange(12) == 3, lam + 5.0, lam))
    peaks[0] = sorted([*peaks[0], lam[3] + 7.0])
    out = a.assign(peaks)
    assert math.isnan(out[3]) and math.isnan(out[6]) and a.counts.ambiguous == 2
    a.layout = layout  # a tare: the windows start again at λ₀
    assert a.window_of(3)[1:] == pytest.approx((lam[3] - 4.5, lam[3] + 4.5))
