"""libFuzzer on the firmware's MAVLink input path (ASan + UBSan): a short run in CI, the
regression inputs it found, and the seed corpus reaching the handlers."""

import subprocess
from pathlib import Path

import pytest

from hil.fuzz import build_fuzzer, run_fuzzer, seed_corpus

REGRESSIONS = Path(__file__).parent / "fuzz_regressions"


@pytest.fixture(scope="module")
def fuzzer(default_spec, tmp_path_factory):
    return build_fuzzer(default_spec, tmp_path_factory.mktemp("fuzz"))


def test_inputs_that_once_crashed_now_pass(fuzzer):
    files = sorted(REGRESSIONS.iterdir())
    assert files  # set_message_interval_huge: a float-to-integer overflow (undefined behaviour) it found
    r = subprocess.run([str(fuzzer), *map(str, files)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "runtime error" not in r.stderr


def test_a_short_fuzz_run_finds_nothing(fuzzer, tmp_path):
    corpus = seed_corpus(tmp_path / "corpus")
    rc, stats, tail = run_fuzzer(fuzzer, 20, corpus, tmp_path / "artifacts")
    assert rc == 0, tail
    assert stats["number_of_executed_units"] > 20_000  # it really ran
    assert stats["new_units_added"] > 50  # and explored: coverage grew beyond the seeds
    assert not list((tmp_path / "artifacts").iterdir())


def test_the_ground_station_parsing_path_survives_a_fuzz_run(tmp_path):
    """Atheris (libFuzzer for Python) on pymavlink's parser and Link._handle."""
    import sys

    seeds = tmp_path / "seeds"
    seed_corpus(seeds)  # the firmware's seeds carry whole frames after their first byte
    for f in list(seeds.iterdir()):
        (seeds / f"frame_{f.name}").write_bytes(f.read_bytes()[1:])
    r = subprocess.run([sys.executable, "-m", "groundstation.fuzz_gcs", "-atheris_runs=30000", str(seeds)],
                       capture_output=True, text=True, timeout=300, cwd=Path(__file__).parents[1])  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Done 30000" in r.stderr
