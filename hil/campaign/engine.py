"""A campaign on Dask: every (sample, controller) run as a task, each result on disk as it arrives.

The output directory holds ``campaign.json`` (what was asked), ``runs/`` (one Parquet file per
finished run, written whole or not at all) and, at the end, ``results.parquet`` and the report.
A campaign that stops for any reason resumes from that directory: finished runs are read back,
the others are flown. A worker that dies has its runs rescheduled by Dask's scheduler.
"""

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .errors import CampaignError
from .flight import CoreImage, Task, error_row, fly
from .uncertainty import Factor, apply_to_spec, draw

__all__ = ["Campaign", "CampaignError", "check_out", "read_manifest", "read_results", "run_campaign"]

MANIFEST = "campaign.json"
RUNS = "runs"


@dataclass(frozen=True)
class Campaign:
    """What a campaign flies; its JSON form is ``campaign.json``."""

    config: str  #: path of the rig spec, as given
    config_sha256: str
    scenario: str
    runs: int
    controllers: tuple
    factors: tuple  #: of :class:`~hil.campaign.uncertainty.Factor`
    seed: int
    numeric: str = "fixed"

    def to_json(self):
        d = asdict(self)
        d["controllers"] = list(self.controllers)
        d["factors"] = [asdict(f) for f in self.factors]
        return d

    @classmethod
    def from_json(cls, d):
        return cls(**{**d, "controllers": tuple(d["controllers"]), "factors": tuple(Factor(**f) for f in d["factors"])})

    def same_question(self, other):
        """True if ``other`` asks the same thing, its number of runs aside."""
        a, b = self.to_json(), other.to_json()
        a.pop("runs"), b.pop("runs")
        a.pop("config"), b.pop("config")
        return a == b

    def sample(self, i, data):
        """Sample ``i``: its factor values and the plant's noise seed, from ``(seed, i)`` alone."""
        noise = int(np.random.SeedSequence([self.seed, i, 1]).generate_state(1)[0])
        return draw(self.factors, self.seed, i, data), noise

    def tasks(self, data):
        """Every run: each sample flown by every controller on the same values and noise (paired)."""
        out = []
        for i in range(self.runs):
            values, noise = self.sample(i, data)
            out += [Task(i, ctl, values, noise) for ctl in self.controllers]
        return out

    @property
    def redesigns(self):
        return any(f.name.startswith("design.") for f in self.factors)


def read_manifest(directory, context):
    """The :class:`Campaign` recorded in ``directory``.

    Raises :class:`CampaignError`, its line led by ``context``, if the manifest cannot be read or
    is not one.
    """
    path = Path(directory) / MANIFEST
    try:
        return Campaign.from_json(json.loads(path.read_text()))
    except OSError as e:
        raise CampaignError(f"{context}: cannot read {path}: {e.strerror}") from None
    except (ValueError, TypeError, KeyError) as e:
        raise CampaignError(f"{context}: {path} is not a campaign manifest ({e})") from None


def check_out(campaign, out):
    """Refuse ``out`` before anything starts (no file is written).

    ``out`` must be a directory that can be written, or be creatable; if it holds a manifest, it
    must be this campaign's. Raises :class:`CampaignError`.
    """
    p = Path(out)
    probe = p
    while not probe.exists():
        probe = probe.parent
    if p.exists() and not p.is_dir():
        raise CampaignError(f"campaign: --out {out} is a file, not a directory")
    if not os.access(probe, os.W_OK):
        raise CampaignError(f"campaign: cannot write to {out}: permission denied")
    if (p / MANIFEST).exists():
        try:
            old = read_manifest(p, "campaign")
        except CampaignError as e:
            raise CampaignError(f"{e}; choose another --out") from None
        if not old.same_question(campaign):
            what = f"{old.scenario}, seed {old.seed}, {len(old.factors)} factors, spec {old.config_sha256[:12]}"
            raise CampaignError(f"campaign: {out} holds another campaign ({what}); choose another --out")


