#!/usr/bin/env python3
"""Latency of GET /v1/jobs/{id} while two jobs compute (issue 4, done-when 4).

Starts `rigidity serve` on a free port with a fresh database (2 workers, every core for the
solver), uploads a bending-cylinder mesh (glTF JSON) and a 22-frame sequence built here,
submits two long jobs, waits until both run, then times N sequential GETs of one job over
one keep-alive connection and prints p50/p90/p99/max. Python standard library only.

    cargo build --release && python3 scripts/latency.py [--binary target/release/rigidity] [-n 1000]

Exits 1 if p99 is 20 ms or more, or if the two jobs were not both running throughout.
"""

import argparse
import base64
import http.client
import json
import math
import os
import struct
import subprocess
import sys
import tempfile
import time


def cylinder(rings=36, sides=36, length=1.0, radius=0.1):
    verts = []
    for i in range(rings + 1):
        x = length * i / rings
        for j in range(sides):
            a = 2 * math.pi * j / sides
            verts.append((x, radius * math.cos(a), radius * math.sin(a)))
    tris = []
    for i in range(rings):
        for j in range(sides):
            a, b = i * sides + j, i * sides + (j + 1) % sides
            c, d = a + sides, b + sides
            tris += [(a, c, b), (b, c, d)]
    return verts, tris


def gltf_json(verts, tris):
    pos = b"".join(struct.pack("<3f", *v) for v in verts)
    idx = b"".join(struct.pack("<3I", *t) for t in tris)
    buf = pos + idx
    mins = [min(v[k] for v in verts) for k in range(3)]
    maxs = [max(v[k] for v in verts) for k in range(3)]
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "buffers": [{"byteLength": len(buf),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(buf).decode()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": len(pos), "target": 34962},
            {"buffer": 0, "byteOffset": len(pos), "byteLength": len(idx), "target": 34963},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(verts), "type": "VEC3",
             "min": mins, "max": maxs},
            {"bufferView": 1, "componentType": 5125, "count": 3 * len(tris), "type": "SCALAR"},
        ],
    }
    return json.dumps(doc).encode()


def bent(verts, angle):
    """The far half rotates about z at x = 0.5: two rigid parts."""
    c, s = math.cos(angle), math.sin(angle)
    out = []
    for x, y, z in verts:
        if x > 0.5:
            dx = x - 0.5
            out.append((0.5 + c * dx - s * y, s * dx + c * y, z))
        else:
            out.append((x, y, z))
    return out


def request(conn, method, path, body=None, ctype=None):
    headers = {"content-type": ctype} if ctype else {}
    conn.request(method, path, body=body, headers=headers)
    r = conn.getresponse()
    data = r.read()
    return r.status, data


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--binary", default="target/release/rigidity")
    ap.add_argument("-n", type=int, default=1000)
    args = ap.parse_args()

    tmp = tempfile.mkdtemp(prefix="rigidity-latency-")
    env = dict(os.environ, RIGIDITY_LOG="warn")
    server = subprocess.Popen(
        [args.binary, "serve", "--bind", "127.0.0.1:0", "--workers", "2",
         "--database", os.path.join(tmp, "latency.sqlite3")],
        stdout=subprocess.PIPE, env=env, text=True)
    try:
        line = server.stdout.readline().strip()
        assert line.startswith("listening on http://"), line
        host, port = line.rsplit("/", 1)[1].split(":")
        conn = http.client.HTTPConnection(host, int(port), timeout=30)

        verts, tris = cylinder()
        st, body = request(conn, "POST", "/v1/meshes?name=latency", gltf_json(verts, tris), "model/gltf+json")
        assert st == 201, body
        mesh_id = json.loads(body)["id"]
        frames = [{"time": i / 30, "points": bent(verts, 0.6 * i / 21)} for i in range(22)]
        st, body = request(conn, "POST", "/v1/sequences", json.dumps({"frames": frames}).encode(), "application/json")
        assert st == 201, body
        seq_id = json.loads(body)["id"]
        job_ids = []
        for seed in (1, 2):
            params = {"clusters": 6, "window": 3, "max_iterations": 400, "tolerance": 0.0, "seed": seed}
            st, body = request(conn, "POST", "/v1/jobs", json.dumps(
                {"mesh_id": mesh_id, "sequence_id": seq_id, "params": params}).encode(), "application/json")
            assert st == 202, body
            job_ids.append(json.loads(body)["id"])

        def statuses():
            return [json.loads(request(conn, "GET", f"/v1/jobs/{j}")[1])["status"] for j in job_ids]

        deadline = time.time() + 30
        while statuses() != ["running", "running"]:
            assert time.time() < deadline, statuses()
            time.sleep(0.05)

        path = f"/v1/jobs/{job_ids[0]}"
        times = []
        for _ in range(args.n):
            t0 = time.perf_counter()
            st, _ = request(conn, "GET", path)
            times.append((time.perf_counter() - t0) * 1e3)
            assert st == 200
        after = statuses()
        times.sort()

        def pct(p):
            return times[min(len(times) - 1, math.ceil(p / 100 * len(times)) - 1)]

        print(f"GET /v1/jobs/{{id}} x{args.n} while 2 jobs compute "
              f"(cores: {os.cpu_count()}, jobs after: {after})")
        print(f"  p50 {pct(50):.2f} ms  p90 {pct(90):.2f} ms  p99 {pct(99):.2f} ms  max {times[-1]:.2f} ms"
              f"  mean {sum(times) / len(times):.2f} ms")
        ok = pct(99) < 20.0 and after == ["running", "running"]
        for j in job_ids:
            request(conn, "POST", f"/v1/jobs/{j}/cancel", b"", "application/json")
        return 0 if ok else 1
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()


if __name__ == "__main__":
    sys.exit(main())
