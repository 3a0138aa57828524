"""The simulator's HIL codec against pymavlink, the reference: byte for byte out, message for message in."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from hil.sim.codec import ControlsReader, hil_sensor_frame


def hil_sensor_message(time_usec, gyro, accel, mag, encoder=0):
    """The reference: pymavlink's HIL_SENSOR of SI readings (MAVLink carries gauss), all fields valid,
    the yaw encoder's count as the pressure altitude."""
    return mavlink2.MAVLink_hil_sensor_message(
        int(time_usec),
        *[float(v) for v in accel],
        *[float(v) for v in gyro],
        *[float(v) / 100.0 for v in mag],
        0,
        0,
        float(encoder),
        0,
        0x1FFF,
        0,
    )


@pytest.mark.parametrize("seed", range(5))
def test_hil_sensor_frames_are_pymavlinks_byte_for_byte(seed):
    rng = np.random.default_rng(seed)
    mav = mavlink2.MAVLink(None, srcSystem=200, srcComponent=25)
    for seq in range(300):  # past the 8-bit sequence's wrap
        t = int(rng.integers(0, 2**63))
        gy, ac, mg = rng.normal(0, 5, 3), rng.normal(0, 10, 3), rng.normal(0, 50, 3)
        if seq % 7 == 0:
            gy[:] = 0.0  # zeros in the middle of the payload are kept, trailing ones cut
        mav.seq = seq % 256  # pymavlink counts in send(); pack() takes the sequence as it stands
        enc = int(rng.integers(-(2**24), 2**24)) if seq % 2 else 0  # a rig with a yaw encoder, and one without
        assert hil_sensor_frame(seq, 200, 25, t, gy, ac, mg, enc) == hil_sensor_message(t, gy, ac, mg, enc).pack(mav)


def _controls(mav, t, values, flags=1):
    return mavlink2.MAVLink_hil_actuator_controls_message(t, [*values, *[0.0] * (16 - len(values))], 0, flags).pack(mav)


def test_controls_are_found_in_a_stream_cut_anywhere_among_other_frames_and_noise():
    rng = np.random.default_rng(1)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    want, stream = [], b""
    for k in range(200):
        vals = rng.uniform(0, 1, 4).astype(np.float32).tolist()
        frame = _controls(mav, 4000 * k + 1, vals)
        want.append((4000 * k + 1, 1, vals))
        stream += frame
        kind = k % 4
        if kind == 1:
            stream += mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)  # another message
        elif kind == 2:
            stream += bytes(rng.integers(0, 256, 17, dtype=np.uint8))  # noise, maybe holding 0xFD / 0xFE
        elif kind == 3:
            bad = bytearray(_controls(mav, 99, [0.5] * 4))
            bad[-1] ^= 0xFF  # a frame whose CRC fails is never taken
            stream += bytes(bad)
    reader, got = ControlsReader(), []
    i = 0
    while i < len(stream):
        n = int(rng.integers(1, 60))
        got += reader.feed(stream[i : i + n])
        i += n
    assert [(t, f, list(c[:4])) for t, f, c in got] == [(t, f, v) for t, f, v in want]
    assert reader.bad_crc >= 50


def _mavlink1_signed_plain():
    """A MAVLink 1 HEARTBEAT, then a signed HIL_ACTUATOR_CONTROLS (7, 0.25), then a plain one (8, 0.75)."""
    mav1 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav1.WIRE_PROTOCOL_VERSION = "1.0"
    v1 = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav1, force_mavlink1=True)
    signer = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.link_id = 1
    signer.signing.sign_outgoing = True
    signed = _controls(signer, 7, [0.25] * 4)
    plain = _controls(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1), 8, [0.75] * 4)
    return v1 + signed + plain


def test_a_mavlink1_frame_and_a_signed_frame_are_stepped_over():
    got = ControlsReader().feed(_mavlink1_signed_plain())
    assert [(t, c[0]) for t, _, c in got] == [(7, 0.25), (8, 0.75)]


# ---- the compiled codec (hil.sim.lockstep_kernel) against the same references ----------------


def _compiled_reader(stream_chunks):
    """Feed chunks to the compiled search as the lockstep does: one buffer, consumed bytes dropped."""
    from hil.sim.lockstep_kernel import CRC_EXTRA, next_controls

    buf, length, out = np.zeros(4096, dtype=np.uint8), 0, []
    controls = np.zeros(16, dtype=np.float32)
    for chunk in stream_chunks:
        buf[length : length + len(chunk)] = np.frombuffer(chunk, dtype=np.uint8)
        length += len(chunk)
        while True:
            used, found, t, flags = next_controls(buf, length, CRC_EXTRA, controls)
            buf[: length - used] = buf[used:length].copy()
            length -= used
            if not found:
                break
            out.append((int(t), int(flags), controls.tolist()))
    return out


