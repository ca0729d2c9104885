//! Shared helpers of the service tests: a real server on 127.0.0.1:0 with a temporary
//! store, an HTTP client, the synthetic cylinder as uploads, and problem+json checks.
//!
//! The store is a SQLite file in a temporary directory, or, when `RIGIDITY_TEST_DATABASE`
//! names a PostgreSQL server (`postgres://user@host:port/db`, as `scripts/postgres.sh`
//! prints), a fresh database on it for each server. `.ci/run` runs the service tests both
//! ways.

#![allow(dead_code)]

#[path = "../support/validator_tool.rs"]
mod validator_tool;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use reqwest::{Client, Response, StatusCode};
use rigidity::geometry::Frame;
use rigidity::io::frames::{Sequence, write_sequence_json};
use rigidity::io::skinned::write_mesh_glb;
use rigidity::service::db::Database;
use rigidity::service::{Config, RunningServer};
use rigidity::synth::{SynthOptions, SynthSequence, cylinder};
use serde_json::{Value, json};

/// A server started in this process.
pub struct TestServer {
    pub server: RunningServer,
    pub client: Client,
    pub base: String,
    /// Where a SQLite store's file is (or would be: with PostgreSQL, the temporary
    /// directory still exists and holds nothing).
    pub db_path: PathBuf,
    /// The store the server runs on.
    pub database: Database,
    _dir: tempfile::TempDir,
}

/// The PostgreSQL server the tests run on, if `RIGIDITY_TEST_DATABASE` names one.
pub fn postgres_server() -> Option<String> {
    std::env::var("RIGIDITY_TEST_DATABASE")
        .ok()
        .filter(|u| u.starts_with("postgres://") || u.starts_with("postgresql://"))
}

/// Whether the tests run on PostgreSQL.
pub fn on_postgres() -> bool {
    postgres_server().is_some()
}

/// A store for one test server: a fresh database on the PostgreSQL server of
/// `RIGIDITY_TEST_DATABASE`, or else the SQLite file `sqlite_file`.
pub async fn test_database(sqlite_file: &Path) -> Database {
    let Some(server) = postgres_server() else {
        return Database::Sqlite(sqlite_file.to_path_buf());
    };
    use sqlx::Connection;
    let name = format!("rigidity_test_{}", uuid::Uuid::new_v4().simple());
    let mut admin = sqlx::PgConnection::connect(&server)
        .await
        .expect("connect to the test PostgreSQL server");
    sqlx::query(&format!("CREATE DATABASE {name}"))
        .execute(&mut admin)
        .await
        .expect("create a test database");
    admin.close().await.ok();
    // The server's URL with the new database as its path (any query string kept).
    let (base, query) = server.split_once('?').unwrap_or((&server, ""));
    let scheme_end = base.find("://").map_or(0, |i| i + 3);
    let host_end = base[scheme_end..]
        .find('/')
        .map_or(base.len(), |i| scheme_end + i);
    let mut url = format!("{}/{name}", &base[..host_end]);
    if !query.is_empty() {
        url = format!("{url}?{query}");
    }
    Database::Postgres(url)
}

