#!/usr/bin/env python3
"""Sustained mixed load against a live server on loopback (issue 5, "Sustained load").

Starts `rigidity serve` on a fresh database (or uses --url), then N client threads send
mixed traffic for --duration seconds while the workers compute: mesh uploads (GLB) and
sequence uploads (JSON) of small bending cylinders (`rigidity synth cylinder --keep 0.2`,
several seeds), job submissions with small parameters (3 parts, window 1, 5 iterations),
status polls, job and mesh listings, and result downloads (result document, one frame,
skinned GLB) of finished jobs. Submissions pause while --max-outstanding jobs are
unfinished, so the queue stays bounded and the drain at the end is short.

At the end it waits for every submitted job to finish, prints throughput and p50/p99
latency per route, and checks:
  - zero 5xx answers and zero transport errors (every 4xx other than 429 is counted too);
  - every upload's `sha256` in the answer equals the hash of the bytes sent;
  - zero lost jobs: every submitted job reached `succeeded`;
  - every job ran exactly once: one `solver_runs` row and `attempts` = 1 in the database
    (read with sqlite3 after the server stopped; skipped with --url unless --database).

    cargo build --release
    python3 scripts/load.py [--duration 120] [--clients 8] [--binary target/release/rigidity]
                            [--api-key KEY] [--url http://127.0.0.1:8080 --database FILE]
                            [--json OUT.json]

Exits 1 when a check fails. With an API key (or $RIGIDITY_API_KEY) every request carries
`Authorization: Bearer KEY`, and a server started here gets RIGIDITY_API_KEYS=hardening:KEY.
"""

import argparse
import collections
import http.client
import json
import os
import random
import sqlite3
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
    percentile,
    sha256,
    synth,
    wait_ready,
)

JOB_PARAMS = {"clusters": 3, "window": 1, "max_iterations": 5}


class Stats:
    """Latencies and statuses per route, shared by the client threads."""

    def __init__(self):
        self.lock = threading.Lock()
        self.latency = collections.defaultdict(list)
        self.statuses = collections.defaultdict(collections.Counter)
        self.errors = collections.Counter()
        self.problems = []

    def record(self, route, status, seconds):
        with self.lock:
            self.latency[route].append(seconds)
            self.statuses[route][status] += 1

    def error(self, route, what):
        with self.lock:
            self.errors[route] += 1
            if len(self.problems) < 50:
                self.problems.append(f"{route}: {what}")

    def problem(self, what):
        with self.lock:
            if len(self.problems) < 50:
                self.problems.append(what)


class Shared:
    """What the clients know: uploaded ids, submitted jobs, finished jobs."""

    def __init__(self):
        self.lock = threading.Lock()
        self.meshes = []
        self.sequences = []
        self.jobs = {}  # id -> last seen status
        self.succeeded = []
        self.uploads = {}  # kind:id -> sha256 sent

    def unfinished(self):
        with self.lock:
            return sum(1 for s in self.jobs.values() if s not in TERMINAL)


def call(client, stats, route, method, path, body=None, content_type=None):
    """One request, recorded under `route`; None on a transport error."""
    try:
        status, headers, data, seconds = client.request(method, path, body, content_type)
    except (OSError, http.client.HTTPException) as e:
        stats.error(route, f"{type(e).__name__}: {e}")
        return None
    stats.record(route, status, seconds)
    if status >= 500:
        stats.problem(f"{route}: HTTP {status}: {data[:300]!r}")
    elif status >= 400 and status != 429:
        stats.problem(f"{route}: unexpected HTTP {status}: {data[:300]!r}")
    return status, headers, data


def upload(client, stats, shared, kind, body, content_type):
    route = f"POST /v1/{kind}"
    r = call(client, stats, route, "POST", f"/v1/{kind}", body, content_type)
    if r is None or r[0] != 201:
        return
    doc = json.loads(r[2])
    sent = sha256(body)
    got = doc.get("sha256") or next((u.get("sha256") for u in doc.get("uploads", [])), None)
    if got != sent:
        stats.problem(f"{route}: sha256 {got} in the answer, {sent} sent")
    with shared.lock:
        (shared.meshes if kind == "meshes" else shared.sequences).append(doc["id"])
        shared.uploads[f"{kind}:{doc['id']}"] = sent


def submit(client, stats, shared, rng, max_outstanding):
    if shared.unfinished() >= max_outstanding:
        return poll(client, stats, shared, rng)
    with shared.lock:
        if not shared.meshes or not shared.sequences:
            return
        mesh, seq = rng.choice(shared.meshes), rng.choice(shared.sequences)
    body = {"mesh_id": mesh, "sequence_id": seq, "params": JOB_PARAMS}
    r = call(client, stats, "POST /v1/jobs", "POST", "/v1/jobs", body)
    if r is not None and r[0] == 202:
        doc = json.loads(r[2])
        with shared.lock:
            shared.jobs[doc["id"]] = doc["status"]


