"""A campaign's output directory: the manifest, the result files the workers write, and reading them back.

``DIR/campaign.json`` holds the question. ``DIR/runs/`` holds the results as a Parquet dataset of
batch files, ``<first sample>-<last sample>-<controller>.parquet``, each written by the worker that
flew its runs and renamed into place once whole. Each file's schema metadata carries the
campaign's question id. A file that cannot be read, or that belongs to another question, is moved
aside to ``DIR/runs/rejected/`` and its runs count as not flown.
"""

import json
import os
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .errors import CampaignError
from .question import Campaign

__all__ = ["MANIFEST", "RUNS", "check_out", "read_manifest", "read_results", "scan", "write_atomic", "write_batch"]

MANIFEST = "campaign.json"
RUNS = "runs"
REJECTED = "rejected"
QUESTION_KEY = b"lqigdg.campaign.question"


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
    if p.exists() and not p.is_dir():
        raise CampaignError(f"campaign: --out {out} is a file, not a directory")
    probe = p.absolute()
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise CampaignError(f"campaign: cannot create --out {out}: {probe} is a file, not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise CampaignError(f"campaign: cannot write to {out}: permission denied on {probe}")
    if (p / MANIFEST).exists():
        try:
            old = read_manifest(p, "campaign")
        except CampaignError as e:
            raise CampaignError(f"{e}; choose another --out") from None
        if not old.same_question(campaign):
            what = f"{old.scenario}, seed {old.seed}, {len(old.factors)} factors, spec {old.config_sha256[:12]}"
            raise CampaignError(f"campaign: {out} holds another campaign ({what}); choose another --out")


def write_atomic(path, write):
    """``write(tmp)`` into a temporary file beside ``path``, then rename it into place: whole or not at all.

    The temporary name is unique across processes and machines that share the directory.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_batch(out, name, rows, question_id):
    """``rows`` as ``runs/<name>.parquet`` with the question's id in its metadata; returns the path."""
    table = pa.Table.from_pylist(rows)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), QUESTION_KEY: question_id.encode()})
    path = Path(out) / RUNS / f"{name}.parquet"
    write_atomic(path, lambda tmp: pq.write_table(table, tmp))
    return path


def _read(path, campaign):
    """The table in ``path``, or the reason it is not one of ``campaign``'s result files."""
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as e:
        return None, f"unreadable ({str(e).splitlines()[0]})"
    meta = table.schema.metadata or {}
    got = meta.get(QUESTION_KEY, b"").decode(errors="replace")
    if got and got != campaign.question_id:
        return None, f"written by another campaign (question {got}, this one {campaign.question_id})"
    if not {"sample", "controller", "seed"} <= set(table.column_names):
        return None, "not a table of runs (no sample, controller or seed column)"
    if table.num_rows and set(table["seed"].to_pylist()) != {campaign.seed}:
        return None, f"rows of another seed than {campaign.seed}"
    return table, ""


def scan(campaign, out, notice=None):
    """The ``(sample, controller)`` of every run finished in ``out``, from the files.

    A file that cannot be read or is another campaign's is moved to ``runs/rejected/``, reported
    in one line through ``notice(text)``, and its runs are flown again.
    """
    runs = Path(out) / RUNS
    done = set()
    for path in sorted(runs.glob("*.parquet")):
        table, why = _read(path, campaign)
        if table is None:
            aside = runs / REJECTED / path.name
            aside.parent.mkdir(exist_ok=True)
            os.replace(path, aside)
            if notice is not None:
                notice(f"campaign: {path} is {why}; moved to {aside}, its runs fly again")
            continue
        done.update(zip(table["sample"].to_pylist(), table["controller"].to_pylist(), strict=True))
    return done


def read_results(out, runs=None):
    """Every finished run of ``out`` as a pyarrow Table, sorted by sample and controller, each run once."""
    files = sorted((Path(out) / RUNS).glob("*.parquet"))
    if not files:
        return None
    t = pa.concat_tables([pq.read_table(f).replace_schema_metadata(None) for f in files], promote_options="default")
    if runs is not None:
        t = t.filter(pc.less(t["sample"], runs))
    t = t.sort_by([("sample", "ascending"), ("controller", "ascending")])
    keys = list(zip(t["sample"].to_pylist(), t["controller"].to_pylist(), strict=True))
    first = [i for i, k in enumerate(keys) if i == 0 or k != keys[i - 1]]
    return t.take(first) if len(first) < t.num_rows else t
