"""Shared helpers of the hardening scripts (load.py, fault_drill.py, peak_rss.py).

Python 3.11, standard library only: start `rigidity serve` as a child process, talk HTTP/1.1
to it over keep-alive connections (with `Authorization: Bearer` when an API key is given),
make synthetic inputs with `rigidity synth`, and read the server's SQLite database.
"""

import hashlib
import http.client
import json
import math
import os
import re
import signal
import subprocess
import threading
import time
import urllib.parse

LISTENING = re.compile(r"listening on (http://\S+)")


def default_binary():
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.join(os.path.dirname(here), "target", "release", "rigidity")


def api_key_from(args_key):
    """The API key: `--api-key`, else $RIGIDITY_API_KEY, else None (an open server)."""
    return args_key or os.environ.get("RIGIDITY_API_KEY") or None


class Server:
    """A `rigidity serve` child process on 127.0.0.1:<free port>.

    With an API key, the server is started with RIGIDITY_API_KEYS=<name>:<key> so that
    the key is valid (unless keep_env_keys, where the caller's environment decides)."""

    def __init__(self, binary, database, log_path, api_key=None, extra_args=(), env=None):
        self.binary = binary
        self.database = database
        self.log_path = log_path
        self.api_key = api_key
        self.extra_args = list(extra_args)
        self.env = dict(os.environ if env is None else env)
        if api_key and "RIGIDITY_API_KEYS" not in self.env:
            self.env["RIGIDITY_API_KEYS"] = f"hardening:{api_key}"
        self.proc = None
        self.base = None
        self.starts = 0

    def start(self, timeout=30.0):
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            [self.binary, "serve", "--bind", "127.0.0.1:0", "--database", self.database]
            + self.extra_args,
            stdout=subprocess.PIPE,
            stderr=log,
            env=self.env,
        )
        log.close()
        self.starts += 1
        found = {}

        def read_stdout():
            for raw in self.proc.stdout:
                line = raw.decode(errors="replace")
                m = LISTENING.search(line)
                if m and "base" not in found:
                    found["base"] = m.group(1).rstrip("/")
            # Drain until the process exits so it never blocks on a full pipe.

        reader = threading.Thread(target=read_stdout, daemon=True)
        reader.start()
        deadline = time.monotonic() + timeout
        while "base" not in found:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"server exited with status {self.proc.returncode} before listening; "
                    f"see {self.log_path}"
                )
            if time.monotonic() > deadline:
                self.kill()
                raise RuntimeError(f"server did not print its address in {timeout} s")
            time.sleep(0.02)
        self.base = found["base"]
        return self.base

    @property
    def pid(self):
        return self.proc.pid if self.proc else None

    def kill(self):
        """SIGKILL: no shutdown, no flush."""
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()

    def stop(self, timeout=30.0):
        """SIGTERM (graceful shutdown), SIGKILL if it takes longer than timeout."""
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill()


class Client:
    """One keep-alive HTTP/1.1 connection (reconnects after an error). Not thread-safe:
    one per thread."""

    def __init__(self, base, api_key=None, timeout=60.0):
        self.set_base(base)
        self.api_key = api_key
        self.timeout = timeout
        self.conn = None

    def set_base(self, base):
        self.base = base
        u = urllib.parse.urlsplit(base)
        self.host, self.port = u.hostname, u.port
        self.conn = None

    def _connection(self):
        if self.conn is None:
            self.conn = http.client.HTTPConnection(self.host, self.port, timeout=self.timeout)
        return self.conn

    def request(self, method, path, body=None, content_type=None, headers=None):
        """Returns (status, headers dict (lower-case names), body bytes, seconds).
        Raises OSError / http.client.HTTPException when the connection fails."""
        h = {} if headers is None else dict(headers)
        if self.api_key:
            h["Authorization"] = f"Bearer {self.api_key}"
        if content_type:
            h["Content-Type"] = content_type
        if body is not None and not isinstance(body, (bytes, bytearray)):
            body = json.dumps(body).encode()
            h.setdefault("Content-Type", "application/json")
        t = time.perf_counter()
        try:
            conn = self._connection()
            conn.request(method, path, body=body, headers=h)
            r = conn.getresponse()
            data = r.read()
        except (OSError, http.client.HTTPException):
            self.close()
            raise
        elapsed = time.perf_counter() - t
        hdrs = {k.lower(): v for k, v in r.getheaders()}
        if hdrs.get("connection", "").lower() == "close":
            self.close()
        return r.status, hdrs, data, elapsed

    def json(self, method, path, body=None, content_type=None, expect=(200,)):
        status, _, data, _ = self.request(method, path, body, content_type)
        if status not in expect:
            raise RuntimeError(f"{method} {path}: HTTP {status}: {data[:500]!r}")
        return json.loads(data) if data else None

    def close(self):
        if self.conn is not None:
            self.conn.close()
            self.conn = None


def wait_ready(base, api_key=None, timeout=30.0):
    c = Client(base, api_key, timeout=5.0)
    deadline = time.monotonic() + timeout
    while True:
        try:
            status, _, _, _ = c.request("GET", "/readyz")
            if status == 200:
                return
        except (OSError, http.client.HTTPException):
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"{base}/readyz not 200 after {timeout} s")
        time.sleep(0.05)


def synth(binary, dataset, out_dir, *args):
    """`rigidity synth DATASET --out DIR ARGS...`: returns (mesh.glb bytes, sequence.json bytes)."""
    subprocess.run(
        [binary, "synth", dataset, "--out", out_dir, *args],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    with open(os.path.join(out_dir, "mesh.glb"), "rb") as f:
        mesh = f.read()
    with open(os.path.join(out_dir, "sequence.json"), "rb") as f:
        sequence = f.read()
    return mesh, sequence


def sha256(data):
    return hashlib.sha256(data).hexdigest()


def percentile(sorted_values, p):
    """Nearest-rank percentile of an ascending list (p in [0, 100])."""
    if not sorted_values:
        return float("nan")
    k = max(0, min(len(sorted_values) - 1, math.ceil(p / 100 * len(sorted_values)) - 1))
    return sorted_values[k]


TERMINAL = ("succeeded", "failed", "cancelled")
