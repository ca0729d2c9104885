//! Hardening of the service (issue 5): API keys and ownership, the queue cap per key, the
//! wall-clock limit of a job, and a locked or full database answered 503 with
//! `Retry-After` without losing or half-writing anything. Every test runs on both engines
//! (`RIGIDITY_TEST_DATABASE`) but the full store, which caps a SQLite file's pages, and the
//! unreachable store, which stops a PostgreSQL server.

mod common;

use std::time::Duration;

use common::*;
use reqwest::Client;
use rigidity::io::skinned::write_mesh_glb;
use rigidity::service::db::Database;
use serde_json::{Value, json};

const LONG: Duration = Duration::from_secs(60);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keys_guard_v1_and_owners_see_only_their_own() {
    let s = TestServer::start(|c| {
        with_two_keys(c);
        c.protect_metrics = true;
    })
    .await;
    let alice = client_with_key(ALICE.1);
    let bob = client_with_key(BOB.1);
    let wrong = client_with_key("not-a-key-of-this-server");
    let anonymous = Client::new();
    let b = s.base.as_str();

    // Open routes stay open; /metrics is protected here, /openapi.json is not.
    for path in ["/healthz", "/readyz", "/openapi.json"] {
        let r = anonymous.get(s.url(path)).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200, "{path}");
    }
    let r = anonymous.get(s.url("/metrics")).send().await.unwrap();
    assert_problem(r, 401).await;
    let r = alice.get(s.url("/metrics")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);

    // No key, a wrong key, another scheme: 401 with the Bearer challenge.
    let r = anonymous.get(s.url("/v1/meshes")).send().await.unwrap();
    assert_eq!(r.headers()["www-authenticate"], "Bearer realm=\"rigidity\"");
    assert_problem(r, 401).await;
    let r = wrong.get(s.url("/v1/jobs")).send().await.unwrap();
    let challenge = r.headers()["www-authenticate"]
        .to_str()
        .unwrap()
        .to_string();
    assert!(
        challenge.starts_with("Bearer realm=\"rigidity\""),
        "{challenge}"
    );
    assert!(challenge.contains("invalid_token"), "{challenge}");
    let p = assert_problem(r, 401).await;
    assert!(!p["detail"].as_str().unwrap().contains("not-a-key"), "{p}");
    let r = anonymous
        .get(s.url("/v1/meshes"))
        .header("authorization", format!("Basic {}", ALICE.1))
        .send()
        .await
        .unwrap();
    assert_problem(r, 401).await;
    // An upload without a key is refused before its body is looked at.
    let r = anonymous
        .post(s.url("/v1/meshes"))
        .header("content-type", "model/gltf-binary")
        .body(vec![0u8; 1024])
        .send()
        .await
        .unwrap();
    assert_problem(r, 401).await;

    // Alice's resources.
    let data = cylinder_data(Some(3));
    let mesh = upload_mesh(&alice, b, &data).await;
    let seq = upload_sequence(&alice, b, &data.frames).await;
    let job = submit(&alice, b, &mesh, &seq, quick_params()).await;
    let job = job["id"].as_str().unwrap().to_string();
    wait_job(&alice, b, &job, LONG, is_final).await;

    // Bob sees none of them: 404 on each, empty listings.
    for path in [
        format!("/v1/meshes/{mesh}"),
        format!("/v1/sequences/{seq}"),
        format!("/v1/jobs/{job}"),
        format!("/v1/jobs/{job}/result"),
        format!("/v1/jobs/{job}/events"),
        format!("/v1/jobs/{job}/frames/0"),
        format!("/v1/jobs/{job}/skinned.glb"),
    ] {
        let r = bob.get(s.url(&path)).send().await.unwrap();
        assert_problem(r, 404).await;
        let r = alice.get(s.url(&path)).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200, "alice GET {path}");
    }
    for path in ["/v1/meshes", "/v1/sequences", "/v1/jobs"] {
        let mine: Value = json_of(alice.get(s.url(path))).await;
        assert_eq!(mine["items"].as_array().unwrap().len(), 1, "alice {path}");
        let theirs: Value = json_of(bob.get(s.url(path))).await;
        assert_eq!(theirs["items"], json!([]), "bob {path}");
    }
    let r = bob
        .delete(s.url(&format!("/v1/meshes/{mesh}")))
        .send()
        .await
        .unwrap();
    assert_problem(r, 404).await;
    let r = bob
        .post(s.url(&format!("/v1/jobs/{job}/cancel")))
        .send()
        .await
        .unwrap();
    assert_problem(r, 404).await;
    let r = bob
        .post(s.url(&format!("/v1/sequences/{seq}/frames")))
        .json(&json!({"time": 9.0, "points": [[0.0, 0.0, 0.0]]}))
        .send()
        .await
        .unwrap();
    assert_problem(r, 404).await;
    // Bob cannot run a job on Alice's inputs: they are unknown ids to him.
    let r = bob
        .post(s.url("/v1/jobs"))
        .json(&json!({"mesh_id": mesh, "sequence_id": seq}))
        .send()
        .await
        .unwrap();
    let p = assert_problem(r, 422).await;
    assert_eq!(error_locations(&p), vec!["mesh_id".to_string()], "{p}");
    // Alice's mesh survived Bob's delete; the store records her key name as the owner.
    let r = alice
        .get(s.url(&format!("/v1/meshes/{mesh}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let owners = read_owners(&s).await;
    assert_eq!(owners, vec!["alice".to_string()], "owners in the store");
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_can_be_protected_and_metrics_stay_open_by_default() {
    let s = TestServer::start(|c| {
        with_two_keys(c);
        c.protect_openapi = true;
    })
    .await;
    assert_problem(s.get("/openapi.json").await, 401).await;
    let r = client_with_key(BOB.1)
        .get(s.url("/openapi.json"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(s.get("/metrics").await.status().as_u16(), 200);
    assert_eq!(s.get("/healthz").await.status().as_u16(), 200);
    s.shutdown().await;
}

/// Distinct owners of meshes, sequences, jobs and uploads, read from the store.
async fn read_owners(s: &TestServer) -> Vec<String> {
    let sql = "SELECT owner FROM meshes UNION SELECT owner FROM sequences \
               UNION SELECT owner FROM jobs UNION SELECT owner FROM uploads";
    let rows: Vec<(String,)> = read_store(&s.database, sql).await;
    rows.into_iter().map(|(owner,)| owner).collect()
}

async fn read_pool(s: &TestServer) -> sqlx::SqlitePool {
    use sqlx::sqlite::SqliteConnectOptions;
    sqlx::SqlitePool::connect_with(
        SqliteConnectOptions::new()
            .filename(&s.db_path)
            .read_only(true),
    )
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queue_cap_per_key_and_wall_clock_limit() {
    let s = TestServer::start(|c| {
        with_two_keys(c);
        c.job_limits.max_queued_per_key = 2;
        c.job_timeout = Duration::from_millis(1500);
    })
    .await;
    let alice = client_with_key(ALICE.1);
    let bob = client_with_key(BOB.1);
    let b = s.base.as_str();
    let data = cylinder_data(None);
    let mesh = upload_mesh(&alice, b, &data).await;
    let seq = upload_sequence(&alice, b, &data.frames).await;

    // One worker: the first job runs, two wait, the fourth is refused.
    let first = submit(&alice, b, &mesh, &seq, slow_params()).await;
    let first = first["id"].as_str().unwrap().to_string();
    wait_job(&alice, b, &first, LONG, |j| j["status"] == "running").await;
    let mut waiting = Vec::new();
    for _ in 0..2 {
        let j = submit(&alice, b, &mesh, &seq, slow_params()).await;
        waiting.push(j["id"].as_str().unwrap().to_string());
    }
    let r = alice
        .post(s.url("/v1/jobs"))
        .json(&json!({"mesh_id": mesh, "sequence_id": seq}))
        .send()
        .await
        .unwrap();
    assert!(r.headers().contains_key("retry-after"));
    let p = assert_problem(r, 429).await;
    assert_eq!(p["limit"], "max_queued_jobs_per_key", "{p}");
    assert_eq!(p["value"], 2, "{p}");
    // The cap is per key: Bob still gets in.
    let bob_mesh = upload_mesh(&bob, b, &data).await;
    let bob_seq = upload_sequence(&bob, b, &data.frames[..3]).await;
    let quick = submit(&bob, b, &bob_mesh, &bob_seq, quick_params()).await;
    let quick = quick["id"].as_str().unwrap().to_string();
    for id in &waiting {
        let r = alice
            .post(s.url(&format!("/v1/jobs/{id}/cancel")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 200);
    }

    // The running job is stopped by the wall-clock limit and fails, naming it ...
    let failed = wait_job(&alice, b, &first, LONG, is_final).await;
    assert_eq!(failed["status"], "failed", "{failed}");
    let error = &failed["error"];
    assert_eq!(error["type"], "urn:rigidity:problem:job-timeout", "{error}");
    assert!(
        error["detail"]
            .as_str()
            .unwrap()
            .contains("job exceeded the wall-clock limit of 1.5 s"),
        "{error}"
    );
    assert_eq!(error["limit"], "job_timeout_seconds");
    // ... and its worker is free for the next job.
    let done = wait_job(&bob, b, &quick, LONG, is_final).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    s.shutdown().await;
}

/// A lock on the store held from a second connection, as another process would: SQLite's
/// write lock, or on PostgreSQL an `EXCLUSIVE` lock on `uploads` (every upload writes it;
/// plain reads go on).
enum Lock {
    Sqlite(sqlx::pool::PoolConnection<sqlx::Sqlite>),
    Postgres(sqlx::pool::PoolConnection<sqlx::Postgres>),
}

async fn lock_database(s: &TestServer) -> Lock {
    match &s.database {
        Database::Sqlite(path) => {
            use sqlx::sqlite::SqliteConnectOptions;
            let pool = sqlx::SqlitePool::connect_with(SqliteConnectOptions::new().filename(path))
                .await
                .unwrap();
            let mut conn = pool.acquire().await.unwrap();
            sqlx::query("BEGIN EXCLUSIVE")
                .execute(&mut *conn)
                .await
                .unwrap();
            Lock::Sqlite(conn)
        }
        Database::Postgres(url) => {
            let pool = sqlx::PgPool::connect(url).await.unwrap();
            let mut conn = pool.acquire().await.unwrap();
            sqlx::raw_sql("BEGIN; LOCK TABLE uploads IN EXCLUSIVE MODE")
                .execute(&mut *conn)
                .await
                .unwrap();
            Lock::Postgres(conn)
        }
    }
}

impl Lock {
    async fn release(self) {
        match self {
            Lock::Sqlite(mut c) => {
                sqlx::query("ROLLBACK").execute(&mut *c).await.unwrap();
            }
            Lock::Postgres(mut c) => {
                sqlx::query("ROLLBACK").execute(&mut *c).await.unwrap();
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn locked_database_answers_503_then_recovers() {
    let s = TestServer::start(|c| c.busy_timeout = Duration::from_millis(200)).await;
    let (c, b) = (&s.client, s.base.as_str());
    let data = cylinder_data(Some(2));
    let first = upload_mesh(c, b, &data).await;
    let before = s.get_json(&format!("/v1/meshes/{first}")).await;
    let glb = write_mesh_glb(&data.mesh);

    let lock = lock_database(&s).await;
    let r = s.post("/v1/meshes", "model/gltf-binary", glb.clone()).await;
    assert!(r.headers().contains_key("retry-after"), "{:?}", r.headers());
    let p = assert_problem(r, 503).await;
    assert!(p["detail"].as_str().unwrap().contains("busy"), "{p}");
    let r = s
        .post(
            "/v1/sequences",
            "application/json",
            sequence_json("x", &data.frames),
        )
        .await;
    assert_problem(r, 503).await;
    // Reads go on while the lock is held (WAL; PostgreSQL's MVCC).
    let listed = s.get_json("/v1/meshes").await;
    assert_eq!(listed["items"].as_array().unwrap().len(), 1);
    lock.release().await;

    // The same request now succeeds, and the earlier mesh is intact.
    let r = s.post("/v1/meshes", "model/gltf-binary", glb).await;
    assert_eq!(r.status().as_u16(), 201);
    let listed = s.get_json("/v1/meshes").await;
    assert_eq!(listed["items"].as_array().unwrap().len(), 2);
    assert_eq!(s.get_json(&format!("/v1/meshes/{first}")).await, before);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_database_answers_503_and_stays_consistent() {
    if on_postgres() {
        eprintln!("skipped on PostgreSQL: the page cap is SQLite's");
        return;
    }
    // 100 pages of 4 KiB: room for the schema and a few meshes of ~70 KB each.
    let s = TestServer::start(|c| c.database_max_pages = Some(100)).await;
    let data = cylinder_data(Some(2));
    let glb = write_mesh_glb(&data.mesh);
    let mut stored = Vec::new();
    let mut refused = None;
    for i in 0..20 {
        let r = s
            .post(
                &format!("/v1/meshes?name=m{i}"),
                "model/gltf-binary",
                glb.clone(),
            )
            .await;
        if r.status().as_u16() == 201 {
            let m: Value = r.json().await.unwrap();
            stored.push(m);
        } else {
            refused = Some(r);
            break;
        }
    }
    assert!(!stored.is_empty(), "no mesh fit in the capped store");
    let r = refused.expect("the capped store never filled up");
    assert!(r.headers().contains_key("retry-after"));
    let p = assert_problem(r, 503).await;
    assert_eq!(p["type"], "urn:rigidity:problem:storage-full", "{p}");
    // A sequence does not fit either, and the service stays up.
    let big: Vec<_> = cylinder_data(None).frames;
    let r = s
        .post(
            "/v1/sequences",
            "application/json",
            sequence_json("big", &big),
        )
        .await;
    assert_problem(r, 503).await;
    assert_eq!(s.get("/healthz").await.status().as_u16(), 200);
    assert_eq!(s.get("/readyz").await.status().as_u16(), 200);

    // Everything stored before is there, byte for byte; nothing half-written.
    let listed = s.get_json("/v1/meshes").await;
    assert_eq!(listed["items"], json!(stored));
    assert_eq!(s.get_json("/v1/sequences").await["items"], json!([]));
    let pool = read_pool(&s).await;
    let check: String = sqlx::query_scalar("PRAGMA integrity_check")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(check, "ok");
    let uploads: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM uploads")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(uploads as usize, stored.len(), "an orphan upload was kept");
    let bytes: Vec<Vec<u8>> = sqlx::query_scalar("SELECT bytes FROM uploads")
        .fetch_all(&pool)
        .await
        .unwrap();
    assert!(
        bytes.iter().all(|b| *b == glb),
        "a stored upload differs from what was sent"
    );
    pool.close().await;
    s.shutdown().await;
}

/// `scripts/postgres.sh` with `args`; its stdout.
fn postgres_script(args: &[&std::ffi::OsStr]) -> String {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/postgres.sh");
    let out = std::process::Command::new(script)
        .args(args)
        .output()
        .expect("run scripts/postgres.sh");
    assert!(out.status.success(), "{out:?}");
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unreachable_postgres_answers_503_then_recovers() {
    if !on_postgres() {
        eprintln!(
            "skipped: needs PostgreSQL (RIGIDITY_TEST_DATABASE), to stop a server of its own"
        );
        return;
    }
    // A server of this test's own, so that stopping it disturbs no other test.
    let dir = tempfile::tempdir().unwrap();
    let pg = dir.path().join("pg");
    let url = postgres_script(&["start".as_ref(), pg.as_os_str()]);
    let s = TestServer::start(|c| {
        c.database = Database::Postgres(url.clone());
        c.busy_timeout = Duration::from_millis(200);
    })
    .await;
    let (c, b) = (&s.client, s.base.as_str());
    let data = cylinder_data(Some(2));
    let first = upload_mesh(c, b, &data).await;
    let before = s.get_json(&format!("/v1/meshes/{first}")).await;
    let glb = write_mesh_glb(&data.mesh);

    postgres_script(&["stop".as_ref(), pg.as_os_str()]);
    let r = s.post("/v1/meshes", "model/gltf-binary", glb.clone()).await;
    assert!(r.headers().contains_key("retry-after"), "{:?}", r.headers());
    assert_problem(r, 503).await;
    assert_problem(s.get(&format!("/v1/meshes/{first}")).await, 503).await;
    assert_eq!(s.get("/readyz").await.status().as_u16(), 503);
    assert_eq!(s.get("/healthz").await.status().as_u16(), 200);

    // The same server again: requests succeed, and what was stored before is intact.
    assert_eq!(
        postgres_script(&["start".as_ref(), pg.as_os_str()]),
        url,
        "restarted on its port"
    );
    let r = s.post("/v1/meshes", "model/gltf-binary", glb).await;
    assert_eq!(r.status().as_u16(), 201);
    assert_eq!(s.get_json(&format!("/v1/meshes/{first}")).await, before);
    assert_eq!(s.get("/readyz").await.status().as_u16(), 200);
    s.shutdown().await;
    postgres_script(&["stop".as_ref(), pg.as_os_str()]);
}