impl TestServer {
    /// Starts a server with 1 worker, 2 solver threads and `adjust` applied.
    pub async fn start(adjust: impl FnOnce(&mut Config)) -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let db_path = dir.path().join("test.sqlite3");
        let database = test_database(&db_path).await;
        let mut config = Config::new(database);
        config.workers = 1;
        config.threads = 2;
        config.progress_interval = Duration::from_millis(100);
        config.poll_interval = Duration::from_millis(100);
        adjust(&mut config);
        let database = config.database.clone();
        let server = rigidity::service::start(config)
            .await
            .expect("server starts");
        let base = server.url();
        Self {
            server,
            client: Client::new(),
            base,
            db_path,
            database,
            _dir: dir,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub async fn get(&self, path: &str) -> Response {
        self.client.get(self.url(path)).send().await.expect("GET")
    }

    pub async fn get_json(&self, path: &str) -> Value {
        let r = self.get(path).await;
        assert_eq!(r.status(), StatusCode::OK, "GET {path}");
        r.json().await.expect("JSON body")
    }

    pub async fn post(&self, path: &str, content_type: &str, body: Vec<u8>) -> Response {
        self.client
            .post(self.url(path))
            .header("content-type", content_type)
            .body(body)
            .send()
            .await
            .expect("POST")
    }

    pub async fn post_json(&self, path: &str, body: &Value) -> Response {
        self.post(path, "application/json", body.to_string().into_bytes())
            .await
    }

    pub async fn shutdown(self) {
        self.server.shutdown().await.expect("clean shutdown");
    }
}

/// A client that sends `Authorization: Bearer <secret>` with every request.
pub fn client_with_key(secret: &str) -> Client {
    let mut headers = reqwest::header::HeaderMap::new();
    let value = reqwest::header::HeaderValue::from_str(&format!("Bearer {secret}"))
        .expect("a header-safe secret");
    headers.insert(reqwest::header::AUTHORIZATION, value);
    Client::builder()
        .default_headers(headers)
        .build()
        .expect("HTTP client")
}

/// Two API keys for the access-control tests: `(name, secret)`.
pub const ALICE: (&str, &str) = ("alice", "alice-secret-0123456789");
/// The second key.
pub const BOB: (&str, &str) = ("bob", "bob-secret-9876543210abc");

/// Configures the keys [`ALICE`] and [`BOB`].
pub fn with_two_keys(c: &mut Config) {
    c.api_keys.add(ALICE.0, ALICE.1).expect("key alice");
    c.api_keys.add(BOB.0, BOB.1).expect("key bob");
}

/// A client-side view of any server (in-process or a child process).
pub struct Api<'a> {
    pub client: &'a Client,
    pub base: &'a str,
}

/// The cylinder of the synthetic data set, its first `frames` frames.
pub fn cylinder_data(frames: Option<usize>) -> SynthSequence {
    let mut s = cylinder(&SynthOptions {
        seed: 1,
        ..SynthOptions::default()
    });
    if let Some(n) = frames {
        s.frames.truncate(n);
    }
    s
}

/// The JSON sequence document of frames.
pub fn sequence_json(name: &str, frames: &[Frame]) -> Vec<u8> {
    write_sequence_json(&Sequence {
        name: Some(name.to_string()),
        frames: frames.to_vec(),
    })
}

/// Uploads the cylinder mesh (GLB); returns its id.
pub async fn upload_mesh(client: &Client, base: &str, data: &SynthSequence) -> String {
    let r = client
        .post(format!("{base}/v1/meshes?name=cylinder"))
        .header("content-type", "model/gltf-binary")
        .body(write_mesh_glb(&data.mesh))
        .send()
        .await
        .expect("POST mesh");
    let status = r.status();
    let body: Value = r.json().await.expect("JSON");
    assert_eq!(status, StatusCode::CREATED, "mesh upload: {body}");
    body["id"].as_str().expect("id").to_string()
}

/// Uploads the frames as one JSON sequence; returns its id.
pub async fn upload_sequence(client: &Client, base: &str, frames: &[Frame]) -> String {
    let r = client
        .post(format!("{base}/v1/sequences"))
        .header("content-type", "application/json")
        .body(sequence_json("cylinder", frames))
        .send()
        .await
        .expect("POST sequence");
    let status = r.status();
    let body: Value = r.json().await.expect("JSON");
    assert_eq!(status, StatusCode::CREATED, "sequence upload: {body}");
    body["id"].as_str().expect("id").to_string()
}

/// Submits a job; returns its document.
pub async fn submit(client: &Client, base: &str, mesh: &str, seq: &str, params: Value) -> Value {
    let r = client
        .post(format!("{base}/v1/jobs"))
        .json(&json!({"mesh_id": mesh, "sequence_id": seq, "params": params}))
        .send()
        .await
        .expect("POST job");
    let status = r.status();
    let body: Value = r.json().await.expect("JSON");
    assert_eq!(status, StatusCode::ACCEPTED, "job submission: {body}");
    body
}

/// Small, fast parameters for the cylinder.
pub fn quick_params() -> Value {
    json!({"clusters": 3, "window": 1, "max_iterations": 5, "seed": 1})
}

/// Parameters that keep the solver busy for many seconds (no convergence stop).
pub fn slow_params() -> Value {
    json!({"clusters": 3, "window": 3, "max_iterations": 100, "tolerance": 0.0, "seed": 1})
}

