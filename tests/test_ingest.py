"""Telemetry store, min/max decimation, tlog replay and 1 kHz ingest on a real UDP socket."""

import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pymavlink.dialects.v20 import common as mav

from groundstation.backend import Backend, Replay
from groundstation.link import Link
from groundstation.store import TelemetryStore, minmax_decimate
from groundstation.synthetic import send_stream

from conftest import free_port


def _packed(msg, m):
    msg.pack(m)
    return msg


def test_store_flattens_arrays_and_keys_debug_vect_by_name():
    st_ = TelemetryStore(capacity=10)
    m = mav.MAVLink(None)
    st_.add(_packed(mav.MAVLink_actuator_output_status_message(5, 15, [0.25, 0.5, 0.75] + [0.0] * 29), m))
    st_.add(_packed(mav.MAVLink_debug_vect_message(b"INTEG", 7, 1.0, 2.0, 3.0), m))
    st_.add(_packed(mav.MAVLink_debug_vect_message(b"OTHER", 8, 9.0, 9.0, 9.0), m))
    t, a2 = st_.series("ACTUATOR_OUTPUT_STATUS", "actuator2")
    assert list(t) == [5] and list(a2) == [0.75]
    t, v = st_.window("DEBUG_VECT.INTEG", ["x", "z"])
    assert list(t) == [7] and list(v["x"]) == [1.0] and list(v["z"]) == [3.0]
    assert sorted(st_.keys()) == ["ACTUATOR_OUTPUT_STATUS", "DEBUG_VECT.INTEG", "DEBUG_VECT.OTHER"]


def test_since_returns_each_row_once_across_the_wrap():
    st_ = TelemetryStore(capacity=4)
    m = mav.MAVLink(None)
    seen, got = 0, []
    for i in range(11):
        st_.add(_packed(mav.MAVLink_attitude_message(i, float(i), 0, 0, 0, 0, 0), m))
        if i % 3 == 2:
            seen, _, v = st_.since("ATTITUDE", ["roll"], seen)
            got += list(v["roll"])
    seen, _, v = st_.since("ATTITUDE", ["roll"], seen)
    got += list(v["roll"])
    assert got == [float(i) for i in range(11)] and seen == 11 and len(st_) == 4


def _reference_minmax(t, y, buckets):
    """Bucket by bucket in plain Python: the definition the vectorised version must meet."""
    n = len(y)
    size = -(-n // buckets)
    to, yo = [], []
    for s in range(0, n, size):
        seg = list(y[s : s + size])
        i_lo, i_hi = seg.index(min(seg)), seg.index(max(seg))
        pair = (min(seg), max(seg)) if i_lo <= i_hi else (max(seg), min(seg))
        to += [t[s], t[min(s + size, n) - 1]]
        yo += list(pair)
    return np.array(to), np.array(yo)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.integers(1, 400), elements=st.floats(-1e3, 1e3)), st.integers(1, 50))
def test_minmax_decimate_matches_its_definition(y, buckets):
    t = np.arange(len(y)) * 1e-3
    td, yd = minmax_decimate(t, y, buckets)
    if len(y) <= 2 * buckets:
        assert np.array_equal(yd, y)
        return
    tr, yr = _reference_minmax(t, y, buckets)
    np.testing.assert_array_equal(td, tr)
    np.testing.assert_array_equal(yd, yr)
    assert len(yd) <= 2 * buckets and yd.max() == y.max() and yd.min() == y.min()


def test_a_one_sample_spike_survives_decimation_in_every_column():
    t = np.arange(10000) * 1e-3
    y = np.zeros((10000, 2))
    y[6789, 0], y[123, 1] = 50.0, -7.0
    td, yd = minmax_decimate(t, y, 100)
    assert yd.shape == (200, 2) and yd[:, 0].max() == 50.0 and yd[:, 1].min() == -7.0
    assert td[np.argmax(yd[:, 0])] == pytest.approx(6.789, abs=0.1)  # within its 100-sample bucket


def _write_tlog(path, msgs_with_times):
    with open(path, "wb") as f:
        for t, raw in msgs_with_times:
            f.write(struct.pack(">Q", int(t * 1e6)) + raw)


