"""Ground-station ingest: lqigdg's ground station and MAVProxy on the same synthetic stream.

At rising rates, a synthetic vehicle sends HIGHRES_IMU + ATTITUDE pairs (and a 1 Hz
HEARTBEAT) over UDP for a few seconds. Each receiver runs as its own process with recording
on; afterwards its tlog is read with pymavlink and every message is counted. Reported per
rate and receiver: messages lost (sent minus recorded) and CPU time (user + system, from
/proc) per thousand messages. The two receivers take turns on the same sender code and rates
in one run, so the ratio is fair on a 2-core machine.

Needs MAVProxy (``pip install MAVProxy``; ``make bench`` installs it)::

    .venv/bin/python benchmarks/bench_ingest.py [--rates 500,1000,2000,4000,8000] [--duration 3]
"""

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink import mavutil

from groundstation.synthetic import send_stream  # first: it chooses MAVLink 2 framing for mavutil

TICK = os.sysconf("SC_CLK_TCK")


def _cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / TICK  # utime + stime


def _free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _count(tlog):
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    n = 0
    while (m := log.recv_match(type=["HIGHRES_IMU", "ATTITUDE"])) is not None:
        n += m.get_srcComponent() == 1
    return n


def _receiver(kind, port, tlog, duration, workdir):
    if kind == "lqigdg":
        cmd = [
            sys.executable,
            "-m",
            "codegen.cli",
            "gcs",
            "--no-web",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--log",
            str(tlog),
            "--duration",
            str(duration + 12),
        ]
    else:
        cmd = [
            shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py"),
            f"--master=udpin:127.0.0.1:{port}",
            f"--logfile={tlog}",
            "--daemon",
            "--non-interactive",
            f"--state-basedir={workdir}",
            "--default-modules=link",
        ]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=Path(__file__).parents[1])


def measure(kind, rate, duration, workdir):
    port = _free_udp_port()
    tlog = Path(workdir) / f"{kind}_{rate}.tlog"
    proc = _receiver(kind, port, tlog, duration, workdir)
    time.sleep(4.0)  # both start Python and pymavlink; MAVProxy loads its modules
    cpu0 = _cpu_seconds(proc.pid)
    sent = 2 * send_stream(port, rate, duration)
    time.sleep(1.5)  # let the receiver drain its socket and flush its log
    cpu = _cpu_seconds(proc.pid) - cpu0
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    got = _count(tlog) if tlog.exists() else 0
    return {
        "receiver": kind,
        "rate_pairs_per_s": rate,
        "sent": sent,
        "recorded": got,
        "lost": sent - got,
        "cpu_ms_per_1000": 1e6 * cpu / max(got, 1),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", default="500,1000,2000,4000,8000", help="HIGHRES_IMU+ATTITUDE pairs per second")
    p.add_argument("--duration", type=float, default=3.0)
    p.add_argument("--json", default=None, help="also write the rows to this file")
    a = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as work:
        for rate in [int(r) for r in a.rates.split(",")]:
            for kind in ("lqigdg", "mavproxy"):
                r = measure(kind, rate, a.duration, work)
                rows.append(r)
                print(
                    f"{kind:<9} {rate:>6} pairs/s  sent {r['sent']:>7}  lost {r['lost']:>7}  "
                    f"CPU {r['cpu_ms_per_1000']:7.1f} ms per 1000 msgs",
                    flush=True,
                )
    best = {}
    for kind in ("lqigdg", "mavproxy"):
        ok = [r["rate_pairs_per_s"] for r in rows if r["receiver"] == kind and r["lost"] == 0]
        best[kind] = max(ok, default=0)
    print(f"highest rate with zero loss: lqigdg {best['lqigdg']} pairs/s, MAVProxy {best['mavproxy']} pairs/s")
    cpu = {k: [r["cpu_ms_per_1000"] for r in rows if r["receiver"] == k and r["lost"] == 0] for k in best}
    if cpu["lqigdg"] and cpu["mavproxy"]:
        ratio = (sum(cpu["mavproxy"]) / len(cpu["mavproxy"])) / (sum(cpu["lqigdg"]) / len(cpu["lqigdg"]))
        print(f"CPU per message, MAVProxy / lqigdg (mean over loss-free rates): {ratio:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "best": best}, indent=2))


if __name__ == "__main__":
    main()