/// Polls a job until `done(job)` holds; panics after `timeout`.
pub async fn wait_job(
    client: &Client,
    base: &str,
    id: &str,
    timeout: Duration,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let start = Instant::now();
    loop {
        let job: Value = client
            .get(format!("{base}/v1/jobs/{id}"))
            .send()
            .await
            .expect("GET job")
            .json()
            .await
            .expect("JSON");
        if done(&job) {
            return job;
        }
        assert!(
            start.elapsed() < timeout,
            "job {id} did not reach the awaited state within {timeout:?}: {job}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Whether a job is in a final status.
pub fn is_final(job: &Value) -> bool {
    matches!(
        job["status"].as_str(),
        Some("succeeded" | "failed" | "cancelled")
    )
}

/// The answer's `Content-Type` (empty when absent or not text).
pub fn content_type(r: &Response) -> String {
    r.headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or_default()
        .to_string()
}

/// Asserts an RFC 9457 answer of `status`; returns its body.
pub async fn assert_problem(r: Response, status: u16) -> Value {
    assert_eq!(r.status().as_u16(), status, "status of {}", r.url());
    let ct = content_type(&r);
    assert_eq!(ct, "application/problem+json", "content type");
    let body: Value = r.json().await.expect("problem JSON");
    assert_eq!(body["status"], status, "{body}");
    for field in ["type", "title", "detail"] {
        assert!(body[field].is_string(), "problem without `{field}`: {body}");
    }
    body
}

/// The `location` of every `errors` entry.
pub fn error_locations(problem: &Value) -> Vec<String> {
    problem["errors"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|e| e["location"].as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

/// Sends a request and parses its body as JSON (for clients other than a
/// [`TestServer`]'s own, e.g. with another API key or after a restart).
pub async fn json_of(request: reqwest::RequestBuilder) -> Value {
    request
        .send()
        .await
        .expect("request sent")
        .json()
        .await
        .expect("JSON body")
}

/// Runs the Khronos validator on a GLB; panics with its report when it is not clean.
pub fn assert_valid_glb(name: &str, bytes: &[u8]) {
    let tool = validator_tool::validator_dir();
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join(name);
    std::fs::write(&path, bytes).expect("write GLB");
    let out = std::process::Command::new("node")
        .arg(tool.join("validate.mjs"))
        .arg(&path)
        .output()
        .expect("run node");
    assert!(
        out.status.success(),
        "the validator refused {name}:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Rows of `sql` read straight from the store, past the service (on either engine).
pub async fn read_store<T>(database: &Database, sql: &str) -> Vec<T>
where
    T: for<'r> sqlx::FromRow<'r, sqlx::sqlite::SqliteRow>
        + for<'r> sqlx::FromRow<'r, sqlx::postgres::PgRow>
        + Send
        + Unpin,
{
    match database {
        Database::Sqlite(path) => {
            use sqlx::sqlite::SqliteConnectOptions;
            let pool = sqlx::SqlitePool::connect_with(
                SqliteConnectOptions::new().filename(path).read_only(true),
            )
            .await
            .expect("open the database");
            let rows = sqlx::query_as(sql).fetch_all(&pool).await.expect(sql);
            pool.close().await;
            rows
        }
        Database::Postgres(url) => {
            let pool = sqlx::PgPool::connect(url).await.expect("connect");
            let rows = sqlx::query_as(sql).fetch_all(&pool).await.expect(sql);
            pool.close().await;
            rows
        }
    }
}

/// Counts rows of `solver_runs` per job, read straight from the store.
pub async fn solver_runs_per_job(database: &Database) -> Vec<(String, i64)> {
    read_store(
        database,
        "SELECT job_id, COUNT(*) FROM solver_runs GROUP BY job_id ORDER BY job_id",
    )
    .await
}

/// Starts `rigidity serve --bind 127.0.0.1:0` with `args` as a child process (logging
/// warnings to this stderr); returns it and its base URL, read from its first line.
pub fn spawn_serve(args: &[&str]) -> (std::process::Child, String) {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let mut child = Command::new(env!("CARGO_BIN_EXE_rigidity"))
        .args(["serve", "--bind", "127.0.0.1:0"])
        .args(args)
        .env("RIGIDITY_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn rigidity serve");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("read the listening line");
    let base = line
        .trim()
        .strip_prefix("listening on ")
        .unwrap_or_else(|| panic!("unexpected first line: {line:?}"))
        .to_string();
    (child, base)
}
