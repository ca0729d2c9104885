//! The queue's throughput and claim latency on both engines (issue 29), with the real
//! binary: `cargo bench --bench queue`.
//!
//! - **Throughput**: 60 small jobs (the cylinder's first frame, 1 EM iteration, so that the
//!   solver is not all that limits) submitted at once; jobs per second from the first
//!   submission to the last finish. PostgreSQL: one API process and 1, 2, 3 worker
//!   processes of 1 solver thread. SQLite (one process per file): one process with 1, 2, 3
//!   worker tasks and as many solver threads.
//! - **Claim latency**: with every worker idle, 40 jobs one after the other; the time from a
//!   job's `created_at` to its `started_at` (p50, p99). On PostgreSQL the job is queued by
//!   the API process and claimed by a worker process, woken by `NOTIFY`.
//!
//! PostgreSQL runs on a server of its own (`scripts/postgres.sh`, Debian's `postgresql`);
//! without one installed, only SQLite is measured.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use reqwest::Client;
use rigidity::synth::{SynthOptions, cylinder};
use serde_json::{Value, json};

const THROUGHPUT_JOBS: usize = 60;
const LATENCY_JOBS: usize = 40;

struct Proc(Child, String);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `rigidity serve` with `workers` worker tasks sharing `workers` solver threads.
fn spawn(database: &str, role: &str, workers: usize) -> Proc {
    let workers = workers.to_string();
    let mut child = Command::new(env!("CARGO_BIN_EXE_rigidity"))
        .args(["serve", "--bind", "127.0.0.1:0", "--role", role])
        .args(["--workers", &workers, "--threads", &workers])
        .args(["--database", database])
        .args(["--max-queued-jobs-per-key", "1000"])
        .env("RIGIDITY_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn rigidity serve");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let base = line
        .trim()
        .strip_prefix("listening on ")
        .unwrap()
        .to_string();
    Proc(child, base)
}

/// Seconds since the epoch of an RFC 3339 UTC stamp with milliseconds, as the service
/// writes them (`2025-01-31T12:34:56.789Z`).
fn seconds(stamp: &str) -> f64 {
    let n = |r: std::ops::Range<usize>| stamp[r].parse::<i64>().unwrap();
    let (y, m, d) = (n(0..4), n(5..7), n(8..10));
    // Days from civil (H. Hinnant).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + d - 1;
    let days = era * 146_097 + yoe * 365 + yoe / 4 - yoe / 100 + doy - 719_468;
    let secs: f64 = stamp[17..23].parse().unwrap();
    (days * 86_400 + n(11..13) * 3600 + n(14..16) * 60) as f64 + secs
}

struct Fixture {
    mesh: String,
    sequence: String,
}

/// POSTs `body` as `content_type`; the answer's JSON.
async fn post(client: &Client, url: String, content_type: &str, body: Vec<u8>) -> Value {
    let r = client
        .post(url)
        .header("content-type", content_type)
        .body(body);
    r.send().await.unwrap().json().await.unwrap()
}

/// GETs the answer's JSON.
async fn get(client: &Client, url: String) -> Value {
    client.get(url).send().await.unwrap().json().await.unwrap()
}

async fn upload(client: &Client, base: &str) -> Fixture {
    let data = cylinder(&SynthOptions {
        seed: 1,
        ..SynthOptions::default()
    });
    let glb = rigidity::io::skinned::write_mesh_glb(&data.mesh);
    let r = post(
        client,
        format!("{base}/v1/meshes"),
        "model/gltf-binary",
        glb,
    )
    .await;
    let mesh = r["id"].as_str().unwrap().to_string();
    let body = rigidity::io::frames::write_sequence_json(&rigidity::io::frames::Sequence {
        name: None,
        frames: data.frames[..1].to_vec(),
    });
    let r = post(
        client,
        format!("{base}/v1/sequences"),
        "application/json",
        body,
    )
    .await;
    let sequence = r["id"].as_str().unwrap().to_string();
    Fixture { mesh, sequence }
}

async fn submit(client: &Client, base: &str, f: &Fixture) -> String {
    let job = json!({"mesh_id": f.mesh, "sequence_id": f.sequence,
                     "params": {"clusters": 2, "window": 1, "max_iterations": 1, "seed": 1}});
    let r = post(
        client,
        format!("{base}/v1/jobs"),
        "application/json",
        job.to_string().into_bytes(),
    )
    .await;
    r["id"]
        .as_str()
        .unwrap_or_else(|| panic!("no job: {r}"))
        .to_string()
}

