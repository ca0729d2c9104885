#!/usr/bin/env python3
"""Fault drill: SIGKILL the server while jobs run, again and again (issue 5, "faults").

Starts `rigidity serve` on a database, and a traffic thread uploads small bending
cylinders (GLB meshes, JSON sequences; the SHA-256 of every body sent is kept), submits
jobs continuously (each with an Idempotency-Key, resubmitted with the same key and body
after a kill when its answer was lost), polls them and downloads finished results. The
main thread waits until a job is running, waits a random moment more, and SIGKILLs the
server; then restarts it on the same database. --kills times (default 10). At the end it
restarts once more, stops submitting, waits for every job to finish, and checks:

  - every submitted job succeeded (API), with exactly one successful solver run in the
    database; interrupted runs are allowed (and expected) and must be visible: `attempts`
    equals the job's `solver_runs` rows, and no run starts after the successful one;
  - every acknowledged upload is intact: the `sha256` the API reports (GET /v1/meshes/{id},
    GET /v1/sequences/{id} uploads[]) equals the hash of the bytes sent, the stored bytes
    (uploads.bytes, read back from the database file) hash to it, and the per-frame point
    counts match what was sent; every row of `uploads` hashes to its `sha256` column;
  - every result downloaded before a kill (result document, skinned GLB) downloads again
    byte-identical after all the kills;
  - PRAGMA integrity_check is `ok`.

    cargo build --release
    python3 scripts/fault_drill.py [--kills 10] [--binary target/release/rigidity]
                                   [--database FILE] [--api-key KEY] [--seed 1]

Exits 1 when a check fails. The server runs with --max-attempts 1000: a job may be hit by
several kills, and this drill checks recovery, not the attempt cap. With an API key (or
$RIGIDITY_API_KEY) every request carries `Authorization: Bearer KEY`, and the server gets
RIGIDITY_API_KEYS=hardening:KEY.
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
import uuid

sys.dont_write_bytecode = True  # no __pycache__ in the working tree
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from service_client import (  # noqa: E402
    TERMINAL,
    Client,
    Server,
    api_key_from,
    default_binary,
    sha256,
    synth,
    wait_ready,
)

JOB_PARAMS = {"clusters": 3, "window": 2, "max_iterations": 20}
TRANSPORT = (OSError, http.client.HTTPException)


class Drill:
    def __init__(self, args, key, inputs):
        self.args, self.key, self.inputs = args, key, inputs
        self.rng = random.Random(args.seed)
        self.lock = threading.Lock()
        self.up = threading.Event()
        self.stop = threading.Event()
        self.base = None
        self.meshes = {}  # id -> sha256 sent
        self.sequences = {}  # id -> (sha256 sent, [point counts])
        self.jobs = {}  # id -> last status seen
        self.pending = []  # (idempotency key, body) whose answer was lost
        self.downloads = {}  # (job, what) -> sha256 of the first download
        self.lost_uploads = 0
        self.lost_submissions = 0
        self.problems = []

    def problem(self, what):
        with self.lock:
            self.problems.append(what)

    def unfinished(self):
        with self.lock:
            return sum(1 for s in self.jobs.values() if s not in TERMINAL)

    # --- traffic -------------------------------------------------------------------

    def traffic(self):
        rng = random.Random(self.args.seed + 1)
        client = None
        while not self.stop.is_set():
            if not self.up.wait(0.1):
                continue
            if client is None or client.base != self.base:
                client = Client(self.base, self.key, timeout=60)
            try:
                self.step(client, rng)
            except TRANSPORT:
                client.close()
                time.sleep(0.05)
            time.sleep(0.02)

    def step(self, c, rng):
        with self.lock:
            retry = self.pending[0] if self.pending else None
        if retry is not None:
            return self.submit(c, *retry)
        op = rng.random()
        mesh, sequence, counts = rng.choice(self.inputs)
        if op < 0.08 or not self.meshes:
            self.upload(c, "meshes", mesh, "model/gltf-binary", None)
        elif op < 0.16 or not self.sequences:
            self.upload(c, "sequences", sequence, "application/json", counts)
        elif op < 0.5 and self.unfinished() < self.args.max_outstanding:
            with self.lock:
                body = {"mesh_id": rng.choice(list(self.meshes)),
                        "sequence_id": rng.choice(list(self.sequences)),
                        "params": JOB_PARAMS}
            self.submit(c, str(uuid.uuid4()), body)
        elif op < 0.85:
            self.poll(c, rng)
        else:
            self.download(c, rng)

    def upload(self, c, kind, body, content_type, counts):
        try:
            status, _, data, _ = c.request("POST", f"/v1/{kind}", body, content_type)
        except TRANSPORT:
            with self.lock:
                self.lost_uploads += 1  # unknown whether stored: not counted as sent
            raise
        if status != 201:
            return self.problem(f"POST /v1/{kind}: HTTP {status}: {data[:200]!r}")
        doc = json.loads(data)
        with self.lock:
            if kind == "meshes":
                self.meshes[doc["id"]] = sha256(body)
            else:
                self.sequences[doc["id"]] = (sha256(body), counts)

    def submit(self, c, idem, body):
        with self.lock:
            if (idem, body) not in self.pending:
                self.pending.append((idem, body))
        try:
            status, _, data, _ = c.request("POST", "/v1/jobs", body,
                                           headers={"Idempotency-Key": idem})
        except TRANSPORT:
            with self.lock:
                self.lost_submissions += 1
            raise
        if status in (200, 201, 202):
            doc = json.loads(data)
            with self.lock:
                self.pending.remove((idem, body))
                self.jobs.setdefault(doc["id"], doc["status"])
        elif status in (429, 503):
            time.sleep(0.2)  # stays pending; tried again
        else:
            with self.lock:
                self.pending.remove((idem, body))
            self.problem(f"POST /v1/jobs: HTTP {status}: {data[:200]!r}")

    def poll(self, c, rng):
        with self.lock:
            live = [j for j, s in self.jobs.items() if s not in TERMINAL]
        if not live:
            return
        job = rng.choice(live)
        status, _, data, _ = c.request("GET", f"/v1/jobs/{job}")
        if status == 200:
            with self.lock:
                self.jobs[job] = json.loads(data)["status"]
        else:
            self.problem(f"GET /v1/jobs/{job}: HTTP {status}")

    def download(self, c, rng):
        with self.lock:
            done = [j for j, s in self.jobs.items() if s == "succeeded"]
        if not done:
            return
        job = rng.choice(done)
        what = rng.choice(["result", "skinned.glb"])
        status, _, data, _ = c.request("GET", f"/v1/jobs/{job}/{what}")
        if status != 200:
            return self.problem(f"GET /v1/jobs/{job}/{what}: HTTP {status}")
        with self.lock:
            first = self.downloads.setdefault((job, what), sha256(data))
        if first != sha256(data):
            self.problem(f"{job}/{what}: downloaded bytes changed")

    # --- kills -----------------------------------------------------------------------

    def running_job(self, c):
        status, _, data, _ = c.request("GET", "/v1/jobs?status=running&page_size=5")
        if status != 200:
            return None
        items = json.loads(data)
        items = items.get("items", items.get("jobs", [])) if isinstance(items, dict) else items
        return next((j for j in items if j.get("status") == "running"), None)

    def round(self, server, n):
        self.base = server.start()
        wait_ready(self.base, self.key)
        self.up.set()
        c = Client(self.base, self.key, timeout=30)
        deadline = time.monotonic() + 60
        job = None
        while job is None and time.monotonic() < deadline:
            job = self.running_job(c)
            if job is None:
                time.sleep(0.05)
        if job is None:
            self.problem(f"kill {n}: no job ran within 60 s")
        time.sleep(self.rng.uniform(0.05, self.args.max_delay))
        at_kill = self.running_job(c)
        c.close()
        self.up.clear()
        server.kill()
        still = at_kill is not None
        where = (f"job {at_kill['id'][:8]} at frame {at_kill['progress']['frames_done']}/"
                 f"{at_kill['progress']['frames_total']}") if still else "no job"
        print(f"kill {n:2d}: SIGKILL with a job running: {still} ({where}); "
              f"{len(self.jobs)} jobs, {self.unfinished()} unfinished, "
              f"{len(self.pending)} submissions to retry")
        return still


def db_checks(path, drill):
    problems, notes = [], collections.Counter()
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        integrity = db.execute("PRAGMA integrity_check").fetchone()[0]
        if integrity != "ok":
            problems.append(f"integrity_check: {integrity}")
        jobs = {r[0]: r[1:] for r in db.execute("SELECT id, status, attempts FROM jobs")}
        runs = collections.defaultdict(list)
        for job, attempt, outcome in db.execute(
                "SELECT job_id, attempt, outcome FROM solver_runs ORDER BY id"):
            runs[job].append((attempt, outcome))
        results = {r[0] for r in db.execute("SELECT job_id FROM results")}
        for uid, digest, size, data in db.execute(
                "SELECT id, sha256, size_bytes, bytes FROM uploads"):
            if sha256(data) != digest or len(data) != size:
                problems.append(f"upload {uid}: stored bytes do not match its sha256/size")
        stored = {}
        for kind, table in (("mesh", "meshes"), ("sequence", "sequences")):
            for rid, data in db.execute(
                    f"SELECT t.id, u.bytes FROM {table} t JOIN uploads u ON u.id = t.upload_id"):
                stored[(kind, rid)] = sha256(data)
    finally:
        db.close()
    for job in drill.jobs:
        if job not in jobs:
            problems.append(f"job {job}: missing from the database")
            continue
        status, attempts = jobs[job]
        rs = runs.get(job, [])
        wins = [a for a, o in rs if o == "succeeded"]
        if status == "succeeded" and not wins and rs and rs[-1][1] is None \
                and rs[-1][0] == attempts:
            # Killed between the result's commit and the run row's bookkeeping.
            wins = [rs[-1][0]]
            notes["success with its run row unfinished (kill after the commit)"] += 1
        if status != "succeeded":
            problems.append(f"job {job}: {status} in the database")
        if len(wins) != 1:
            problems.append(f"job {job}: {len(wins)} successful runs ({rs})")
        elif any(a > wins[0] for a, _ in rs):
            problems.append(f"job {job}: a run started after its success ({rs})")
        if attempts != len(rs):
            problems.append(f"job {job}: attempts = {attempts} but {len(rs)} solver runs")
        if status == "succeeded" and job not in results:
            problems.append(f"job {job}: succeeded without a result row")
        notes["interrupted runs"] += len(rs) - len(wins)
        notes["jobs run more than once"] += len(rs) > 1
    for rid, digest in drill.meshes.items():
        if stored.get(("mesh", rid)) != digest:
            problems.append(f"mesh {rid}: stored bytes differ from those sent")
    for rid, (digest, _) in drill.sequences.items():
        if stored.get(("sequence", rid)) != digest:
            problems.append(f"sequence {rid}: stored bytes differ from those sent")
    return problems, notes


def api_checks(c, drill):
    problems = []
    for rid, digest in drill.meshes.items():
        doc = c.json("GET", f"/v1/meshes/{rid}")
        if doc.get("sha256") != digest:
            problems.append(f"mesh {rid}: API sha256 {doc.get('sha256')} != sent {digest}")
    for rid, (digest, counts) in drill.sequences.items():
        doc = c.json("GET", f"/v1/sequences/{rid}")
        shas = [u.get("sha256") for u in doc.get("uploads", [])]
        if shas != [digest]:
            problems.append(f"sequence {rid}: API upload hashes {shas} != sent [{digest}]")
        if doc.get("point_counts") != counts:
            problems.append(f"sequence {rid}: point counts differ from those sent")
    for (job, what), digest in drill.downloads.items():
        status, _, data, _ = c.request("GET", f"/v1/jobs/{job}/{what}")
        if status != 200 or sha256(data) != digest:
            problems.append(f"{job}/{what}: re-download differs (HTTP {status})")
    return problems


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--binary", default=default_binary())
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--database", default=None, help="database file (default: a temporary one)")
    ap.add_argument("--max-delay", type=float, default=2.0,
                    help="the kill comes 0.05 to this many seconds after a job is seen running")
    ap.add_argument("--max-outstanding", type=int, default=6)
    ap.add_argument("--final-timeout", type=float, default=600.0)
    ap.add_argument("--api-key", default=None, help="Bearer key (default: $RIGIDITY_API_KEY)")
    ap.add_argument("--server-arg", action="append", default=[], help="extra `serve` argument")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    key = api_key_from(args.api_key)

    tmp = tempfile.TemporaryDirectory(prefix="rigidity-drill-")
    inputs = []
    for i in range(3):
        mesh, seq = synth(args.binary, "cylinder", os.path.join(tmp.name, f"c{i}"),
                          "--keep", "0.2", "--seed", str(i + 1))
        counts = [len(f["points"]) for f in json.loads(seq)["frames"]]
        inputs.append((mesh, seq, counts))
    db_path = args.database or os.path.join(tmp.name, "drill.sqlite3")
    server = Server(args.binary, db_path, os.path.join(tmp.name, "server.log"), key,
                    ["--max-attempts", "1000"] + args.server_arg)
    drill = Drill(args, key, inputs)
    traffic = threading.Thread(target=drill.traffic, daemon=True)
    traffic.start()
    kills_mid_job = 0
    t0 = time.monotonic()
    try:
        for n in range(1, args.kills + 1):
            kills_mid_job += drill.round(server, n)
        # Final run: drain the submissions to retry, then let every job finish.
        drill.base = server.start()
        wait_ready(drill.base, key)
        drill.up.set()
        deadline = time.monotonic() + 30
        while drill.pending and time.monotonic() < deadline:
            time.sleep(0.1)
        drill.stop.set()
        traffic.join()
        c = Client(drill.base, key, timeout=60)
        deadline = time.monotonic() + args.final_timeout
        while time.monotonic() < deadline:
            for job in [j for j, s in drill.jobs.items() if s not in TERMINAL]:
                drill.jobs[job] = c.json("GET", f"/v1/jobs/{job}")["status"]
            if all(s in TERMINAL for s in drill.jobs.values()):
                break
            time.sleep(0.3)
        api_problems = api_checks(c, drill)
        c.close()
    finally:
        drill.stop.set()
        server.stop()
    elapsed = time.monotonic() - t0

    statuses = collections.Counter(drill.jobs.values())
    db_problems, notes = db_checks(db_path, drill)
    problems = drill.problems + api_problems + db_problems
    if drill.pending:
        problems.append(f"{len(drill.pending)} submissions never answered")
    if kills_mid_job == 0:
        problems.append("no kill landed while a job was running")
    print(f"{args.kills} SIGKILLs ({kills_mid_job} with a job running), "
          f"{server.starts} starts, {elapsed:.0f} s")
    print(f"jobs submitted {len(drill.jobs)}: {dict(statuses)}; "
          f"submissions whose answer was lost (retried with their Idempotency-Key): "
          f"{drill.lost_submissions}")
    print(f"uploads acknowledged: {len(drill.meshes)} meshes, {len(drill.sequences)} "
          f"sequences; uploads cut by a kill: {drill.lost_uploads}; "
          f"downloads re-checked: {len(drill.downloads)}")
    for k, v in sorted(notes.items()):
        print(f"{k}: {v}")
    for p in problems[:60]:
        print("  problem:", p)
    ok = not problems and statuses.get("succeeded", 0) == len(drill.jobs) > 0
    tmp.cleanup()
    print("OK" if ok else f"FAIL ({len(problems)} problems)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
