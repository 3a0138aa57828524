"""libFuzzer on the firmware's MAVLink input path (ASan + UBSan): a short run in CI, the
regression inputs it found, and the seed corpus reaching the handlers."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from hil.build.fuzz import build_fuzzer, run_fuzzer, seed_corpus

pytestmark = pytest.mark.xdist_group("fuzz")  # its module fixtures are built once, on one worker

REGRESSIONS = Path(__file__).parent / "fuzz_regressions"
GCS_TARGET = Path(__file__).parent / "fuzz" / "gcs_target.py"
FILE_TARGET = Path(__file__).parent / "fuzz" / "file_target.py"


@pytest.fixture(scope="module")
def fuzzer(default_spec, tmp_path_factory):
    return build_fuzzer(default_spec, tmp_path_factory.mktemp("fuzz"))


def test_inputs_that_once_crashed_now_pass(fuzzer):
    files = sorted((REGRESSIONS / "firmware").iterdir())
    assert files  # set_message_interval_huge: a float-to-integer overflow (undefined behaviour) it found
    r = subprocess.run([str(fuzzer), *map(str, files)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "runtime error" not in r.stderr


def test_the_seeds_of_the_gain_set_and_storage_paths_start_inside_them(fuzzer, default_spec, firmware, tmp_path):
    """The storage seeds are records the firmware loads (a SITL booted on one takes its values),
    and every seed, gain set and storage slots included, runs clean under ASan and UBSan."""
    from groundstation import commands
    from hil.build.fuzz import storage_record
    from hil.sim.lockstep import MavlinkSitl

    store = tmp_path / "STORE"
    (tmp_path / "STORE.0").write_bytes(storage_record(default_spec, 5, values={"SR_IMU": 25.0}))
    with MavlinkSitl(firmware, store=store) as sim:
        sim.await_gcs(lambda m: m.get_type() == "STATUSTEXT" and m.text == "storage: parameters loaded")
        assert commands.get_params(sim.link)["SR_IMU"] == 25.0
    corpus = seed_corpus(tmp_path / "corpus", spec=default_spec)
    seeds = sorted(p for p in corpus.iterdir() if p.name.startswith(("storage_", "record_8", "record_9")))
    assert len(seeds) == 7
    r = subprocess.run([str(fuzzer), *map(str, seeds)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "runtime error" not in r.stderr, r.stderr[-2000:]


def test_a_short_fuzz_run_finds_nothing(fuzzer, default_spec, tmp_path):
    corpus = seed_corpus(tmp_path / "corpus", spec=default_spec)
    rc, stats, tail = run_fuzzer(fuzzer, None, corpus, tmp_path / "artifacts", runs=40_000)
    assert rc == 0, tail
    assert stats["number_of_executed_units"] >= 40_000  # it really ran
    assert stats["new_units_added"] > 50  # and explored: coverage grew beyond the seeds
    assert not list((tmp_path / "artifacts").iterdir())


def test_a_short_fuzz_run_of_the_signed_build_finds_nothing(default_spec, tmp_path):
    """The signed shell, seeded with correctly signed frames: signature checks, refusals and the
    eviction of signing streams under the fuzzer, each GCS record a datagram of its own."""
    from test_signing import KEY

    exe = build_fuzzer(default_spec, tmp_path / "fuzz", signing_key=KEY)
    corpus = seed_corpus(tmp_path / "corpus", signing_key=KEY, spec=default_spec)
    rc, stats, tail = run_fuzzer(exe, None, corpus, tmp_path / "artifacts", runs=20_000)
    assert rc == 0, tail
    assert stats["number_of_executed_units"] >= 20_000 and stats["new_units_added"] > 50
    assert not list((tmp_path / "artifacts").iterdir())


def test_the_ground_station_parsing_path_survives_a_fuzz_run(tmp_path):
    """Atheris (libFuzzer for Python) on pymavlink's parser and Link._handle."""
    seeds = tmp_path / "seeds"
    seed_corpus(seeds)  # the firmware's seeds carry whole frames after their first byte
    for f in list(seeds.iterdir()):
        (seeds / f"frame_{f.name}").write_bytes(f.read_bytes()[1:])
    artifacts = tmp_path / "artifacts"
    artifacts.mkdir()
    r = subprocess.run(
        [sys.executable, str(GCS_TARGET), "-atheris_runs=30000", f"-artifact_prefix={artifacts}/", str(seeds)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Done 30000" in r.stderr
    assert not list(artifacts.iterdir())


def test_the_ground_station_fuzz_regressions_replay_within_memory(tmp_path):
    """Every input the ground-station fuzzer once failed on (an out-of-memory: invented DEBUG_VECT
    names each took a ring buffer) runs through the target again, under a 1 GiB RSS limit."""
    inputs = sorted((REGRESSIONS / "groundstation").iterdir())
    assert inputs
    r = subprocess.run(
        [sys.executable, str(GCS_TARGET), "-rss_limit_mb=1024", f"-artifact_prefix={tmp_path}/", *map(str, inputs)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert all(f"Running: {p}" in r.stderr for p in inputs)


def test_the_spec_and_tlog_readers_survive_a_fuzz_run(tmp_path):
    """Atheris on the readers of a user's files: the shipped specs and a recorded log as seeds,
    each refusal the reader's own error, nothing else raised."""
    import struct

    from pymavlink.dialects.v20 import common as mav

    seeds = tmp_path / "seeds"
    seeds.mkdir()
    for toml in sorted((Path(__file__).parents[1] / "configs").glob("*.toml"))[:4]:
        (seeds / toml.name).write_bytes(b"\x01" + toml.read_bytes())
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [
        mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3),
        mav.MAVLink_attitude_message(4, 0.1, 0, 0, 0, 0, 0),
        mav.MAVLink_named_value_int_message(4, b"GAIN_ID", 7),
    ]
    (seeds / "log").write_bytes(
        b"\x00" + b"".join(struct.pack(">Q", 10**15 + k) + f.pack(m) for k, f in enumerate(frames * 3))
    )
    artifacts = tmp_path / "artifacts"
    artifacts.mkdir()
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    r = subprocess.run(
        [
            sys.executable,
            str(FILE_TARGET),
            "-atheris_runs=10000",
            "-max_len=4096",
            f"-artifact_prefix={artifacts}/",
            str(seeds),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env={**os.environ, "TMPDIR": str(tmp)},
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Done 10000" in r.stderr
    assert not list(artifacts.iterdir())
    assert not list(tmp.iterdir())  # the target's scratch files went with it