async fn wait_all(client: &Client, base: &str, ids: &[String]) -> Vec<Value> {
    let mut out = Vec::new();
    for id in ids {
        loop {
            let j = get(client, format!("{base}/v1/jobs/{id}")).await;
            if j["status"] == "succeeded" {
                out.push(j);
                break;
            }
            assert!(j["status"] != "failed", "{j}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    out
}

/// Jobs per second of [`THROUGHPUT_JOBS`] submitted at once.
async fn throughput(client: &Client, base: &str, f: &Fixture) -> f64 {
    let mut ids = Vec::new();
    for _ in 0..THROUGHPUT_JOBS {
        ids.push(submit(client, base, f).await);
    }
    let jobs = wait_all(client, base, &ids).await;
    let first = jobs
        .iter()
        .map(|j| seconds(j["created_at"].as_str().unwrap()))
        .fold(f64::INFINITY, f64::min);
    let last = jobs
        .iter()
        .map(|j| seconds(j["finished_at"].as_str().unwrap()))
        .fold(0.0, f64::max);
    THROUGHPUT_JOBS as f64 / (last - first)
}

/// Claim latencies (ms), p50 and p99, of [`LATENCY_JOBS`] submitted one at a time.
async fn claim_latency(client: &Client, base: &str, f: &Fixture) -> (f64, f64) {
    let mut ms = Vec::new();
    for _ in 0..LATENCY_JOBS {
        let id = submit(client, base, f).await;
        let j = wait_all(client, base, &[id]).await.remove(0);
        let created = seconds(j["created_at"].as_str().unwrap());
        let started = seconds(j["started_at"].as_str().unwrap());
        ms.push((started - created) * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99))
}

/// Waits until a process answers `/readyz`.
async fn ready(client: &Client, base: &str) {
    let start = Instant::now();
    while client
        .get(format!("{base}/readyz"))
        .send()
        .await
        .map_or(true, |r| !r.status().is_success())
    {
        assert!(start.elapsed() < Duration::from_secs(30));
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn sqlite(client: &Client, dir: &std::path::Path) {
    for workers in 1..=3 {
        let file = dir.join(format!("queue-{workers}.sqlite3"));
        let p = spawn(file.to_str().unwrap(), "all", workers);
        ready(client, &p.1).await;
        let f = upload(client, &p.1).await;
        let jobs_per_s = throughput(client, &p.1, &f).await;
        let (p50, p99) = claim_latency(client, &p.1, &f).await;
        println!(
            "sqlite   1 process, {workers} worker task(s):   {jobs_per_s:6.1} jobs/s   \
             claim p50 {p50:6.1} ms  p99 {p99:6.1} ms"
        );
    }
}

async fn postgres(client: &Client, server: &str) {
    use sqlx::Connection;
    for workers in 1..=3 {
        let name = format!("rigidity_bench_{workers}_{}", std::process::id());
        let mut admin = sqlx::PgConnection::connect(server).await.unwrap();
        sqlx::query(&format!("CREATE DATABASE {name}"))
            .execute(&mut admin)
            .await
            .unwrap();
        let url = format!("{}/{name}", server.rsplit_once('/').unwrap().0);
        let api = spawn(&url, "api", 1);
        ready(client, &api.1).await;
        let procs: Vec<Proc> = (0..workers).map(|_| spawn(&url, "worker", 1)).collect();
        for p in &procs {
            ready(client, &p.1).await;
        }
        let f = upload(client, &api.1).await;
        let jobs_per_s = throughput(client, &api.1, &f).await;
        let (p50, p99) = claim_latency(client, &api.1, &f).await;
        println!(
            "postgres 1 API + {workers} worker process(es): {jobs_per_s:6.1} jobs/s   \
             claim p50 {p50:6.1} ms  p99 {p99:6.1} ms"
        );
    }
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` runs it once for nothing.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let client = Client::new();
    runtime.block_on(sqlite(&client, dir.path()));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/postgres.sh");
    let pg_dir = dir.path().join("postgres");
    let started = Command::new(script).arg("start").arg(&pg_dir).output();
    match started {
        Ok(out) if out.status.success() => {
            let server = String::from_utf8(out.stdout).unwrap().trim().to_string();
            runtime.block_on(postgres(&client, &server));
            let _ = Command::new(script).arg("stop").arg(&pg_dir).status();
        }
        _ => println!("postgres: not measured (scripts/postgres.sh could not start a server)"),
    }
}
