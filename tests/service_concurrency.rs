//! Twenty jobs submitted at once against two workers all succeed, and no job runs twice:
//! the solver runs are counted in the store, not the status rows (issue 4, done-when 3).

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