def test_replay_paces_by_the_tlog_and_skips_what_the_ground_station_sent(tmp_path):
    veh, gcs = mav.MAVLink(None, srcSystem=1, srcComponent=1), mav.MAVLink(None, srcSystem=255, srcComponent=190)
    t0 = 1.7e9
    recs = []
    for i in range(81):
        veh.seq = i % 256  # pack() alone does not advance the sequence number; send() would
        recs.append((t0 + 0.01 * i, mav.MAVLink_attitude_message(10 * i, 0.01 * i, 0, 0, 0, 0, 0).pack(veh)))
    recs.insert(40, (t0 + 0.4, mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(gcs)))
    _write_tlog(tmp_path / "r.tlog", recs)
    rp = Replay(tmp_path / "r.tlog", speed=4.0)
    start = time.monotonic()
    while not rp.done:
        rp.poll()
        time.sleep(0.002)
    elapsed = time.monotonic() - start
    assert elapsed >= 0.8 / 4.0  # held back until due: 0.8 s of log at 4x
    assert rp.store.count("ATTITUDE") == 81 and rp.store.count("HEARTBEAT") == 0
    assert rp.stats.lost == 0 and rp.events[-1][1].startswith("replay of")
    with pytest.raises(ValueError, match="replay speed must be positive"):
        Replay(tmp_path / "r.tlog", speed=0)


def test_replay_refuses_commands(tmp_path):
    m = mav.MAVLink(None)
    _write_tlog(tmp_path / "r.tlog", [(1.7e9, mav.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0).pack(m))])
    b = Backend(Replay(tmp_path / "r.tlog"))
    b.submit("arm", lambda link: None)
    assert b.events()[-1][1] == "arm: refused, this is a replay"


def test_1khz_imu_and_attitude_ingested_with_recording_and_nothing_dropped(tmp_path):
    """2000 messages/s for 3 s into the backend's link thread: every one in the store and the tlog."""
    port = free_port(socket.SOCK_DGRAM)
    tlog = tmp_path / "ingest.tlog"
    backend = Backend(Link(f"udpin:127.0.0.1:{port}", tlog=tlog)).start()
    try:
        sender = threading.Thread(target=send_stream, args=(port, 1000, 3.0))
        sender.start()
        sender.join()
        deadline = time.monotonic() + 5
        while backend.store.count("ATTITUDE") < 3000 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        backend.stop()
    assert backend.store.count("HIGHRES_IMU") == 3000 and backend.store.count("ATTITUDE") == 3000
    assert backend.source.stats.lost == 0
    t, _ = backend.store.series("HIGHRES_IMU", "xgyro")
    assert np.all(np.diff(t) == 1000)  # every millisecond, in order
    assert tlog.stat().st_size > 6000 * (8 + 12)


def test_invented_debug_vect_names_cannot_grow_the_store_without_bound():
    st_ = TelemetryStore(capacity=8, max_keys=4)
    m = mav.MAVLink(None)
    for i in range(50):
        st_.add(_packed(mav.MAVLink_debug_vect_message(f"N{i}".encode(), i, 0.0, 0.0, 0.0), m))
    assert len(st_.keys()) == 4 and st_.dropped_keys == 46


def _zero_frames():
    """One 12-byte MAVLink 2 frame (empty payload, which MAVLink 2 zero-extends) of every message
    type of common.xml, as a flood of new types would send them."""
    from pymavlink.dialects.v20 import common as mav
    from pymavlink.generator.mavcrc import x25crc

    frames = []
    for seq, (msgid, cls) in enumerate(sorted(mav.mavlink_map.items())):
        header = bytes([0, 0, 0, seq % 256, 7, 1, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16])
        crc = x25crc(header)
        crc.accumulate(bytes([cls.crc_extra]))
        frames.append(b"\xfd" + header + crc.crc.to_bytes(2, "little"))
    return frames


def test_the_store_grows_with_the_data_within_a_byte_budget():
    """One frame of each of the ~220 message types costs kilobytes (a ring per type starts at 64
    rows; at 60 000 rows each they took 2.5 GB), and a flood never takes more than the budget,
    keeping the newest samples."""
    from pymavlink.dialects.v20 import common as mav

    parser = mav.MAVLink(None)
    st_ = TelemetryStore()
    for frame in _zero_frames():
        for msg in parser.parse_buffer(frame) or []:
            st_.add(msg)
    assert len(st_.keys()) > 200
    assert st_.nbytes < 8 << 20
    budget = TelemetryStore(max_bytes=1 << 20)
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    for k in range(100_000):
        msg = mav.MAVLink_debug_vect_message(b"V%d" % (k % 3), k, float(k), 0.0, 0.0)
        budget.add(parser.decode(bytearray(msg.pack(m))))
    assert budget.nbytes <= 1 << 20
    t, v = budget.window("DEBUG_VECT.V0", ["x"])
    assert v["x"][-1] == 99_999.0 and len(t) >= 8192  # it grew as far as the budget allowed, then kept the newest
    assert np.all(np.diff(v["x"]) == 3.0)


