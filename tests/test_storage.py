"""The vehicle's persistent storage on the POSIX firmware: parameters and the signing clock kept
across a reboot, two slots that survive a write cut short, MAV_CMD_PREFLIGHT_STORAGE, and the
replays a forgotten signing stream used to let through (after a reboot, after an eviction)."""

import pytest
from pymavlink.dialects.v20 import common as mav
from test_signing import REFUSED, _armed, _steps, _texts, packer

from groundstation import commands
from hil.build.fuzz import read_storage_record
from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import Plant, PlantOptions

from conftest import SIGNING_KEY

ARM = mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
DISARM = mav.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)


def _says(sim, text):
    """Wait for the vehicle's STATUSTEXT ``text`` (what it said meanwhile is kept in its telemetry)."""
    return sim.await_gcs(lambda m: m.get_type() == "STATUSTEXT" and m.text == text)


def _arms_and_disarms(sim, plant, station):
    """A second signed ground station (``station``, a packer) arms and disarms the vehicle; returns
    its ARM frame, as an eavesdropper captured it."""
    captured = ARM.pack(station)
    sim.gcs_heartbeat()
    _steps(sim, plant, 10)
    sim.send_as_gcs(captured)
    _says(sim, "armed")
    sim.send_as_gcs(DISARM.pack(station))
    _says(sim, "disarmed")
    return captured


def _param(sim, name):
    return commands.get_params(sim.link)[name]


def test_parameters_are_kept_across_a_reboot_and_a_fresh_vehicle_keeps_none(default_spec, firmware, tmp_path):
    store = tmp_path / "vehicle.store"
    with MavlinkSitl(firmware, store=store) as sim:
        assert commands.set_param(sim.link, "SR_SERVO", 7.0) == 7.0
    assert {p.name for p in tmp_path.iterdir()} <= {"vehicle.store.0", "vehicle.store.1"}
    with MavlinkSitl(firmware, store=store) as sim:  # the same vehicle, rebooted
        assert _param(sim, "SR_SERVO") == 7.0
        assert "storage: parameters loaded" in _texts(sim)
    with MavlinkSitl(firmware) as sim:  # no storage: the compiled defaults
        default = next(
            p.default for p in __import__("codegen.params").params.parameters(default_spec) if p.name == "SR_SERVO"
        )
        assert _param(sim, "SR_SERVO") == pytest.approx(default)


def test_a_write_cut_short_leaves_the_previous_record(default_spec, firmware, tmp_path):
    """Each save goes to the slot the newest record is not in. A newer slot that is truncated, or
    whose CRC fails, is ignored as a whole, and the previous record is loaded."""
    store = tmp_path / "v.store"
    with MavlinkSitl(firmware, store=store) as sim:
        commands.set_param(sim.link, "SR_SERVO", 5.0)
        commands.set_param(sim.link, "SR_SERVO", 9.0)
    slots = {k: (tmp_path / f"v.store.{k}").read_bytes() for k in (0, 1)}
    seq = {k: read_storage_record(default_spec, b)[0] for k, b in slots.items()}
    newest, older = max(seq, key=seq.get), min(seq, key=seq.get)
    for damaged in (slots[newest][: len(slots[newest]) // 2], slots[newest][:-1] + bytes([slots[newest][-1] ^ 1])):
        (tmp_path / f"v.store.{newest}").write_bytes(damaged)
        with MavlinkSitl(firmware, store=store) as sim:
            assert _param(sim, "SR_SERVO") == 5.0  # the older, whole record
    (tmp_path / f"v.store.{older}").write_bytes(b"\0" * len(slots[older]))
    with MavlinkSitl(firmware, store=store) as sim:  # neither slot valid: the defaults, said plainly
        assert "storage: parameters loaded" not in _texts(sim)


def test_preflight_storage_reads_writes_and_resets_and_waits_for_disarm(firmware, tmp_path):
    store = tmp_path / "v.store"
    with MavlinkSitl(firmware, store=store) as sim:
        commands.set_param(sim.link, "SR_SERVO", 3.0)
        commands.storage(sim.link, "write")
        commands.set_param(sim.link, "SR_IMU", 2.0)
        sim.link.mav.param_set_send(1, 1, b"SR_IMU", 2.0, 9)
        sim.arm(True)
        with pytest.raises(commands.CommandRefusedError, match="result 1"):  # TEMPORARILY_REJECTED
            commands.storage(sim.link, "reset")
        sim.arm(False)
        commands.storage(sim.link, "reset")
        params = commands.get_params(sim.link)
    with MavlinkSitl(firmware, store=store) as sim:
        assert commands.get_params(sim.link) == params  # the defaults, stored
    with MavlinkSitl(firmware) as sim:  # without storage the command is unsupported, not silently ignored
        with pytest.raises(commands.CommandRefusedError, match="result 3"):  # UNSUPPORTED
            commands.storage(sim.link, "write")


def test_a_signed_arm_captured_before_a_reboot_is_refused_after_it(default_spec, signed_firmware, tmp_path):
    """A second signed ground station (link 7) arms and disarms; the vehicle reboots. Its signing
    table is empty then, and MAVLink's rule takes a new stream's frame up to a minute old: the
    captured ARM, replayed at once, armed the rig. The stored clock refuses it now."""
    store = tmp_path / "signed.store"
    plant = Plant(default_spec, PlantOptions(seed=21))
    with MavlinkSitl(signed_firmware, signing_key=SIGNING_KEY, store=store) as sim:
        captured = _arms_and_disarms(sim, plant, packer(SIGNING_KEY, link_id=7))
    plant = Plant(default_spec, PlantOptions(seed=22))
    with MavlinkSitl(signed_firmware, signing_key=SIGNING_KEY, store=store) as sim:  # rebooted
        sim.gcs_heartbeat()
        _steps(sim, plant, 10)
        sim.send_as_gcs(captured)
        _says(sim, REFUSED + "76")
        _steps(sim, plant, 50)
        assert not _armed(sim) and "armed" not in _texts(sim)
        sim.send_as_gcs(ARM.pack(packer(SIGNING_KEY, link_id=7)))  # the same station, a fresh frame
        _says(sim, "armed")


def test_an_evicted_stream_cannot_be_replayed(default_spec, signed_firmware):
    """Link 1 arms and disarms; 16 new signed streams evict it (the table holds 16). Its captured
    ARM, 5 s old, came back as a new stream inside MAVLink's minute and armed the rig; the floor
    that eviction raises refuses it."""
    plant = Plant(default_spec, PlantOptions(seed=23))
    with MavlinkSitl(signed_firmware, signing_key=SIGNING_KEY) as sim:
        captured = _arms_and_disarms(sim, plant, packer(SIGNING_KEY, link_id=1))
        for link_id in range(2, 19):
            sim.gcs_heartbeat()  # the operator's own stream stays the most recent
            sim.send_as_gcs(
                mav.MAVLink_param_request_read_message(1, 1, b"SR_IMU", -1).pack(packer(SIGNING_KEY, link_id))
            )
            sim.await_gcs(lambda m: m.get_type() == "PARAM_VALUE")  # heard: its stream took a slot
        n_armed = _texts(sim).count("armed")
        sim.send_as_gcs(captured)
        _says(sim, REFUSED + "76")
        _steps(sim, plant, 50)
        assert not _armed(sim) and _texts(sim).count("armed") == n_armed
