//! Restart: a job is running, the server process is killed (SIGKILL), a new one starts on
//! the same database, and the job completes; meshes, sequences and earlier results are
//! intact (issue 4, done-when 2). On SQLite the new process releases the job at once; on
//! PostgreSQL (`RIGIDITY_TEST_DATABASE`) it claims it once the dead process's lease expires.

mod common;

use std::process::Child;
use std::time::Duration;

use common::*;
use rigidity::service::db::Database;
use serde_json::{Value, json};

/// Starts `rigidity serve` on a free port; returns the child and its base URL.
fn spawn_server(db: &Database) -> (Child, String) {
    let database = match db {
        Database::Sqlite(path) => path.display().to_string(),
        Database::Postgres(url) => url.clone(),
    };
    spawn_serve(&[
        "--workers",
        "1",
        "--threads",
        "2",
        "--lease-seconds",
        "3",
        "--database",
        &database,
    ])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killed_server_resumes_the_running_job() {
    let dir = tempfile::tempdir().unwrap();
    let db = test_database(&dir.path().join("restart.sqlite3")).await;
    let client = reqwest::Client::new();
    let data = cylinder_data(Some(10));

    let (mut first, base) = spawn_server(&db);
    let mesh_id = upload_mesh(&client, &base, &data).await;
    let seq_id = upload_sequence(&client, &base, &data.frames).await;
    let quick = submit(&client, &base, &mesh_id, &seq_id, quick_params()).await;
    let quick_id = quick["id"].as_str().unwrap().to_string();
    wait_job(&client, &base, &quick_id, Duration::from_secs(60), is_final).await;
    let quick_result: Value =
        json_of(client.get(format!("{base}/v1/jobs/{quick_id}/result"))).await;
    let params =
        json!({"clusters": 3, "window": 2, "max_iterations": 60, "tolerance": 0.0, "seed": 1});
    let slow = submit(&client, &base, &mesh_id, &seq_id, params).await;
    let slow_id = slow["id"].as_str().unwrap().to_string();
    wait_job(&client, &base, &slow_id, Duration::from_secs(60), |j| {
        j["status"] == "running" && j["progress"]["frames_done"].as_u64() >= Some(1)
    })
    .await;
    first.kill().expect("SIGKILL the server");
    first.wait().expect("reap it");

    let (mut second, base) = spawn_server(&db);
    let job = wait_job(&client, &base, &slow_id, Duration::from_secs(120), is_final).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 2, "claimed once by each process: {job}");
    let result: Value = json_of(client.get(format!("{base}/v1/jobs/{slow_id}/result"))).await;
    assert_eq!(
        result["frames"].as_array().unwrap().len(),
        data.frames.len()
    );

    let mesh: Value = json_of(client.get(format!("{base}/v1/meshes/{mesh_id}"))).await;
    assert_eq!(mesh["vertex_count"], data.mesh.vertices.len());
    let seq: Value = json_of(client.get(format!("{base}/v1/sequences/{seq_id}"))).await;
    assert_eq!(seq["frame_count"], data.frames.len());
    let again: Value = json_of(client.get(format!("{base}/v1/jobs/{quick_id}/result"))).await;
    assert_eq!(again, quick_result, "an earlier result is intact");
    second.kill().expect("stop the second server");
    second.wait().expect("reap it");

    let runs = solver_runs_per_job(&db).await;
    let slow_runs = runs.iter().find(|(id, _)| *id == slow_id).map(|(_, n)| *n);
    assert_eq!(slow_runs, Some(2), "{runs:?}");
}
