//! An API process and a worker process on one PostgreSQL store (issue 29): the worker is
//! woken by `NOTIFY` the moment the API queues a job, and stopped by `NOTIFY` when a client
//! cancels the job through the API. Both servers run in this test process, each with its
//! own pool and its own in-memory wake-up, so nothing but the store connects them; the
//! worker's polling and heartbeats are set far beyond the test's deadlines, so only the
//! notifications can meet them. Skipped on SQLite, whose file has one process.

mod common;

use std::time::{Duration, Instant};

use common::*;
use rigidity::service::Role;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_process_hears_new_jobs_and_cancellations() {
    if !on_postgres() {
        eprintln!("skipped: needs RIGIDITY_TEST_DATABASE to name a PostgreSQL server");
        return;
    }
    let api = TestServer::start(|c| c.role = Role::Api).await;
    let worker = TestServer::start(|c| {
        c.database = api.database.clone();
        c.role = Role::Worker;
        c.poll_interval = Duration::from_secs(600);
        c.progress_interval = Duration::from_secs(600);
        c.lease = Duration::from_secs(1800);
    })
    .await;
    // The worker serves no API.
    assert_eq!(worker.get("/v1/jobs").await.status().as_u16(), 404);
    let metrics = worker.get("/metrics").await.text().await.unwrap();
    assert!(
        metrics.contains("rigidity_process{role=\"worker\",engine=\"postgres\"} 1"),
        "{metrics}"
    );
    let ready: serde_json::Value = worker.get_json("/readyz").await;
    assert_eq!(ready["engine"], "postgres");

    let (c, b) = (&api.client, api.base.as_str());
    let data = cylinder_data(Some(4));
    let mesh = upload_mesh(c, b, &data).await;
    let seq = upload_sequence(c, b, &data.frames).await;
    // The worker has been idle since it started: only a notification wakes it before its
    // next poll, ten minutes away.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let job = submit(c, b, &mesh, &seq, slow_params()).await;
    let id = job["id"].as_str().unwrap().to_string();
    let start = Instant::now();
    wait_job(c, b, &id, Duration::from_secs(5), |j| {
        j["status"] == "running"
    })
    .await;
    let woken = start.elapsed();

    let r = c
        .post(api.url(&format!("/v1/jobs/{id}/cancel")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 202, "it was running");
    let start = Instant::now();
    let done = wait_job(c, b, &id, Duration::from_secs(10), is_final).await;
    assert_eq!(done["status"], "cancelled", "{done}");
    eprintln!(
        "woken {} ms after submission; cancelled {} ms after the request",
        woken.as_millis(),
        start.elapsed().as_millis()
    );
    assert_eq!(done["error"]["type"], "urn:rigidity:problem:cancelled");
    worker.shutdown().await;
    api.shutdown().await;
}
