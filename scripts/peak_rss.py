#!/usr/bin/env python3
"""Peak memory of the whole server on the issue-5 memory case (issue 5, "Memory").

Starts `rigidity serve` on a fresh database, uploads the synthetic dancer (3001-vertex
mesh, 200 frames of 1000 points: `rigidity synth dancer`), submits one job with the
default parameters plus clusters 13 and window 2, polls it until it succeeds, downloads
its result, skinned GLB and every frame, and measures the server's memory: VmRSS sampled
every 0.2 s from /proc/PID/status (each sample labelled with the stage: upload, queued,
running frame k, downloads) and VmHWM (the kernel's peak RSS) at the end.

    cargo build --release
    python3 scripts/peak_rss.py [--binary target/release/rigidity] [--limit-mib 1024]
                                [--api-key KEY] [--json OUT.json]

Exits 1 if VmHWM is over the limit (default 1 GiB) or the job does not succeed. With an
API key (or $RIGIDITY_API_KEY) the server is started with RIGIDITY_API_KEYS=hardening:KEY
and every request carries `Authorization: Bearer KEY`. Linux only (/proc).
"""

import argparse
import json
import os
import sys
import tempfile
import threading
import time

sys.dont_write_bytecode = True  # no __pycache__ in the working tree
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from service_client import (  # noqa: E402
    TERMINAL,
    Client,
    Server,
    api_key_from,
    default_binary,
    synth,
    wait_ready,
)


def status_kib(pid, field):
    """A `kB` field of /proc/PID/status (VmRSS, VmHWM), in KiB; None once gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


class Sampler(threading.Thread):
    """Samples VmRSS every `period` s, labelling each sample with the current stage."""

    def __init__(self, pid, period=0.2):
        super().__init__(daemon=True)
        self.pid, self.period = pid, period
        self.stage = "startup"
        self.samples = []  # (seconds, KiB, stage)
        self.stop_flag = threading.Event()
        self.t0 = time.monotonic()

    def run(self):
        while not self.stop_flag.is_set():
            rss = status_kib(self.pid, "VmRSS")
            if rss is None:
                return
            self.samples.append((time.monotonic() - self.t0, rss, self.stage))
            self.stop_flag.wait(self.period)

    def peak_by_stage(self):
        """The stage names in order, each with its largest sample."""
        order, peak = [], {}
        for _, kib, stage in self.samples:
            key = stage.split(" frame ")[0]
            if key not in peak:
                order.append(key)
                peak[key] = 0
            peak[key] = max(peak[key], kib)
        return [(k, peak[k]) for k in order]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--binary", default=default_binary())
    ap.add_argument("--limit-mib", type=float, default=1024.0)
    ap.add_argument("--clusters", type=int, default=13)
    ap.add_argument("--window", type=int, default=2)
    ap.add_argument("--api-key", default=None, help="Bearer key (default: $RIGIDITY_API_KEY)")
    ap.add_argument("--server-arg", action="append", default=[], help="extra `serve` argument")
    ap.add_argument("--json", default=None, help="write the figures and samples here")
    args = ap.parse_args()
    key = api_key_from(args.api_key)

    with tempfile.TemporaryDirectory(prefix="rigidity-rss-") as tmp:
        mesh, sequence = synth(args.binary, "dancer", os.path.join(tmp, "dancer"))
        print(f"dancer: mesh.glb {len(mesh)} B, sequence.json {len(sequence)} B")
        server = Server(args.binary, os.path.join(tmp, "rss.sqlite3"),
                        os.path.join(tmp, "server.log"), key, args.server_arg)
        base = server.start()
        sampler = Sampler(server.pid)
        sampler.start()
        try:
            wait_ready(base, key)
            c = Client(base, key, timeout=600)
            idle_kib = status_kib(server.pid, "VmRSS")
            sampler.stage = "upload mesh"
            m = c.json("POST", "/v1/meshes?name=dancer", mesh, "model/gltf-binary", expect=(201,))
            sampler.stage = "upload sequence"
            s = c.json("POST", "/v1/sequences", sequence, "application/json", expect=(201,))
            sampler.stage = "queued"
            params = {"clusters": args.clusters, "window": args.window}
            t_job = time.monotonic()
            job = c.json("POST", "/v1/jobs", {"mesh_id": m["id"], "sequence_id": s["id"],
                                              "params": params}, expect=(202,))
            last = None
            while job["status"] not in TERMINAL:
                time.sleep(0.5)
                job = c.json("GET", f"/v1/jobs/{job['id']}")
                p = job["progress"]
                if job["status"] == "running":
                    sampler.stage = f"running frame {p['frames_done']}/{p['frames_total']}"
                if (job["status"], p["frames_done"] // 20) != last:
                    last = (job["status"], p["frames_done"] // 20)
                    rss = status_kib(server.pid, "VmRSS") or 0
                    print(f"  {time.monotonic() - t_job:6.1f} s  {job['status']:9s} "
                          f"frame {p['frames_done']:3d}/{p['frames_total']}  RSS {rss / 1024:7.1f} MiB")
            solve_s = time.monotonic() - t_job
            if job["status"] != "succeeded":
                print(f"FAIL: job {job['id']} ended {job['status']}: {job.get('error')}")
                return 1
            sampler.stage = "downloads"
            jid = job["id"]
            result = c.json("GET", f"/v1/jobs/{jid}/result")
            status, _, glb, _ = c.request("GET", f"/v1/jobs/{jid}/skinned.glb")
            assert status == 200, f"skinned.glb: HTTP {status}"
            for i in range(job["frame_count"]):
                status, _, _, _ = c.request("GET", f"/v1/jobs/{jid}/frames/{i}")
                if status == 404:
                    break
                assert status == 200, f"frames/{i}: HTTP {status}"
            time.sleep(0.5)
            hwm_kib = status_kib(server.pid, "VmHWM")
            end_kib = status_kib(server.pid, "VmRSS")
        finally:
            sampler.stop_flag.set()
            sampler.join()
            server.stop()

    limit_kib = args.limit_mib * 1024
    top = max(sampler.samples, key=lambda s: s[1])
    print(f"job {jid}: {job['frame_count']} frames, {result.get('clusters', args.clusters)} "
          f"parts, solved in {solve_s:.1f} s; skinned.glb {len(glb)} B")
    print(f"idle RSS            {idle_kib / 1024:8.1f} MiB")
    for stage, kib in sampler.peak_by_stage():
        print(f"peak in {stage:12s}{kib / 1024:8.1f} MiB")
    print(f"largest sample      {top[1] / 1024:8.1f} MiB at {top[0]:.1f} s ({top[2]})")
    print(f"RSS at the end      {end_kib / 1024:8.1f} MiB")
    print(f"VmHWM (peak RSS)    {hwm_kib / 1024:8.1f} MiB   limit {args.limit_mib:.0f} MiB")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"vm_hwm_kib": hwm_kib, "idle_kib": idle_kib, "end_kib": end_kib,
                       "solve_seconds": solve_s, "peak_by_stage_kib": sampler.peak_by_stage(),
                       "samples": sampler.samples}, f)
    if hwm_kib > limit_kib:
        print(f"FAIL: peak RSS {hwm_kib / 1024:.1f} MiB is over {args.limit_mib:.0f} MiB")
        return 1
    print("OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
