//! Twenty jobs submitted at once against two workers all succeed, and no job runs twice:
//! the solver runs are counted in the store, not the status rows (issue 4, done-when 3).
//! Concurrent retries of one idempotent submission make one job, and concurrent
//! submissions of one key stop at its queue cap. On SQLite the one write connection
//! serialises them anyway; the run on PostgreSQL (`RIGIDITY_TEST_DATABASE`), whose
//! connections run side by side, is what tests the submission's lock.

mod common;

use std::time::Duration;

use common::*;
use serde_json::json;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_jobs_on_two_workers_each_run_once() {
    let s = TestServer::start(|c| c.workers = 2).await;
    let data = cylinder_data(Some(4));
    let (c, b) = (&s.client, s.base.as_str());
    let mesh_id = upload_mesh(c, b, &data).await;
    let seq_id = upload_sequence(c, b, &data.frames).await;

    let submissions = (0..20).map(|i| {
        let params = json!({"clusters": 3, "window": 1, "max_iterations": 5, "seed": i});
        submit(c, b, &mesh_id, &seq_id, params)
    });
    let jobs = futures_util::future::join_all(submissions).await;
    let mut ids: Vec<String> = jobs
        .iter()
        .map(|j| j["id"].as_str().unwrap().to_string())
        .collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), 20);

    for id in &ids {
        let job = wait_job(c, b, id, Duration::from_secs(120), is_final).await;
        assert_eq!(job["status"], "succeeded", "{job}");
        assert_eq!(job["attempts"], 1, "{job}");
    }
    let runs = solver_runs_per_job(&s.database).await;
    assert_eq!(runs.len(), 20, "{runs:?}");
    assert!(
        runs.iter().all(|(_, n)| *n == 1),
        "a job ran twice: {runs:?}"
    );
    // A worker counts its run just after it records the outcome: give the last one a
    // moment.
    let want = "rigidity_solver_runs_total{outcome=\"succeeded\"} 20";
    let mut metrics = String::new();
    for _ in 0..50 {
        metrics = s.get("/metrics").await.text().await.unwrap();
        if metrics.contains(want) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(metrics.contains(want), "{metrics}");
    assert!(metrics.contains("rigidity_queue_depth 0"));
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_retries_make_one_job_and_the_cap_holds() {
    let s = TestServer::start(|c| {
        c.workers = 1;
        c.job_limits.max_queued_per_key = 5;
    })
    .await;
    let data = cylinder_data(Some(4));
    let (c, b) = (&s.client, s.base.as_str());
    let mesh_id = upload_mesh(c, b, &data).await;
    let seq_id = upload_sequence(c, b, &data.frames).await;
    // Keep the worker busy so that nothing leaves the queue meanwhile.
    let busy = submit(c, b, &mesh_id, &seq_id, slow_params()).await;
    let busy = busy["id"].as_str().unwrap().to_string();
    wait_job(c, b, &busy, Duration::from_secs(60), |j| {
        j["status"] == "running"
    })
    .await;

    let body = json!({"mesh_id": mesh_id, "sequence_id": seq_id, "params": quick_params()});
    let retries = (0..8).map(|_| {
        c.post(s.url("/v1/jobs"))
            .header("idempotency-key", "one-submission")
            .json(&body)
            .send()
    });
    let mut ids = Vec::new();
    for r in futures_util::future::join_all(retries).await {
        let r = r.unwrap();
        assert_eq!(r.status().as_u16(), 202);
        let j: serde_json::Value = r.json().await.unwrap();
        ids.push(j["id"].as_str().unwrap().to_string());
    }
    ids.dedup();
    assert_eq!(ids.len(), 1, "retries made several jobs: {ids:?}");

    // Four places are left under the cap of 5; twelve submissions race for them.
    let racing = (0..12).map(|_| c.post(s.url("/v1/jobs")).json(&body).send());
    let mut accepted = 0;
    for r in futures_util::future::join_all(racing).await {
        match r.unwrap().status().as_u16() {
            202 => accepted += 1,
            429 => {}
            other => panic!("unexpected status {other}"),
        }
    }
    assert_eq!(accepted, 4, "the queue cap of 5 let {accepted} of 4 in");
    let queued: serde_json::Value = s.get_json("/v1/jobs?status=queued").await;
    assert_eq!(queued["items"].as_array().unwrap().len(), 5);
    s.server.state().signal_cancel(&busy);
    s.shutdown().await;
}
