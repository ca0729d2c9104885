//! The service over real HTTP: the whole flow on the synthetic cylinder, streaming a
//! sequence frame by frame, Server-Sent Events, cancellation, idempotent submission, and
//! every error class with its problem+json body (issue 4, done-when 1).

mod common;

use std::time::Duration;

use common::*;
use rigidity::geometry::Frame;
use rigidity::io::frames::{PlyEncoding, write_ply};
use serde_json::{Value, json};

const LONG: Duration = Duration::from_secs(120);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn whole_flow_on_the_cylinder() {
    let s = TestServer::start(|_| {}).await;
    let data = cylinder_data(None);
    let (c, b) = (&s.client, s.base.as_str());

    let mesh_id = upload_mesh(c, b, &data).await;
    let mesh = s.get_json(&format!("/v1/meshes/{mesh_id}")).await;
    assert_eq!(mesh["vertex_count"], data.mesh.vertices.len());
    assert_eq!(mesh["triangle_count"], data.mesh.triangles.len());
    assert_eq!(mesh["name"], "cylinder");
    assert_eq!(mesh["bbox"]["min"].as_array().map(Vec::len), Some(3));
    assert_eq!(mesh["sha256"].as_str().map(str::len), Some(64));

    let seq_id = upload_sequence(c, b, &data.frames).await;
    let seq = s.get_json(&format!("/v1/sequences/{seq_id}")).await;
    assert_eq!(seq["frame_count"], data.frames.len());
    let counts: Vec<usize> = data.frames.iter().map(|f| f.points.len()).collect();
    assert_eq!(seq["point_counts"], json!(counts));

    let params = json!({"clusters": 3, "window": 3, "seed": 1});
    let r = s
        .post_json(
            "/v1/jobs",
            &json!({"mesh_id": mesh_id, "sequence_id": seq_id, "params": params}),
        )
        .await;
    assert_eq!(r.status().as_u16(), 202);
    let location = r.headers()["location"].to_str().unwrap().to_string();
    let job: Value = r.json().await.unwrap();
    let id = job["id"].as_str().unwrap().to_string();
    assert_eq!(location, format!("/v1/jobs/{id}"));
    assert_eq!(job["params"]["clusters"], 3);
    assert_eq!(job["params"]["neighbors"], 10, "defaults are filled in");
    assert!(job["error"].is_null());
    assert_eq!(
        job["progress"]["frames_total"],
        data.frames.len(),
        "known from submission"
    );

    let job = wait_job(c, b, &id, LONG, is_final).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 1);
    assert!(job["started_at"].is_string() && job["finished_at"].is_string());

    let result = s.get_json(&format!("/v1/jobs/{id}/result")).await;
    let v = data.mesh.vertices.len();
    assert_eq!(result["job_id"], id.as_str());
    assert_eq!(result["vertex_count"], v);
    assert_eq!(result["clusters"], 3);
    assert_eq!(result["parts"].as_array().unwrap().len(), 3);
    assert_eq!(
        result["parts"][0]["covariance"].as_array().unwrap().len(),
        3
    );
    let weights = result["weights"].as_array().unwrap();
    assert_eq!(weights.len(), v);
    let row_sum: f64 = weights[0]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_f64().unwrap())
        .sum();
    assert!((row_sum - 1.0).abs() < 1e-6, "β row sums to {row_sum}");
    assert_eq!(result["labels"].as_array().unwrap().len(), v);
    assert!(
        result["part_events"].is_array(),
        "{}",
        result["part_events"]
    );
    let frames = result["frames"].as_array().unwrap();
    assert_eq!(frames.len(), data.frames.len());
    assert_eq!(frames[5]["index"], 5);
    assert_eq!(frames[5]["transforms"].as_array().unwrap().len(), 3);
    assert_eq!(
        frames[5]["transforms"][0]["rotation"]
            .as_array()
            .map(Vec::len),
        Some(4)
    );

    let frame = s.get_json(&format!("/v1/jobs/{id}/frames/3")).await;
    assert_eq!(frame["index"], 3);
    assert_eq!(frame["vertices"].as_array().unwrap().len(), v);
    let n3 = data.frames[3].points.len();
    assert_eq!(frame["outlier_probability"].as_array().unwrap().len(), n3);
    assert_eq!(frame["vertex_of_observation"].as_array().unwrap().len(), n3);
    assert_problem(s.get(&format!("/v1/jobs/{id}/frames/999")).await, 404).await;

    let r = s.get(&format!("/v1/jobs/{id}/skinned.glb")).await;
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.headers()["content-type"], "model/gltf-binary");
    let glb = r.bytes().await.unwrap();
    assert_eq!(&glb[..4], b"glTF");
    assert_valid_glb("cylinder-skinned.glb", &glb);

    let listed = s.get_json("/v1/jobs?status=succeeded").await;
    assert_eq!(listed["items"].as_array().unwrap().len(), 1);
    let metrics = s.get("/metrics").await.text().await.unwrap();
    assert!(
        metrics.contains("rigidity_jobs{status=\"succeeded\"} 1"),
        "{metrics}"
    );
    assert!(metrics.contains("rigidity_job_duration_seconds_count 1"));
    assert!(metrics.contains("route=\"/v1/jobs/{id}\",status=\"200\""));
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clusters_auto_learns_the_number_of_parts() {
    let s = TestServer::start(|_| {}).await;
    let data = cylinder_data(None);
    let (c, b) = (&s.client, s.base.as_str());
    let mesh_id = upload_mesh(c, b, &data).await;
    let seq_id = upload_sequence(c, b, &data.frames).await;
    // The points are the cylinder's vertices: the paper's observation model.
    let params = json!({"clusters": "auto", "window": 2, "seed": 1, "surface_spacing": 0});
    let job = submit(c, b, &mesh_id, &seq_id, params).await;
    // The job keeps the word; the result lists the slots it had.
    assert_eq!(job["params"]["clusters"], "auto", "{job}");
    let id = job["id"].as_str().unwrap();
    let job = wait_job(c, b, id, LONG, is_final).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let result = s.get_json(&format!("/v1/jobs/{id}/result")).await;
    let parts = result["parts"].as_array().unwrap();
    assert_eq!(parts.len(), 24, "every slot is listed");
    let active = parts.iter().filter(|p| p["status"] == "active").count();
    assert_eq!(active, 3, "the cylinder's three segments: {parts:?}");
    let first = &result["frames"][0];
    assert_eq!(first["parts"], 6, "parts in use when frame 0 was solved");
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restarts_run_whole_solves_and_the_result_lists_them() {
    let s = TestServer::start(|_| {}).await;
    let data = cylinder_data(Some(6));
    let (c, b) = (&s.client, s.base.as_str());
    let mesh_id = upload_mesh(c, b, &data).await;
    let seq_id = upload_sequence(c, b, &data.frames).await;
    let mut params = quick_params();
    params["restarts"] = json!(3);
    let job = submit(c, b, &mesh_id, &seq_id, params).await;
    // Progress counts the frames of every solve.
    assert_eq!(job["progress"]["frames_total"], 3 * 6, "{job}");
    let id = job["id"].as_str().unwrap();
    let job = wait_job(c, b, id, LONG, is_final).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["progress"]["frames_done"], 3 * 6, "{job}");
    let result = s.get_json(&format!("/v1/jobs/{id}/result")).await;
    let restarts = result["restarts"].as_array().unwrap();
    assert_eq!(restarts.len(), 3, "{result}");
    assert_eq!(restarts[0]["seed"], 1, "the first solve is from `seed`");
    let least = restarts
        .iter()
        .min_by(|a, b| {
            let score = |r: &Value| r["score"].as_f64().unwrap();
            score(a).total_cmp(&score(b))
        })
        .unwrap();
    assert_eq!(result["seed"], least["seed"], "the solve kept scored least");
    for r in restarts {
        let sum = r["mean_rms"].as_f64().unwrap() + r["roughness"].as_f64().unwrap();
        assert!((r["score"].as_f64().unwrap() - sum).abs() < 1e-12, "{r}");
    }
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streaming_a_sequence_frame_by_frame() {
    let s = TestServer::start(|_| {}).await;
    let data = cylinder_data(Some(6));
    let (c, b) = (&s.client, s.base.as_str());
    let mesh_id = upload_mesh(c, b, &data).await;

    let r = s
        .post_json("/v1/sequences?name=live", &json!({"frames": []}))
        .await;
    assert_eq!(r.status().as_u16(), 201);
    let seq: Value = r.json().await.unwrap();
    let seq_id = seq["id"].as_str().unwrap().to_string();
    assert_eq!(seq["frame_count"], 0);
    let frames_url = format!("/v1/sequences/{seq_id}/frames");

    // Frames 0-1 as JSON, 2-3 as PLY, 4-5 as raw f32: each format a capture client may send.
    for (i, f) in data.frames.iter().enumerate() {
        let r = match i {
            0 | 1 => {
                let points: Vec<[f64; 3]> = f.points.iter().map(|p| [p.x, p.y, p.z]).collect();
                s.post_json(&frames_url, &json!({"time": f.time, "points": points}))
                    .await
            }
            2 | 3 => {
                let ply = write_ply(f, PlyEncoding::BinaryLittleEndian);
                s.post(
                    &format!("{frames_url}?time={}", f.time),
                    "application/x-ply",
                    ply,
                )
                .await
            }
            _ => {
                let raw: Vec<u8> = f
                    .points
                    .iter()
                    .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
                    .flat_map(f32::to_le_bytes)
                    .collect();
                s.post(&frames_url, "application/octet-stream", raw).await
            }
        };
        let status = r.status().as_u16();
        let body: Value = r.json().await.unwrap();
        assert_eq!(status, 201, "frame {i}: {body}");
        assert_eq!(body["index"], i);
        assert_eq!(body["frame_count"], i + 1);
        assert_eq!(body["point_count"], f.points.len());
    }
    // Raw frames without ?time= default to index / 30.
    let seq = s.get_json(&format!("/v1/sequences/{seq_id}")).await;
    assert_eq!(seq["frame_count"], 6);
    assert_eq!(seq["name"], "live");
    let t5 = seq["times"][5].as_f64().unwrap();
    assert!((t5 - 5.0 / 30.0).abs() < 1e-12, "time of frame 5: {t5}");
    assert_eq!(seq["uploads"].as_array().unwrap().len(), 7);

    // A frame that does not move time forward is refused, naming the field.
    let r = s
        .post_json(
            &frames_url,
            &json!({"time": 0.01, "points": [[0.0, 0.0, 0.0]]}),
        )
        .await;
    let p = assert_problem(r, 422).await;
    assert_eq!(error_locations(&p), vec!["time".to_string()], "{p}");

    let job = submit(c, b, &mesh_id, &seq_id, quick_params()).await;
    assert_eq!(job["frame_count"], 6);
    let id = job["id"].as_str().unwrap();
    // Frames appended after submission are not part of the job.
    let extra = Frame {
        time: 1.0,
        points: data.frames[0].points.clone(),
    };
    let r = s
        .post(
            &format!("{frames_url}?time=1.0"),
            "application/x-ply",
            write_ply(&extra, PlyEncoding::Ascii),
        )
        .await;
    assert_eq!(r.status().as_u16(), 201);
    let job = wait_job(c, b, id, LONG, is_final).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let result = s.get_json(&format!("/v1/jobs/{id}/result")).await;
    assert_eq!(result["frames"].as_array().unwrap().len(), 6);
    s.shutdown().await;
}

/// Reads a whole SSE stream; returns `(event, data)` pairs.
async fn read_events(s: &TestServer, id: &str) -> Vec<(String, Value)> {
    let mut r = s.get(&format!("/v1/jobs/{id}/events")).await;
    assert_eq!(r.status().as_u16(), 200);
    assert!(
        r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/event-stream")
    );
    let mut text = String::new();
    let read = async {
        while let Some(chunk) = r.chunk().await.expect("stream chunk") {
            text.push_str(&String::from_utf8_lossy(&chunk));
        }
    };
    tokio::time::timeout(LONG, read)
        .await
        .expect("the event stream ends");
    let mut events = Vec::new();
    for block in text.split("\n\n") {
        let mut name = None;
        let mut data = String::new();
        for line in block.lines() {
            if let Some(v) = line.strip_prefix("event:") {
                name = Some(v.trim().to_string());
            } else if let Some(v) = line.strip_prefix("data:") {
                data.push_str(v.trim_start());
            }
        }
        if let Some(name) = name {
            events.push((
                name,
                serde_json::from_str(&data).expect("event data is JSON"),
            ));
        }
    }
    events
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_arrive_in_order_and_end_with_done() {
    let s = TestServer::start(|_| {}).await;
    let data = cylinder_data(Some(8));
    let (c, b) = (&s.client, s.base.as_str());
    let mesh_id = upload_mesh(c, b, &data).await;
    let seq_id = upload_sequence(c, b, &data.frames).await;
    let job = submit(
        c,
        b,
        &mesh_id,
        &seq_id,
        json!({"clusters": 3, "window": 2, "max_iterations": 30, "tolerance": 0.0}),
    )
    .await;
    let id = job["id"].as_str().unwrap();
    let events = read_events(&s, id).await;
    let names: Vec<&str> = events.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names.first(), Some(&"status"), "{names:?}");
    assert_eq!(names.last(), Some(&"done"), "{names:?}");
    assert_eq!(names.iter().filter(|n| **n == "done").count(), 1);
    let statuses: Vec<&str> = events
        .iter()
        .filter(|(n, _)| n == "status")
        .map(|(_, d)| d["status"].as_str().unwrap())
        .collect();
    let order = ["queued", "running", "succeeded"];
    let ranks: Vec<usize> = statuses
        .iter()
        .map(|s| order.iter().position(|o| o == s).expect("known status"))
        .collect();
    assert!(ranks.windows(2).all(|w| w[0] < w[1]), "{statuses:?}");
    assert_eq!(statuses.last(), Some(&"succeeded"));
    let done: Vec<usize> = events
        .iter()
        .filter(|(n, _)| n == "progress")
        .map(|(_, d)| d["frames_done"].as_u64().unwrap() as usize)
        .collect();
    assert!(done.len() >= 2, "progress events: {names:?}");
    assert!(done.windows(2).all(|w| w[0] <= w[1]), "{done:?}");
    assert_eq!(events.last().unwrap().1["status"], "succeeded");

    // A client that connects late gets the current state first, then `done`.
    let late = read_events(&s, id).await;
    let names: Vec<&str> = late.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names.first(), Some(&"status"));
    assert_eq!(late[0].1["status"], "succeeded");
    assert_eq!(names.last(), Some(&"done"));
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_a_queued_and_a_running_job() {
    let s = TestServer::start(|_| {}).await;
    let data = cylinder_data(None);
    let (c, b) = (&s.client, s.base.as_str());
    let mesh_id = upload_mesh(c, b, &data).await;
    let seq_id = upload_sequence(c, b, &data.frames).await;
    // One worker: the first job runs, the second waits.
    let running = submit(c, b, &mesh_id, &seq_id, slow_params()).await;
    let queued = submit(c, b, &mesh_id, &seq_id, slow_params()).await;
    let running = running["id"].as_str().unwrap();
    let queued = queued["id"].as_str().unwrap();
    wait_job(c, b, running, LONG, |j| {
        j["status"] == "running" && j["progress"]["iteration"].as_u64() > Some(0)
    })
    .await;

    let r = s
        .post(
            &format!("/v1/jobs/{queued}/cancel"),
            "application/json",
            vec![],
        )
        .await;
    assert_eq!(r.status().as_u16(), 200);
    let j: Value = r.json().await.unwrap();
    assert_eq!(
        j["status"], "cancelled",
        "a queued job is cancelled at once"
    );
    assert!(j["error"]["type"].is_string());

    let r = s
        .post(
            &format!("/v1/jobs/{running}/cancel"),
            "application/json",
            vec![],
        )
        .await;
    assert_eq!(r.status().as_u16(), 202);
    let j = wait_job(c, b, running, Duration::from_secs(10), is_final).await;
    assert_eq!(j["status"], "cancelled", "{j}");
    assert!(
        j["progress"]["frames_done"].as_u64().unwrap() < data.frames.len() as u64,
        "stopped before the end: {j}"
    );
    // Cancelling a finished job is a conflict; so is asking for its result.
    let r = s
        .post(
            &format!("/v1/jobs/{running}/cancel"),
            "application/json",
            vec![],
        )
        .await;
    assert_problem(r, 409).await;
    assert_problem(s.get(&format!("/v1/jobs/{running}/result")).await, 409).await;
    // The worker survives and the mesh is free again.
    let r = s
        .client
        .delete(s.url(&format!("/v1/meshes/{mesh_id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idempotent_resubmission() {
    let s = TestServer::start(|_| {}).await;
    let data = cylinder_data(Some(3));
    let (c, b) = (&s.client, s.base.as_str());
    let mesh_id = upload_mesh(c, b, &data).await;
    let seq_id = upload_sequence(c, b, &data.frames).await;
    let body = json!({"mesh_id": mesh_id, "sequence_id": seq_id, "params": quick_params()});
    let send = |body: Value, key: &'static str| {
        c.post(s.url("/v1/jobs"))
            .header("idempotency-key", key)
            .json(&body)
            .send()
    };
    let first = send(body.clone(), "key-1").await.unwrap();
    assert_eq!(first.status().as_u16(), 202);
    let first: Value = first.json().await.unwrap();
    let again = send(body.clone(), "key-1").await.unwrap();
    assert_eq!(again.status().as_u16(), 202);
    let again: Value = again.json().await.unwrap();
    assert_eq!(first["id"], again["id"], "same key and body: same job");
    // The same request written otherwise (key order, spacing) is the same request.
    let respelled = format!(
        r#"{{ "params": {{"seed": 1, "max_iterations": 5, "window": 1, "clusters": 3}},
              "sequence_id": "{seq_id}", "mesh_id": "{mesh_id}" }}"#
    );
    let r = c
        .post(s.url("/v1/jobs"))
        .header("idempotency-key", "key-1")
        .header("content-type", "application/json")
        .body(respelled)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 202);
    assert_eq!(r.headers()["idempotent-replayed"], "true");
    assert_eq!(r.json::<Value>().await.unwrap()["id"], first["id"]);

    let mut other = body.clone();
    other["params"]["clusters"] = json!(2);
    let p = assert_problem(send(other, "key-1").await.unwrap(), 422).await;
    assert_eq!(error_locations(&p), vec!["Idempotency-Key".to_string()]);

    let fresh = send(body, "key-2").await.unwrap();
    let fresh: Value = fresh.json().await.unwrap();
    assert_ne!(fresh["id"], first["id"]);
    let listed = s.get_json("/v1/jobs").await;
    assert_eq!(listed["items"].as_array().unwrap().len(), 2);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_error_class_is_problem_json() {
    let s = TestServer::start(|c| c.max_body_bytes = 256 * 1024).await;
    let data = cylinder_data(Some(2));
    let (c, b) = (&s.client, s.base.as_str());

    // 404: unknown ids and unknown routes.
    for path in [
        "/v1/meshes/nope",
        "/v1/sequences/nope",
        "/v1/jobs/nope",
        "/v1/nothing",
        "/nothing-here",
    ] {
        assert_problem(s.get(path).await, 404).await;
    }
    for path in [
        "/v1/jobs/nope/result",
        "/v1/jobs/nope/events",
        "/v1/jobs/nope/skinned.glb",
    ] {
        assert_problem(s.get(path).await, 404).await;
    }
    // 405.
    let r = c.put(s.url("/v1/meshes")).send().await.unwrap();
    assert!(r.headers().contains_key("allow"));
    assert_problem(r, 405).await;
    // 415.
    assert_problem(s.post("/v1/meshes", "text/plain", b"x".to_vec()).await, 415).await;
    assert_problem(
        s.post("/v1/sequences", "text/csv", b"x".to_vec()).await,
        415,
    )
    .await;
    assert_problem(s.post("/v1/jobs", "text/plain", b"{}".to_vec()).await, 415).await;
    // 400: malformed JSON, bad query.
    let p = assert_problem(
        s.post("/v1/jobs", "application/json", b"{\"mesh".to_vec())
            .await,
        400,
    )
    .await;
    assert!(p["detail"].as_str().unwrap().contains("JSON"), "{p}");
    assert_problem(
        s.post("/v1/sequences", "application/json", b"[1,".to_vec())
            .await,
        400,
    )
    .await;
    assert_problem(s.get("/v1/jobs?status=bogus").await, 400).await;
    assert_problem(s.get("/v1/jobs/x/frames/minus-one").await, 400).await;
    // 422: paging.
    let p = assert_problem(s.get("/v1/meshes?page_size=0").await, 422).await;
    assert_eq!(error_locations(&p), vec!["page_size".to_string()]);
    // 413: over the configured limit.
    let big = vec![0u8; 400 * 1024];
    assert_problem(
        s.post("/v1/meshes", "model/gltf-binary", big.clone()).await,
        413,
    )
    .await;
    assert_problem(s.post("/v1/sequences", "application/json", big).await, 413).await;
    // 422: invalid geometry, naming where.
    let p = assert_problem(
        s.post(
            "/v1/meshes",
            "model/gltf-binary",
            b"glTF\x02\x00\x00\x00garbage".to_vec(),
        )
        .await,
        422,
    )
    .await;
    assert!(!error_locations(&p).is_empty(), "{p}");
    let bad_frames =
        json!({"frames": [{"points": [[0.0, 0.0, 0.0]]}, {"points": [[0.0, "x", 0.0]]}]});
    let p = assert_problem(s.post_json("/v1/sequences", &bad_frames).await, 422).await;
    assert!(!error_locations(&p).is_empty(), "{p}");
    let backwards = json!({"frames": [{"time": 1.0, "points": [[0.0, 0.0, 0.0]]},
                                      {"time": 0.5, "points": [[0.0, 0.0, 0.0]]}]});
    let p = assert_problem(s.post_json("/v1/sequences", &backwards).await, 422).await;
    assert!(error_locations(&p)[0].contains("time"), "{p}");

    // 422: unknown references and invalid parameters, naming the field.
    let mesh_id = upload_mesh(c, b, &data).await;
    let seq_id = upload_sequence(c, b, &data.frames).await;
    let cases = [
        (json!({"mesh_id": "nope", "sequence_id": seq_id}), "mesh_id"),
        (
            json!({"mesh_id": mesh_id, "sequence_id": "nope"}),
            "sequence_id",
        ),
        (
            json!({"mesh_id": mesh_id, "sequence_id": seq_id, "params": {"clusters": 0}}),
            "params.clusters",
        ),
        (
            json!({"mesh_id": mesh_id, "sequence_id": seq_id, "params": {"outlier_rate": 1.5}}),
            "params.outlier_rate",
        ),
        (
            json!({"mesh_id": mesh_id, "sequence_id": seq_id, "params": {"window": "two"}}),
            "params.window",
        ),
        (
            json!({"mesh_id": mesh_id, "sequence_id": seq_id, "params": {"bogus": 1}}),
            "params.bogus",
        ),
        (
            json!({"mesh_id": mesh_id, "sequence_id": seq_id, "params": {"clusters": "many"}}),
            "params.clusters",
        ),
        (
            json!({"mesh_id": mesh_id, "sequence_id": seq_id,
                   "params": {"clusters": "auto", "learn_parts": true}}),
            "params.learn_parts",
        ),
        (
            json!({"mesh_id": mesh_id, "sequence_id": seq_id, "params": {"clusters": -3}}),
            "params.clusters",
        ),
        (json!({"mesh_id": mesh_id}), "body"),
    ];
    for (body, field) in cases {
        let p = assert_problem(s.post_json("/v1/jobs", &body).await, 422).await;
        assert_eq!(error_locations(&p), vec![field.to_string()], "{body}: {p}");
    }
    // 409: a mesh or sequence in use, a result before success.
    let job = submit(c, b, &mesh_id, &seq_id, slow_params()).await;
    let id = job["id"].as_str().unwrap();
    let del = |path: String| c.delete(s.url(&path)).send();
    assert_problem(del(format!("/v1/meshes/{mesh_id}")).await.unwrap(), 409).await;
    assert_problem(del(format!("/v1/sequences/{seq_id}")).await.unwrap(), 409).await;
    assert_problem(s.get(&format!("/v1/jobs/{id}/result")).await, 409).await;
    assert_problem(s.get(&format!("/v1/jobs/{id}/frames/0")).await, 409).await;
    assert_problem(s.get(&format!("/v1/jobs/{id}/skinned.glb")).await, 409).await;
    let r = s
        .post(&format!("/v1/jobs/{id}/cancel"), "application/json", vec![])
        .await;
    assert!(r.status().is_success());
    wait_job(c, b, id, LONG, is_final).await;
    assert_eq!(
        del(format!("/v1/sequences/{seq_id}"))
            .await
            .unwrap()
            .status()
            .as_u16(),
        204
    );
    assert_problem(s.get(&format!("/v1/sequences/{seq_id}")).await, 404).await;

    // The server is still healthy.
    assert_eq!(s.get("/healthz").await.status().as_u16(), 200);
    assert_eq!(s.get("/readyz").await.status().as_u16(), 200);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stored_frames_and_mesh_bytes_come_back_as_uploaded() {
    let s = TestServer::start(|_| {}).await;
    let data = cylinder_data(Some(3));
    let glb = rigidity::io::skinned::write_mesh_glb(&data.mesh);
    let mesh = upload_mesh(&s.client, &s.base, &data).await;
    let seq = upload_sequence(&s.client, &s.base, &data.frames).await;

    // The mesh: the same bytes, the same type, the sha256 the listing gives.
    let r = s.get(&format!("/v1/meshes/{mesh}/content")).await;
    assert_eq!(r.status(), 200);
    assert_eq!(content_type(&r), "model/gltf-binary");
    assert_eq!(r.bytes().await.unwrap().as_ref(), glb.as_slice());
    assert_problem(s.get("/v1/meshes/nope/content").await, 404).await;

    // A frame as JSON: its points in upload order, the f32 the store keeps (compared as f32:
    // serde_json's default float parsing may be an ulp off in f64).
    let doc = s.get_json(&format!("/v1/sequences/{seq}/frames/2")).await;
    assert_eq!(doc["index"], json!(2));
    let points = doc["points"].as_array().unwrap();
    assert_eq!(points.len(), data.frames[2].points.len());
    for (p, q) in points.iter().zip(&data.frames[2].points) {
        for (a, b) in p.as_array().unwrap().iter().zip([q.x, q.y, q.z]) {
            assert_eq!(a.as_f64().unwrap() as f32, b as f32);
        }
    }
    // The same frame raw: little-endian f32 x, y, z.
    let r = s
        .client
        .get(s.url(&format!("/v1/sequences/{seq}/frames/2")))
        .header("accept", "application/octet-stream")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(content_type(&r), "application/octet-stream");
    let time: f64 = r.headers()["x-frame-time"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(time, doc["time"].as_f64().unwrap());
    let raw = r.bytes().await.unwrap();
    let expected: Vec<u8> = data.frames[2]
        .points
        .iter()
        .flat_map(|p| [p.x, p.y, p.z])
        .flat_map(|c| (c as f32).to_le_bytes())
        .collect();
    assert_eq!(raw.as_ref(), expected.as_slice());
    // A frame it does not have says how many it has; an unknown sequence is a 404 too.
    let p = assert_problem(s.get(&format!("/v1/sequences/{seq}/frames/3")).await, 404).await;
    assert!(p["detail"].as_str().unwrap().contains("has 3"), "{p}");
    assert_problem(s.get("/v1/sequences/nope/frames/0").await, 404).await;
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_viewer_pages_and_assets_are_served_with_etags() {
    let s = TestServer::start(|_| {}).await;
    for (path, ty) in [
        ("/", "text/html; charset=utf-8"),
        ("/jobs/any-id", "text/html; charset=utf-8"),
        (
            "/assets/vendor/three/three.module.min.js",
            "text/javascript; charset=utf-8",
        ),
        ("/assets/app.css", "text/css; charset=utf-8"),
    ] {
        let r = s.get(path).await;
        assert_eq!(r.status(), 200, "{path}");
        assert_eq!(content_type(&r), ty, "{path}");
        let etag = r.headers()["etag"].to_str().unwrap().to_owned();
        assert!(r.headers().contains_key("cache-control"), "{path}");
        if ty.starts_with("text/html") {
            let csp = r.headers()["content-security-policy"].to_str().unwrap();
            assert!(csp.contains("default-src 'self'"), "{csp}");
        }
        assert!(!r.bytes().await.unwrap().is_empty(), "{path}");
        // Unchanged: 304 with no body.
        let r = s
            .client
            .get(s.url(path))
            .header("if-none-match", &etag)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 304, "{path}");
        assert!(r.bytes().await.unwrap().is_empty(), "{path}");
    }
    assert_problem(s.get("/assets/nope.js").await, 404).await;
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn listings_run_newest_first_on_request() {
    let s = TestServer::start(|_| {}).await;
    let data = cylinder_data(Some(2));
    let mut meshes = Vec::new();
    for _ in 0..3 {
        meshes.push(upload_mesh(&s.client, &s.base, &data).await);
    }
    let ids = |page: &Value| -> Vec<String> {
        page["items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["id"].as_str().unwrap().to_owned())
            .collect()
    };
    let oldest = s.get_json("/v1/meshes").await;
    assert_eq!(ids(&oldest), meshes);
    // Newest first, two pages of two and one: the token goes on in that order.
    let first = s.get_json("/v1/meshes?order=newest&page_size=2").await;
    assert_eq!(ids(&first), vec![meshes[2].clone(), meshes[1].clone()]);
    let token = first["next_page_token"].as_str().unwrap();
    let second = s
        .get_json(&format!(
            "/v1/meshes?order=newest&page_size=2&page_token={token}"
        ))
        .await;
    assert_eq!(ids(&second), vec![meshes[0].clone()]);
    assert!(second["next_page_token"].is_null());
    // The same for jobs (with a status filter) and sequences.
    let seq = upload_sequence(&s.client, &s.base, &data.frames).await;
    let mut jobs = Vec::new();
    for m in &meshes {
        let job = submit(&s.client, &s.base, m, &seq, quick_params()).await;
        jobs.push(job["id"].as_str().unwrap().to_owned());
    }
    assert_eq!(ids(&s.get_json("/v1/jobs").await), jobs);
    let newest = s.get_json("/v1/jobs?order=newest").await;
    let mut expected = jobs.clone();
    expected.reverse();
    assert_eq!(ids(&newest), expected);
    for j in &jobs {
        wait_job(&s.client, &s.base, j, LONG, is_final).await;
    }
    let done = s
        .get_json("/v1/jobs?order=newest&status=succeeded&page_size=1")
        .await;
    assert_eq!(ids(&done), vec![jobs[2].clone()]);
    let seqs = s.get_json("/v1/sequences?order=newest").await;
    assert_eq!(ids(&seqs), vec![seq.clone()]);
    assert_eq!(ids(&s.get_json("/v1/sequences").await), vec![seq]);
    let oldest_done = s.get_json("/v1/jobs?status=succeeded").await;
    assert_eq!(ids(&oldest_done), jobs);
    assert_problem(s.get("/v1/meshes?order=sideways").await, 400).await;
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auto_is_refused_where_the_server_caps_parts_below_its_slots() {
    let s = TestServer::start(|c| c.job_limits.max_clusters = 8).await;
    let data = cylinder_data(None);
    let (c, b) = (&s.client, s.base.as_str());
    let mesh_id = upload_mesh(c, b, &data).await;
    let seq_id = upload_sequence(c, b, &data.frames).await;
    // `auto` learns up to 24 parts; asked for, or left to the default, it is over the cap.
    for params in [json!({"clusters": "auto"}), json!({})] {
        let body = json!({"mesh_id": mesh_id, "sequence_id": seq_id, "params": params});
        let p = assert_problem(s.post_json("/v1/jobs", &body).await, 422).await;
        assert_eq!(
            error_locations(&p),
            vec!["params.clusters".to_string()],
            "{p}"
        );
        assert_eq!(p["limit"], "max_clusters", "{p}");
    }
    let job = submit(
        c,
        b,
        &mesh_id,
        &seq_id,
        json!({"clusters": 8, "surface_spacing": 0}),
    )
    .await;
    assert_eq!(job["params"]["clusters"], 8, "{job}");
    s.shutdown().await;
}