@pytest.mark.parametrize("seed", range(3))
def test_compiled_hil_sensor_frames_are_pymavlinks_byte_for_byte(seed):
    from hil.sim.lockstep_kernel import hil_sensor_into

    rng = np.random.default_rng(seed)
    mav = mavlink2.MAVLink(None, srcSystem=200, srcComponent=25)
    out = np.zeros(300, dtype=np.uint8)
    for seq in range(300):
        t = int(rng.integers(0, 2**62))
        gy, ac, mg = rng.normal(0, 5, 3), rng.normal(0, 10, 3), rng.normal(0, 50, 3)
        if seq % 7 == 0:
            gy[:] = 0.0
        mav.seq = seq % 256
        enc = int(rng.integers(-(2**24), 2**24)) if seq % 2 else 0
        n = hil_sensor_into(out, seq, 200, 25, t, gy, ac, mg, float(enc))
        assert bytes(out[:n]) == hil_sensor_message(t, gy, ac, mg, enc).pack(mav)


def test_the_compiled_search_finds_what_the_reader_finds_in_a_stream_cut_anywhere():
    rng = np.random.default_rng(2)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    stream = b""
    for k in range(200):
        stream += _controls(mav, 4000 * k + 1, rng.uniform(0, 1, 4).astype(np.float32).tolist(), flags=k % 3)
        if k % 3 == 1:
            stream += mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
        elif k % 3 == 2:
            bad = bytearray(_controls(mav, 99, [0.5] * 4))
            bad[5] ^= 0x01  # CRC fails: never taken
            stream += bytes(bad) + bytes(rng.integers(0, 256, 11, dtype=np.uint8))
    cuts = np.cumsum(rng.integers(1, 70, 400))
    chunks = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=False) if a < len(stream)]
    want = [(t, f, list(c)) for t, f, c in ControlsReader().feed(stream)]
    got = _compiled_reader(chunks)
    assert len(got) == 200
    assert [(t, f, c) for t, f, c in got] == [(t, f, [float(np.float32(v)) for v in c]) for t, f, c in want]


def test_the_compiled_search_steps_over_mavlink1_and_reads_signed_frames():
    assert [(t, c[0]) for t, _, c in _compiled_reader([_mavlink1_signed_plain()])] == [(7, 0.25), (8, 0.75)]


def test_the_bytes_the_lockstep_waits_for_are_never_more_than_the_search_needs():
    """:func:`frame_shortfall` sets how many bytes the compiled loop waits for (SO_RCVLOWAT). Fed
    a stream of MAVLink 1, signed, plain and truncated frames a byte at a time, as a UART sends
    them, the search moves on at no byte short of that count, and the whole stream is found."""
    from hil.sim.lockstep_kernel import CRC_EXTRA, frame_shortfall, next_controls

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    stream = b"".join(
        [
            _mavlink1_signed_plain(),
            mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav),
            _controls(mav, 9, [0.0] * 4, flags=0),  # all zeros after the time: the payload is cut short
            *[_controls(mav, 10 + k, [0.125 * k] * 4) for k in range(3)],
        ]
    )
    buf, controls = np.zeros(4096, dtype=np.uint8), np.zeros(16, dtype=np.float32)
    length, found = 0, []
    for i in range(len(stream) + 1):
        while True:  # the lockstep's search: consumed bytes dropped, an incomplete frame kept
            used, got, t, _ = next_controls(buf, length, CRC_EXTRA, controls)
            buf[: length - used] = buf[used:length].copy()
            length -= used
            if not got:
                break
            found.append((int(t), float(controls[0])))
        short = frame_shortfall(buf, length)
        assert short >= 1
        if i + short <= len(stream):  # every byte short of the count leaves the search where it is
            for k in range(1, short):
                probe = buf.copy()
                probe[length : length + k] = np.frombuffer(stream[i : i + k], dtype=np.uint8)
                assert next_controls(probe, length + k, CRC_EXTRA, controls)[:2] == (0, False)
        if i < len(stream):
            buf[length] = stream[i]
            length += 1
    assert found == [(7, 0.25), (8, 0.75), (9, 0.0), (10, 0.0), (11, 0.125), (12, 0.25)]
    assert length == 0 and frame_shortfall(buf, 0) == 8


def test_frames_are_the_messages_pymavlink_parses():
    from hil.sim.codec import frames

    rng = np.random.default_rng(3)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [mavlink2.MAVLink_attitude_message(k, *rng.normal(size=6)) for k in range(30)]
    msgs += [mavlink2.MAVLink_debug_vect_message(b"INTEG", k, *rng.normal(size=3)) for k in range(30)]
    data = b"".join(m.pack(mav) + bytes(rng.integers(0, 256, 3, dtype=np.uint8)) for m in msgs)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    parsed = [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    want = [(m.get_msgId(), bytes(m.get_msgbuf()[10 : 10 + m.get_msgbuf()[1]])) for m in parsed]
    assert [(i, p) for i, p in frames(data)] == want
    assert len(want) == 60