def test_under_a_flood_every_datagram_of_the_vehicle_is_recorded(tmp_path):
    """A vehicle sends 3000 numbered messages at 1 kHz while another process floods the port as
    fast as it can and the ground station's own thread decodes nothing: the tlog still holds all
    3000, in order (a reader thread records; decoding may fall behind)."""
    import socket

    from pymavlink.dialects.v20 import common as mav

    from groundstation.link import Link
    from groundstation.tlog import open_tlog

    port = free_port(socket.SOCK_DGRAM)
    tlog = tmp_path / "flood.tlog"
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flooder = (
        "import socket, time\n"
        "from pymavlink.dialects.v20 import common as mav\n"
        "f = mav.MAVLink_debug_vect_message(b'X', 0, 1.0, 2.0, 3.0).pack(mav.MAVLink(None, 1, 1))\n"
        "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
        "end, n = time.monotonic() + 4.0, 0\n"
        "while time.monotonic() < end:\n"
        "    for _ in range(100):\n"
        f"        s.sendto(f, ('127.0.0.1', {port}))\n"
        "    n += 100\n"
        "print(n)\n"
    )
    with Link(f"udpin:127.0.0.1:{port}", tlog=tlog) as link:
        vehicle.sendto(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(m), ("127.0.0.1", port))
        link.wait_for(lambda msg: msg.get_type() == "HEARTBEAT", timeout=5)
        flood = subprocess.Popen([sys.executable, "-c", flooder], stdout=subprocess.PIPE, text=True)
        time.sleep(0.3)
        t0 = time.monotonic()
        for k in range(3000):
            vehicle.sendto(mav.MAVLink_system_time_message(k, k).pack(m), ("127.0.0.1", port))
            time.sleep(max(0.0, t0 + 0.001 * (k + 1) - time.monotonic()))
        flooded = int(flood.communicate(timeout=30)[0])
        time.sleep(0.5)
    vehicle.close()
    log = open_tlog(tlog)
    seen = []
    while (msg := log.recv_match(type="SYSTEM_TIME")) is not None:
        seen.append(msg.time_boot_ms)
    assert seen == list(range(3000))
    assert flooded > 100_000  # the flood really came (the kernel dropped it: the socket hears the vehicle only)


def test_a_replay_streams_its_log_and_stops_at_noise_saying_so(tmp_path):
    """A 100 MB log once grew the replay from 300 to 988 MB: one poll at a high speed played the
    whole file into one list. It is streamed now (the reader's memory is tested in
    test_identify.py), and a poll plays at most POLL_MAX messages. A log that turns to noise plays
    what made sense, then stops with the count of its records."""
    veh = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    att = mav.MAVLink_attitude_message(0, 0.1, 0, 0, 0, 0, 0).pack(veh)
    recs = struct.pack(">Q", 10**15) + att
    n = 3 * Replay.POLL_MAX + 7
    (tmp_path / "big.tlog").write_bytes(recs * n)
    rp = Replay(tmp_path / "big.tlog", speed=1e12)
    sizes = []
    while not rp.done:
        sizes.append(len(rp.poll()))
    rp.close()
    assert sizes[:4] == [Replay.POLL_MAX] * 3 + [7] and rp.stats.received == n
    assert rp.events[-1][1].endswith("finished")
    noisy = tmp_path / "noisy.tlog"
    noisy.write_bytes(recs * 100 + np.random.default_rng(2).bytes(6_000_000))
    rp = Replay(noisy, speed=1e12)
    while not rp.done:
        rp.poll()
    assert rp.store.count("ATTITUDE") == 100
    assert "stopped" in rp.events[-1][1] and "mostly noise: 100 records" in rp.events[-1][1]
    with pytest.raises(OSError, match=r"over the 1000 byte limit"):
        Replay(noisy, max_bytes=1000)