def poll(client, stats, shared, rng):
    with shared.lock:
        pending = [j for j, s in shared.jobs.items() if s not in TERMINAL]
        known = pending or list(shared.jobs)
        if not known:
            return
        job = rng.choice(known)
    r = call(client, stats, "GET /v1/jobs/{id}", "GET", f"/v1/jobs/{job}")
    if r is not None and r[0] == 200:
        doc = json.loads(r[2])
        with shared.lock:
            shared.jobs[job] = doc["status"]
            if doc["status"] == "succeeded" and job not in shared.succeeded:
                shared.succeeded.append(job)


def download(client, stats, shared, rng):
    with shared.lock:
        if not shared.succeeded:
            job = None
        else:
            job = rng.choice(shared.succeeded)
    if job is None:
        return poll(client, stats, shared, rng)
    what = rng.random()
    if what < 0.4:
        call(client, stats, "GET /v1/jobs/{id}/result", "GET", f"/v1/jobs/{job}/result")
    elif what < 0.8:
        i = rng.randrange(22)
        call(client, stats, "GET /v1/jobs/{id}/frames/{i}", "GET", f"/v1/jobs/{job}/frames/{i}")
    else:
        call(client, stats, "GET /v1/jobs/{id}/skinned.glb", "GET", f"/v1/jobs/{job}/skinned.glb")


def listing(client, stats, rng):
    if rng.random() < 0.5:
        call(client, stats, "GET /v1/jobs", "GET", "/v1/jobs?page_size=20")
    else:
        call(client, stats, "GET /v1/meshes", "GET", "/v1/meshes?page_size=20")


def client_loop(base, key, stats, shared, inputs, deadline, seed, max_outstanding):
    rng = random.Random(seed)
    c = Client(base, key, timeout=120)
    ops = ["mesh"] * 1 + ["sequence"] * 1 + ["submit"] * 6 + ["poll"] * 16 + \
          ["download"] * 8 + ["list"] * 2
    while time.monotonic() < deadline:
        op = rng.choice(ops)
        mesh, sequence = rng.choice(inputs)
        if op == "mesh":
            upload(c, stats, shared, "meshes", mesh, "model/gltf-binary")
        elif op == "sequence":
            upload(c, stats, shared, "sequences", sequence, "application/json")
        elif op == "submit":
            submit(c, stats, shared, rng, max_outstanding)
        elif op == "poll":
            poll(c, stats, shared, rng)
        elif op == "download":
            download(c, stats, shared, rng)
        else:
            listing(c, stats, rng)
    c.close()


def drain(base, key, shared, stats, timeout):
    """Polls every unfinished job until all are terminal or timeout passes."""
    c = Client(base, key, timeout=60)
    deadline = time.monotonic() + timeout
    while True:
        with shared.lock:
            pending = [j for j, s in shared.jobs.items() if s not in TERMINAL]
        if not pending:
            return True
        if time.monotonic() > deadline:
            return False
        for job in pending:
            r = call(c, stats, "GET /v1/jobs/{id}", "GET", f"/v1/jobs/{job}")
            if r is not None and r[0] == 200:
                with shared.lock:
                    shared.jobs[job] = json.loads(r[2])["status"]
        time.sleep(0.2)


def check_database(path, jobs):
    """Problems with the job runs: each job one solver run, attempts 1, succeeded."""
    problems = []
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        runs = dict(db.execute("SELECT job_id, COUNT(*) FROM solver_runs GROUP BY job_id"))
        rows = {r[0]: r[1:] for r in db.execute("SELECT id, status, attempts FROM jobs")}
    finally:
        db.close()
    for job in jobs:
        if job not in rows:
            problems.append(f"job {job}: not in the jobs table")
            continue
        status, attempts = rows[job]
        if status != "succeeded":
            problems.append(f"job {job}: status {status} in the database")
        if attempts != 1:
            problems.append(f"job {job}: attempts = {attempts}")
        if runs.get(job, 0) != 1:
            problems.append(f"job {job}: {runs.get(job, 0)} solver_runs rows")
    return problems, sum(runs.get(j, 0) for j in jobs)


