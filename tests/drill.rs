//! The multi-process drill (issue 29): one API process and three worker processes of the
//! real binary on one PostgreSQL store, 60 jobs of mixed size, and a worker SIGKILLed in the
//! middle of a job five times (restarted each time). At the end every job has succeeded
//! exactly once (one successful solver run per job in the store), every upload is what was
//! sent, every result is what was first served, and the event streams that clients held on
//! the API process carried the progress of jobs that ran on the workers.
//!
//! Runs where `RIGIDITY_TEST_DATABASE` names a PostgreSQL server (`.ci/run` starts one);
//! skipped otherwise, since a SQLite file belongs to one process.

mod common;

use std::collections::HashMap;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use common::*;
use reqwest::Client;
use rigidity::service::db::{Database, sha256_hex};
use rigidity::synth::{SynthOptions, cylinder};
use serde_json::{Value, json};

const JOBS: usize = 60;
const KILLS: usize = 5;
const DEADLINE: Duration = Duration::from_secs(600);

/// A `rigidity serve` child process and its base URL.
struct Proc {
    child: Child,
    base: String,
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn spawn(url: &str, role: &str) -> Proc {
    let (child, base) = spawn_serve(&[
        "--role",
        role,
        "--workers",
        "1",
        "--threads",
        "1",
        // A killed worker's job is claimed again 2 s later, by any worker.
        "--lease-seconds",
        "2",
        "--max-attempts",
        "10",
        "--database",
        url,
    ]);
    Proc { child, base }
}

/// A gauge of a process's `/metrics` (without labels).
async fn gauge(client: &Client, base: &str, name: &str) -> Option<f64> {
    let text = client
        .get(format!("{base}/metrics"))
        .send()
        .await
        .ok()?
        .text()
        .await
        .ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
}

/// What one event stream carried: the `progress` events with frames done, and the status
/// of the `done` event.
#[derive(Debug, Default)]
struct Heard {
    progress_with_frames: usize,
    done: Option<String>,
}

async fn follow_events(client: Client, base: String, id: String) -> Heard {
    let mut r = client
        .get(format!("{base}/v1/jobs/{id}/events"))
        .send()
        .await
        .expect("GET events");
    assert_eq!(r.status().as_u16(), 200);
    let (mut text, mut heard) = (String::new(), Heard::default());
    while let Ok(Some(chunk)) = r.chunk().await {
        text.push_str(&String::from_utf8_lossy(&chunk));
        while let Some(end) = text.find("\n\n") {
            let block: String = text.drain(..end + 2).collect();
            let field = |key: &str| {
                block
                    .lines()
                    .find_map(|l| l.strip_prefix(key).map(|v| v.trim().to_string()))
            };
            let data: Value = field("data:")
                .and_then(|d| serde_json::from_str(&d).ok())
                .unwrap_or(Value::Null);
            match field("event:").as_deref() {
                Some("progress") if data["frames_done"].as_u64() > Some(0) => {
                    heard.progress_with_frames += 1;
                }
                Some("done") => heard.done = data["status"].as_str().map(str::to_string),
                _ => {}
            }
        }
    }
    heard
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn one_api_three_workers_and_five_killed_workers() {
    if !on_postgres() {
        eprintln!("skipped: the drill needs RIGIDITY_TEST_DATABASE to name a PostgreSQL server");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let Database::Postgres(url) = test_database(&dir.path().join("unused.sqlite3")).await else {
        unreachable!("on_postgres")
    };
    let migrated = Command::new(env!("CARGO_BIN_EXE_rigidity"))
        .args(["migrate", "--database", &url])
        .output()
        .expect("run rigidity migrate");
    assert!(migrated.status.success(), "{migrated:?}");

    let api = spawn(&url, "api");
    let mut workers: Vec<Proc> = (0..3).map(|_| spawn(&url, "worker")).collect();
    let client = Client::new();
    let b = api.base.as_str();
    assert_eq!(gauge(&client, b, "rigidity_workers").await, Some(0.0));

    // Three captures of the cylinder, of 3, 6 and 10 frames; two kinds of job on each.
    let data = cylinder(&SynthOptions {
        seed: 1,
        ..SynthOptions::default()
    });
    let mesh_glb = rigidity::io::skinned::write_mesh_glb(&data.mesh);
    let mesh = upload_mesh(&client, b, &data).await;
    let (mut sequences, mut sequence_bodies) = (Vec::new(), Vec::new());
    for frames in [3, 6, 10] {
        let body = sequence_json("cylinder", &data.frames[..frames]);
        let id = upload_sequence(&client, b, &data.frames[..frames]).await;
        sequences.push((id, sha256_hex(&body)));
        sequence_bodies.push(body);
    }
    let quick = json!({"clusters": 3, "window": 1, "max_iterations": 5, "seed": 1});
    let longer =
        json!({"clusters": 3, "window": 2, "max_iterations": 25, "tolerance": 0.0, "seed": 2});
    let mut ids = Vec::with_capacity(JOBS);
    for i in 0..JOBS {
        let params = if i % 2 == 0 { &quick } else { &longer };
        let job = submit(&client, b, &mesh, &sequences[i % 3].0, params.clone()).await;
        ids.push(job["id"].as_str().unwrap().to_string());
    }
    // Clients that follow jobs on the API process while workers elsewhere run them.
    let followers: Vec<_> = ids
        .iter()
        .step_by(6)
        .map(|id| tokio::spawn(follow_events(client.clone(), b.to_string(), id.clone())))
        .collect();

    // Kill a worker in the middle of a job, five times, restarting it each time; meanwhile
    // keep every result the first time it is served.
    let start = Instant::now();
    let mut kills = 0;
    let mut first_served: HashMap<String, (String, Vec<u8>)> = HashMap::new();
    let mut last_kill = Instant::now();
    loop {
        assert!(start.elapsed() < DEADLINE, "the drill ran out of time");
        let page: Value = json_of(client.get(format!("{b}/v1/jobs?page_size=200"))).await;
        let jobs = page["items"].as_array().unwrap();
        for j in jobs.iter().filter(|j| j["status"] == "succeeded") {
            let id = j["id"].as_str().unwrap();
            if !first_served.contains_key(id) {
                let result = client.get(format!("{b}/v1/jobs/{id}/result"));
                let result = result.send().await.unwrap().text().await.unwrap();
                let glb = client.get(format!("{b}/v1/jobs/{id}/skinned.glb"));
                let glb = glb.send().await.unwrap().bytes().await.unwrap().to_vec();
                first_served.insert(id.to_string(), (result, glb));
            }
        }
        let finished = jobs.iter().filter(|j| is_final(j)).count();
        if finished == JOBS && kills == KILLS {
            break;
        }
        assert!(
            finished < JOBS || kills == KILLS,
            "every job finished after only {kills} kills"
        );
        if kills < KILLS && last_kill.elapsed() > Duration::from_millis(1500) {
            for w in workers.iter_mut() {
                if gauge(&client, &w.base, "rigidity_jobs_running_here").await == Some(1.0) {
                    w.child.kill().expect("SIGKILL a worker");
                    w.child.wait().expect("reap it");
                    *w = spawn(&url, "worker");
                    kills += 1;
                    last_kill = Instant::now();
                    break;
                }
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // Every job succeeded, and exactly one solver run of each did.
    let store = sqlx::PgPool::connect(&url).await.unwrap();
    let succeeded: Vec<(String, i64)> = sqlx::query_as(
        "SELECT job_id, COUNT(*) FROM solver_runs WHERE outcome = 'succeeded' GROUP BY job_id",
    )
    .fetch_all(&store)
    .await
    .unwrap();
    let statuses: Vec<(String, String)> = sqlx::query_as("SELECT id, status FROM jobs")
        .fetch_all(&store)
        .await
        .unwrap();
    let unfinished: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM solver_runs WHERE finished_at IS NULL")
            .fetch_one(&store)
            .await
            .unwrap();
    let uploads: Vec<(String, Vec<u8>)> = sqlx::query_as("SELECT sha256, bytes FROM uploads")
        .fetch_all(&store)
        .await
        .unwrap();
    store.close().await;
    assert!(
        statuses.iter().all(|(_, s)| s == "succeeded"),
        "{statuses:?}"
    );
    assert_eq!(succeeded.len(), JOBS, "{succeeded:?}");
    assert!(succeeded.iter().all(|(_, n)| *n == 1), "{succeeded:?}");
    assert!(
        unfinished >= KILLS as i64,
        "each kill leaves the run it cut short unfinished: {unfinished}"
    );

    // The stored uploads are the bodies sent, byte for byte, and the API serves them so.
    let mut sent: Vec<&[u8]> = sequence_bodies.iter().map(Vec::as_slice).collect();
    sent.push(&mesh_glb);
    assert_eq!(uploads.len(), sent.len());
    for (sha, bytes) in &uploads {
        assert!(
            sent.contains(&bytes.as_slice()),
            "an upload differs from every body sent"
        );
        assert_eq!(*sha, sha256_hex(bytes));
    }
    let content = client.get(format!("{b}/v1/meshes/{mesh}/content"));
    let content = content.send().await.unwrap().bytes().await.unwrap();
    assert_eq!(content.as_ref(), mesh_glb.as_slice());
    for (id, sha) in &sequences {
        let s: Value = json_of(client.get(format!("{b}/v1/sequences/{id}"))).await;
        assert_eq!(s["uploads"][0]["sha256"], sha.as_str(), "{s}");
    }
    // Results are what was first served.
    assert_eq!(first_served.len(), JOBS);
    for (id, (result, glb)) in &first_served {
        let again = client.get(format!("{b}/v1/jobs/{id}/result"));
        assert_eq!(&again.send().await.unwrap().text().await.unwrap(), result);
        let again = client.get(format!("{b}/v1/jobs/{id}/skinned.glb"));
        let again = again.send().await.unwrap().bytes().await.unwrap();
        assert_eq!(again.as_ref(), glb.as_slice(), "job {id}");
    }

    // The API process's event streams carried the workers' progress to the end.
    for f in followers {
        let heard = f.await.unwrap();
        assert_eq!(heard.done.as_deref(), Some("succeeded"), "{heard:?}");
        assert!(heard.progress_with_frames > 0, "{heard:?}");
    }
    eprintln!(
        "drill: {JOBS} jobs, {kills} workers killed mid-job, {unfinished} runs cut short, {:.1} s",
        start.elapsed().as_secs_f64()
    );
    drop(workers);
    drop(api);
}
