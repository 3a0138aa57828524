"""A campaign on Dask: runs flown in batches, each batch written to the output by the worker that flew it.

The output directory (:mod:`hil.campaign.store`) holds ``campaign.json`` (what was asked),
``runs/`` (the finished runs, a Parquet file per batch, written whole or not at all) and, at the
end, ``results.parquet`` and the report. A campaign that stops for any reason resumes from that
directory: the runs in its files are done, the others are flown. A worker that dies has its
batches rescheduled by Dask's scheduler. The client holds a batch's future only until its file
has landed.
"""

import json
import math
import os
from pathlib import Path

from .errors import CampaignError
from .flight import CoreImage, fly
from .question import Campaign
from .store import MANIFEST, RUNS, check_out, read_manifest, read_results, scan, write_atomic, write_batch
from .uncertainty import apply_to_spec

__all__ = [
    "Campaign",
    "CampaignError",
    "batches",
    "check_out",
    "connect",
    "fly_batch",
    "read_manifest",
    "read_results",
    "run_campaign",
]

BATCH_MAX = 32  #: runs per batch at most
BATCHES_PER_WORKER = 8  #: batches queued per worker at least, while there are runs enough


def _listening(scheduler):
    """Refuse at once a ``tcp://host:port`` where nothing listens: Dask's client would retry a
    refused connection for its whole timeout. Other addresses are left to Dask."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(scheduler)
    if parts.scheme != "tcp" or not parts.hostname:
        return
    try:
        port = parts.port
    except ValueError as e:
        raise CampaignError(f"campaign: --scheduler {scheduler}: {e}") from None
    if port is None:
        return
    try:
        socket.create_connection((parts.hostname, port), timeout=5).close()
    except OSError as e:
        raise CampaignError(f"campaign: cannot reach the scheduler at {scheduler}: {e}") from None


def connect(scheduler, workers):
    """A Dask client: of the cluster at ``scheduler``, or of a LocalCluster of ``workers`` processes."""
    import logging

    from distributed import Client, LocalCluster

    # after the import, which sets the level from Dask's configuration: warnings and information of
    # the scheduler, nannies and workers are not the user's business; errors still are
    logging.getLogger("distributed").setLevel(logging.ERROR)
    if scheduler:
        _listening(scheduler)
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as e:
            raise CampaignError(f"campaign: cannot reach the scheduler at {scheduler}: {e}") from None
        except ValueError as e:
            raise CampaignError(f"campaign: --scheduler {scheduler}: {e}") from None
    n = workers or len(os.sched_getaffinity(0))
    cluster = LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        silence_logs=logging.ERROR,
    )
    return Client(cluster), cluster


def close(client, cluster):
    """Close ``client`` and the local ``cluster`` it started."""
    try:
        client.close()
    finally:
        if cluster is not None:
            cluster.close()


def batches(todo, n_workers):
    """``todo`` cut into batches of one controller each, ``[(name, tasks)]``.

    A batch holds at most :data:`BATCH_MAX` runs, fewer when that keeps
    :data:`BATCHES_PER_WORKER` batches queued per worker. Its name is that of its file:
    ``<first sample>-<last sample>-<controller>``, unique in the output directory because a batch
    holds only runs no file holds.
    """
    size = max(1, min(BATCH_MAX, math.ceil(len(todo) / (BATCHES_PER_WORKER * max(1, n_workers)))))
    out = []
    for ctl in dict.fromkeys(t.controller for t in todo):
        mine = [t for t in todo if t.controller == ctl]
        for k in range(0, len(mine), size):
            chunk = mine[k : k + size]
            out.append((f"{chunk[0].index:06d}-{chunk[-1].index:06d}-{ctl}", chunk))
    return out


def fly_batch(campaign, data, out, name, tasks, image, flight=fly):
    """On a worker: fly ``tasks`` with ``flight`` and write their rows to ``out`` as batch ``name``.

    Returns the number of rows written. Raises :class:`CampaignError` if this worker does not see
    the campaign's output directory (it needs a file system shared with the client).
    """
    import socket

    if not (Path(out) / MANIFEST).is_file():
        raise CampaignError(
            f"campaign: the worker on {socket.gethostname()} does not see {out}: the output must be "
            "on a file system every worker shares (docs/campaign.md)"
        )
    rows = [flight(data, campaign.config, campaign.scenario, t, image, campaign.seed) for t in tasks]
    write_batch(out, name, rows, campaign.question_id)
    return len(rows)


def _shipped(image):
    """The core image, as a task of the graph rather than scattered data: the scheduler can compute
    it again if every worker holding it dies, where lost scattered data cannot be recovered."""
    return image


def prepare(campaign, out, notice=None):
    """Check ``out``, create it and write the manifest; returns the runs already finished there."""
    check_out(campaign, out)
    out = Path(out)
    try:
        (out / RUNS).mkdir(parents=True, exist_ok=True)
        write_atomic(out / MANIFEST, lambda tmp: tmp.write_text(json.dumps(campaign.to_json(), indent=1) + "\n"))
    except OSError as e:
        raise CampaignError(f"campaign: cannot write to {out}: {e.strerror}") from None
    return scan(campaign, out, notice)


def run_campaign(campaign, data, out, client, *, on_batch=None, notice=None, flight=fly):
    """Fly every run of ``campaign`` not yet in ``out`` on ``client``; returns (flown now, found done).

    ``on_batch(rows, done, total)`` is called as each batch's file lands; ``notice(line)`` reports
    a result file that was rejected. ``flight`` flies one run (:func:`~hil.campaign.flight.fly`).
    """
    from distributed import as_completed

    from hil.build.cache import code_hash

    out = Path(out).absolute()
    done = prepare(campaign, out, notice)
    tasks = campaign.tasks(data)
    todo = [t for t in tasks if (t.index, t.controller) not in done]
    code = code_hash("codegen", "firmware_templates", "hil")
    prefix = campaign.task_prefix(code, str(out))
    images = {}
    if todo and not campaign.redesigns:  # one core per controller, built here, shipped to the workers
        nominal = apply_to_spec(data, {}, campaign.config, design=True)
        for ctl in campaign.controllers:
            image = CoreImage.build(nominal, campaign.numeric, ctl)
            images[ctl] = client.submit(_shipped, image, key=f"core-{image.key}-{code[:16]}")
    pending = {}
    for name, chunk in batches(todo, len(client.scheduler_info()["workers"])):
        fut = client.submit(
            fly_batch,
            campaign,
            data,
            out,
            name,
            chunk,
            images.get(chunk[0].controller),
            flight,
            key=f"runs-{prefix}-{name}",
            pure=False,
        )
        pending[fut] = name
    images.clear()  # the batches hold the cores as long as they need them
    n_done = len(tasks) - len(todo)
    try:
        for fut in as_completed(list(pending)):
            name = pending.pop(fut)
            try:
                n = fut.result()
            except CampaignError:
                raise
            except Exception as e:
                raise CampaignError(
                    f"campaign: batch {name} failed on its worker: {type(e).__name__}: "
                    f"{str(e).splitlines()[0] if str(e) else ''}"
                ) from None
            fut.release()
            if not (out / RUNS / f"{name}.parquet").is_file():
                raise CampaignError(
                    f"campaign: batch {name} was reported done, but {out / RUNS / name}.parquet "
                    "is not there: do the workers share the client's file system?"
                )
            n_done += n
            if on_batch is not None:
                on_batch(n, n_done, len(tasks))
    finally:
        for f in pending:
            f.cancel()
    return len(todo), len(tasks) - len(todo)