def report(stats, elapsed):
    rows = []
    print(f"{'route':34s} {'count':>7s} {'req/s':>8s} {'p50 ms':>8s} {'p99 ms':>8s} "
          f"{'max ms':>8s}  statuses")
    total = 0
    for route in sorted(stats.latency):
        lat = sorted(stats.latency[route])
        total += len(lat)
        row = {
            "route": route, "count": len(lat), "rps": len(lat) / elapsed,
            "p50_ms": percentile(lat, 50) * 1e3, "p99_ms": percentile(lat, 99) * 1e3,
            "max_ms": lat[-1] * 1e3,
            "statuses": dict(sorted(stats.statuses[route].items())),
        }
        rows.append(row)
        st = " ".join(f"{k}:{v}" for k, v in row["statuses"].items())
        print(f"{route:34s} {row['count']:7d} {row['rps']:8.1f} {row['p50_ms']:8.2f} "
              f"{row['p99_ms']:8.2f} {row['max_ms']:8.1f}  {st}")
    print(f"{'all':34s} {total:7d} {total / elapsed:8.1f}")
    return rows, total


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--binary", default=default_binary())
    ap.add_argument("--duration", type=float, default=120.0, help="seconds of traffic")
    ap.add_argument("--clients", type=int, default=8, help="concurrent client threads")
    ap.add_argument("--max-outstanding", type=int, default=6,
                    help="submissions pause while this many jobs are unfinished")
    ap.add_argument("--variants", type=int, default=4, help="cylinder variants (seeds)")
    ap.add_argument("--drain-timeout", type=float, default=300.0)
    ap.add_argument("--api-key", default=None, help="Bearer key (default: $RIGIDITY_API_KEY)")
    ap.add_argument("--url", default=None, help="use this running server instead of starting one")
    ap.add_argument("--database", default=None, help="its database file (with --url)")
    ap.add_argument("--server-arg", action="append", default=[], help="extra `serve` argument")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", default=None, help="write the figures here")
    args = ap.parse_args()
    key = api_key_from(args.api_key)

    tmp = tempfile.TemporaryDirectory(prefix="rigidity-load-")
    inputs = [synth(args.binary, "cylinder", os.path.join(tmp.name, f"c{i}"),
                    "--keep", "0.2", "--seed", str(i + 1)) for i in range(args.variants)]
    print(f"inputs: {args.variants} cylinders, mesh.glb {len(inputs[0][0])} B, "
          f"sequence.json {len(inputs[0][1])} B (22 frames)")
    server = None
    if args.url:
        base, db_path = args.url.rstrip("/"), args.database
    else:
        db_path = os.path.join(tmp.name, "load.sqlite3")
        server = Server(args.binary, db_path, os.path.join(tmp.name, "server.log"), key,
                        args.server_arg)
        base = server.start()
    stats, shared = Stats(), Shared()
    ok = True
    try:
        wait_ready(base, key)
        # Seed the pools so every operation has something to work on from the start.
        c = Client(base, key)
        upload(c, stats, shared, "meshes", inputs[0][0], "model/gltf-binary")
        upload(c, stats, shared, "sequences", inputs[0][1], "application/json")
        c.close()
        t0 = time.monotonic()
        deadline = t0 + args.duration
        threads = [threading.Thread(target=client_loop,
                                    args=(base, key, stats, shared, inputs, deadline,
                                          args.seed * 1000 + i, args.max_outstanding))
                   for i in range(args.clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        elapsed = time.monotonic() - t0
        t_drain = time.monotonic()
        drained = drain(base, key, shared, stats, args.drain_timeout)
        drain_s = time.monotonic() - t_drain
        if server is not None and server.proc.poll() is not None:
            stats.problem(f"the server died (status {server.proc.returncode})")
    finally:
        if server is not None:
            server.stop()

    print(f"{args.clients} clients for {elapsed:.1f} s; drain {drain_s:.1f} s")
    rows, total = report(stats, elapsed)
    jobs = list(shared.jobs)
    counts = collections.Counter(shared.jobs.values())
    print(f"jobs submitted {len(jobs)}: {dict(counts)}; uploads {len(shared.uploads)}")
    five = sum(n for r in rows for s, n in r["statuses"].items() if s >= 500)
    other4 = sum(n for r in rows for s, n in r["statuses"].items() if 400 <= s < 500 and s != 429)
    lost = [j for j, s in shared.jobs.items() if s != "succeeded"]
    transport = sum(stats.errors.values())
    print(f"5xx: {five}; unexpected 4xx: {other4}; transport errors: {transport}; "
          f"jobs not succeeded: {len(lost)}{' (drain timed out)' if not drained else ''}")
    db_problems, runs = [], None
    if db_path:
        db_problems, runs = check_database(db_path, jobs)
        print(f"database: {runs} solver runs for {len(jobs)} jobs; "
              f"{len(db_problems)} problems")
    else:
        print("database: not checked (give --database with --url)")
    for p in stats.problems + db_problems[:50]:
        print("  problem:", p)
    ok = five == 0 and other4 == 0 and transport == 0 and not lost and not db_problems \
        and not stats.problems and len(jobs) > 0
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"duration_s": elapsed, "clients": args.clients, "routes": rows,
                       "total_requests": total, "rps": total / elapsed, "jobs": len(jobs),
                       "solver_runs": runs, "five_xx": five, "unexpected_4xx": other4,
                       "transport_errors": transport, "lost_jobs": len(lost),
                       "problems": stats.problems + db_problems, "ok": ok}, f, indent=1)
    tmp.cleanup()
    print("OK" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