def prepare(campaign, out):
    """Check ``out`` and write the manifest; returns the keys of the runs already finished there."""
    check_out(campaign, out)
    out = Path(out)
    runs = out / RUNS
    try:
        runs.mkdir(parents=True, exist_ok=True)
        probe = out / ".lqigdg-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise CampaignError(f"campaign: cannot write to {out}: {e.strerror}") from None
    write_atomic(out / MANIFEST, lambda tmp: tmp.write_text(json.dumps(campaign.to_json(), indent=1) + "\n"))
    return {p.stem for p in runs.glob("*.parquet")}


def run_key(task):
    """The name of ``task``'s result file: sample and controller."""
    return _key(task.index, task.controller)


def _key(sample, controller):
    return f"{sample:06d}-{controller}"


def write_atomic(path, write):
    """``write(tmp)`` into a temporary file beside ``path``, then rename it into place: whole or not at all."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def write_row(out, row):
    """One finished run as ``runs/<sample>-<controller>.parquet``, renamed into place once whole."""
    path = Path(out) / RUNS / f"{_key(row['sample'], row['controller'])}.parquet"
    write_atomic(path, lambda tmp: pq.write_table(pa.Table.from_pylist([row]), tmp))


def read_results(out, runs=None):
    """Every finished run of ``out`` as a pyarrow Table, sorted by sample and controller."""
    files = sorted((Path(out) / RUNS).glob("*.parquet"))
    if not files:
        return None
    t = pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")
    if runs is not None:
        t = t.filter(pa.compute.less(t["sample"], runs))
    return t.sort_by([("sample", "ascending"), ("controller", "ascending")])


def connect(scheduler, workers):
    """A Dask client: of the cluster at ``scheduler``, or of a LocalCluster of ``workers`` processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as e:
            raise CampaignError(f"campaign: cannot reach the scheduler at {scheduler}: {e}") from None
        except ValueError as e:
            raise CampaignError(f"campaign: --scheduler {scheduler}: {e}") from None
    n = workers or len(os.sched_getaffinity(0))
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0")  # fmt: skip
    return Client(cluster), cluster


def _shipped(image):
    """The core image, as a task of the graph rather than scattered data: the scheduler can compute
    it again if every worker holding it dies, where lost scattered data cannot be recovered."""
    return image


def run_campaign(campaign, data, out, client, *, on_result=None):
    """Fly every run of ``campaign`` not yet in ``out`` on ``client``; returns (flown now, found done).

    ``on_result(row, done, total)`` is called as each run is written.
    """
    from distributed import as_completed

    done = prepare(campaign, out)
    tasks = campaign.tasks(data)
    todo = [t for t in tasks if run_key(t) not in done]
    images = {}
    if todo and not campaign.redesigns:  # one core per controller, built here, shipped to the workers
        nominal = apply_to_spec(data, {}, campaign.config, design=True)
        for ctl in campaign.controllers:
            image = CoreImage.build(nominal, campaign.numeric, ctl)
            images[ctl] = client.submit(_shipped, image, key=f"core-{image.key}")
    futures = [client.submit(fly, data, campaign.config, campaign.scenario, t, images.get(t.controller),
                             campaign.seed, key=f"run-{run_key(t)}-{campaign.config_sha256[:8]}",
                             pure=False) for t in todo]  # fmt: skip
    by_future = dict(zip(futures, todo, strict=True))
    n_done = len(tasks) - len(todo)
    try:
        for fut in as_completed(futures):
            task = by_future[fut]
            try:
                row = fut.result()
            except Exception as e:  # the run raised: recorded as what it is, with the reason
                row = error_row(task, campaign.seed, e)
            write_row(out, row)
            n_done += 1
            if on_result is not None:
                on_result(row, n_done, len(tasks))
    finally:
        for f in futures:
            f.cancel()
    return len(todo), len(tasks) - len(todo)
