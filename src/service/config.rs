//! `rigidity serve` options (flags and environment variables) and the server configuration.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Parser;

use super::auth::{ApiKeys, SecretText};
use super::db::Database;
use crate::io::Limits;

const MIB: usize = 1024 * 1024;

/// Default upload limit of any request: 256 MiB, for a whole capture session in one request.
pub const DEFAULT_MAX_BODY_BYTES: usize = 256 * MIB;
/// Default body limit of `POST /v1/meshes`.
pub const DEFAULT_MAX_MESH_BYTES: usize = 64 * MIB;
/// Default body limit of `POST /v1/sequences`.
pub const DEFAULT_MAX_SEQUENCE_BYTES: usize = 256 * MIB;
/// Default body limit of `POST /v1/sequences/{id}/frames` (one frame).
pub const DEFAULT_MAX_FRAME_BYTES: usize = 16 * MIB;
/// Default body limit of `POST /v1/jobs`.
pub const DEFAULT_MAX_JOB_BYTES: usize = 64 * 1024;
/// Default cap on `params.clusters`.
pub const DEFAULT_MAX_CLUSTERS: usize = 64;
/// Default cap on `params.max_iterations`.
pub const DEFAULT_MAX_ITERATIONS: usize = 1000;
/// Default cap on `params.window`.
pub const DEFAULT_MAX_WINDOW: usize = 10;
/// Default cap on `params.restarts`: the solver's own.
pub const DEFAULT_MAX_RESTARTS: usize = crate::solver::MAX_RESTARTS;
/// Default cap on the queued jobs of one API key.
pub const DEFAULT_MAX_QUEUED_JOBS_PER_KEY: usize = 100;
/// Default cap on a resource name, in characters.
pub const DEFAULT_MAX_NAME_CHARS: usize = 200;
/// Default wall-clock limit of one job run, in seconds.
pub const DEFAULT_JOB_TIMEOUT_SECONDS: u64 = 3600;
/// Default SQLite busy timeout, in milliseconds.
pub const DEFAULT_BUSY_TIMEOUT_MS: u64 = 5000;

/// Options of `rigidity serve`; each flag is also an environment variable.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct ServeArgs {
    /// Address to listen on (`127.0.0.1:0` picks a free port).
    #[arg(long, env = "RIGIDITY_BIND", default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// The store: a SQLite file (created if missing; also `sqlite:PATH`), or a PostgreSQL
    /// URL (`postgres://user:password@host:port/database`, the database must exist) that
    /// several service processes share.
    #[arg(long, env = "RIGIDITY_DATABASE", default_value = "rigidity.sqlite3")]
    pub database: Database,
    /// What this process does: `all` (the API and workers), `api` (uploads, results and
    /// events; no solving) or `worker` (claims and solves jobs; serves only `/healthz`,
    /// `/readyz` and `/metrics`). `api` and `worker` need a shared PostgreSQL store.
    #[arg(long, env = "RIGIDITY_ROLE", value_enum, default_value_t = Role::All)]
    pub role: Role,
    /// Worker tasks, each running one job at a time. Default: one per two cores, at least 1.
    #[arg(long, env = "RIGIDITY_WORKERS")]
    pub workers: Option<usize>,
    /// Threads of the solver's rayon pool, shared by all workers. Default: the cores.
    #[arg(long, env = "RIGIDITY_THREADS")]
    pub threads: Option<usize>,
    /// Largest request body accepted on any route, in bytes (the per-route limits below
    /// apply within it).
    #[arg(long, env = "RIGIDITY_MAX_BODY_BYTES", default_value_t = DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,
    /// Largest body of `POST /v1/meshes`, in bytes.
    #[arg(long, env = "RIGIDITY_MAX_MESH_BYTES", default_value_t = DEFAULT_MAX_MESH_BYTES)]
    pub max_mesh_bytes: usize,
    /// Largest body of `POST /v1/sequences`, in bytes.
    #[arg(long, env = "RIGIDITY_MAX_SEQUENCE_BYTES", default_value_t = DEFAULT_MAX_SEQUENCE_BYTES)]
    pub max_sequence_bytes: usize,
    /// Largest body of `POST /v1/sequences/{id}/frames` (one frame), in bytes.
    #[arg(long, env = "RIGIDITY_MAX_FRAME_BYTES", default_value_t = DEFAULT_MAX_FRAME_BYTES)]
    pub max_frame_bytes: usize,
    /// Largest body of `POST /v1/jobs`, in bytes.
    #[arg(long, env = "RIGIDITY_MAX_JOB_BYTES", default_value_t = DEFAULT_MAX_JOB_BYTES)]
    pub max_job_bytes: usize,
    /// Vertices per reference mesh.
    #[arg(long, env = "RIGIDITY_MAX_VERTICES", default_value_t = Limits::default().max_vertices)]
    pub max_vertices: usize,
    /// Points per observation frame.
    #[arg(long, env = "RIGIDITY_MAX_POINTS_PER_FRAME", default_value_t = Limits::default().max_points_per_frame)]
    pub max_points_per_frame: usize,
    /// Frames per sequence (whole uploads and frames appended one by one).
    #[arg(long, env = "RIGIDITY_MAX_FRAMES", default_value_t = Limits::default().max_frames)]
    pub max_frames: usize,
    /// Largest `params.clusters` of a job.
    #[arg(long, env = "RIGIDITY_MAX_CLUSTERS", default_value_t = DEFAULT_MAX_CLUSTERS)]
    pub max_clusters: usize,
    /// Largest `params.max_iterations` of a job.
    #[arg(long, env = "RIGIDITY_MAX_ITERATIONS", default_value_t = DEFAULT_MAX_ITERATIONS)]
    pub max_iterations: usize,
    /// Largest `params.window` of a job.
    #[arg(long, env = "RIGIDITY_MAX_WINDOW", default_value_t = DEFAULT_MAX_WINDOW)]
    pub max_window: usize,
    /// Largest `params.restarts` of a job (each restart is a whole solve).
    #[arg(long, env = "RIGIDITY_MAX_RESTARTS", default_value_t = DEFAULT_MAX_RESTARTS)]
    pub max_restarts: usize,
    /// Queued jobs one API key may have at once; more is answered 429.
    #[arg(long, env = "RIGIDITY_MAX_QUEUED_JOBS_PER_KEY", default_value_t = DEFAULT_MAX_QUEUED_JOBS_PER_KEY)]
    pub max_queued_jobs_per_key: usize,
    /// Longest resource name (`?name=`, a sequence's `name`), in characters.
    #[arg(long, env = "RIGIDITY_MAX_NAME_CHARS", default_value_t = DEFAULT_MAX_NAME_CHARS)]
    pub max_name_chars: usize,
    /// Wall-clock limit of one job run, in seconds: a job over it fails and frees its worker.
    #[arg(long, env = "RIGIDITY_JOB_TIMEOUT_SECONDS", default_value_t = DEFAULT_JOB_TIMEOUT_SECONDS)]
    pub job_timeout_seconds: u64,
    /// How long a write waits for SQLite's lock before the request is answered 503, in ms.
    #[arg(long, env = "RIGIDITY_BUSY_TIMEOUT_MS", default_value_t = DEFAULT_BUSY_TIMEOUT_MS)]
    pub busy_timeout_ms: u64,
    /// Hard cap on the database size, in pages of 4 KiB (SQLite `max_page_count`); writes
    /// beyond it are answered 503 as on a full disk. Default: no cap.
    #[arg(long, env = "RIGIDITY_DATABASE_MAX_PAGES")]
    pub database_max_pages: Option<u32>,
    /// File of API keys: one `name:secret` per line; blank lines and `#` comments ignored.
    #[arg(long, env = "RIGIDITY_API_KEYS_FILE")]
    pub api_keys_file: Option<PathBuf>,
    /// API keys inline: `name:secret` entries separated by newlines or commas. Prefer the
    /// environment variable or the file: a command-line flag is visible in `ps`.
    #[arg(long, env = "RIGIDITY_API_KEYS", hide_env_values = true)]
    pub api_keys: Option<SecretText>,
    /// Require an API key for `/metrics` too (when keys are configured).
    #[arg(long, env = "RIGIDITY_PROTECT_METRICS")]
    pub protect_metrics: bool,
    /// Require an API key for `/openapi.json` too (when keys are configured).
    #[arg(long, env = "RIGIDITY_PROTECT_OPENAPI")]
    pub protect_openapi: bool,
    /// Seconds a worker's lease on a job lasts without a heartbeat.
    #[arg(long, env = "RIGIDITY_LEASE_SECONDS", default_value_t = 30.0)]
    pub lease_seconds: f64,
    /// Claims of a job before it fails for good (its worker died each time).
    #[arg(long, env = "RIGIDITY_MAX_ATTEMPTS", default_value_t = 3)]
    pub max_attempts: u32,
    /// Log filter (`tracing` env-filter syntax), e.g. `info` or `rigidity=debug`.
    #[arg(long, env = "RIGIDITY_LOG", default_value = "info")]
    pub log: String,
}

#[derive(Parser, Debug)]
struct EnvOnly {
    #[command(flatten)]
    args: ServeArgs,
}

impl ServeArgs {
    /// The options from the environment variables alone (plain `rigidity`).
    pub fn from_env() -> Self {
        EnvOnly::parse_from(["rigidity"]).args
    }
}

/// What a service process does.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Role {
    /// The API and the workers.
    #[default]
    All,
    /// The API only: uploads, jobs, results, events.
    Api,
    /// The workers only, with health and metrics.
    Worker,
}

impl Role {
    /// Its name in flags and metrics.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::All => "all",
            Self::Api => "api",
            Self::Worker => "worker",
        }
    }

    /// Whether it serves the API.
    pub fn serves_api(self) -> bool {
        self != Self::Worker
    }

    /// Whether it runs workers.
    pub fn runs_workers(self) -> bool {
        self != Self::Api
    }
}

/// Everything the server needs to run.
#[derive(Debug, Clone)]
pub struct Config {
    /// Address to listen on.
    pub bind: SocketAddr,
    /// The store: a SQLite file or a PostgreSQL URL.
    pub database: Database,
    /// What this process does.
    pub role: Role,
    /// Worker tasks.
    pub workers: usize,
    /// Threads of the solver pool.
    pub threads: usize,
    /// Largest request body on any route, in bytes.
    pub max_body_bytes: usize,
    /// Body limits per route.
    pub body_limits: BodyLimits,
    /// Caps on job parameters and the queue.
    pub job_limits: JobLimits,
    /// Longest resource name, in characters.
    pub max_name_chars: usize,
    /// Wall-clock limit of one job run.
    pub job_timeout: Duration,
    /// SQLite busy timeout: how long a write waits for the lock.
    pub busy_timeout: Duration,
    /// SQLite `max_page_count` of the write connection, if capped.
    pub database_max_pages: Option<u32>,
    /// The API keys (none: an open service).
    pub api_keys: ApiKeys,
    /// Whether `/metrics` needs a key.
    pub protect_metrics: bool,
    /// Whether `/openapi.json` needs a key.
    pub protect_openapi: bool,
    /// Lease of a claimed job without heartbeat.
    pub lease: Duration,
    /// Claims before a job fails for good.
    pub max_attempts: u32,
    /// Input caps passed to the readers.
    pub limits: Limits,
    /// Least time between two progress writes of one job.
    pub progress_interval: Duration,
    /// How often an idle worker looks for work when not woken.
    pub poll_interval: Duration,
}

/// Body limits per route, in bytes (each within [`Config::max_body_bytes`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BodyLimits {
    /// `POST /v1/meshes`.
    pub mesh: usize,
    /// `POST /v1/sequences`.
    pub sequence: usize,
    /// `POST /v1/sequences/{id}/frames`.
    pub frame: usize,
    /// `POST /v1/jobs`.
    pub job: usize,
}

impl Default for BodyLimits {
    fn default() -> Self {
        Self {
            mesh: DEFAULT_MAX_MESH_BYTES,
            sequence: DEFAULT_MAX_SEQUENCE_BYTES,
            frame: DEFAULT_MAX_FRAME_BYTES,
            job: DEFAULT_MAX_JOB_BYTES,
        }
    }
}

/// Caps on what one job may ask for, and on the queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JobLimits {
    /// Largest `params.clusters`.
    pub max_clusters: usize,
    /// Largest `params.max_iterations`.
    pub max_iterations: usize,
    /// Largest `params.window`.
    pub max_window: usize,
    /// Largest `params.restarts`.
    pub max_restarts: usize,
    /// Queued jobs per API key.
    pub max_queued_per_key: usize,
}

impl Default for JobLimits {
    fn default() -> Self {
        Self {
            max_clusters: DEFAULT_MAX_CLUSTERS,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            max_window: DEFAULT_MAX_WINDOW,
            max_restarts: DEFAULT_MAX_RESTARTS,
            max_queued_per_key: DEFAULT_MAX_QUEUED_JOBS_PER_KEY,
        }
    }
}

fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl Config {
    /// Defaults for a store: `127.0.0.1:0`, workers and threads from the cores.
    pub fn new(database: impl Into<Database>) -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            database: database.into(),
            role: Role::All,
            workers: (cores() / 2).max(1),
            threads: cores(),
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            body_limits: BodyLimits::default(),
            job_limits: JobLimits::default(),
            max_name_chars: DEFAULT_MAX_NAME_CHARS,
            job_timeout: Duration::from_secs(DEFAULT_JOB_TIMEOUT_SECONDS),
            busy_timeout: Duration::from_millis(DEFAULT_BUSY_TIMEOUT_MS),
            database_max_pages: None,
            api_keys: ApiKeys::none(),
            protect_metrics: false,
            protect_openapi: false,
            lease: Duration::from_secs(30),
            max_attempts: 3,
            limits: Limits::default(),
            progress_interval: Duration::from_millis(250),
            poll_interval: Duration::from_millis(500),
        }
    }
}

impl TryFrom<&ServeArgs> for Config {
    type Error = anyhow::Error;

    fn try_from(a: &ServeArgs) -> anyhow::Result<Self> {
        let mut c = Config::new(a.database.clone());
        c.bind = a.bind;
        if a.role != Role::All && a.database.engine() != super::db::Engine::Postgres {
            bail!(
                "--role {} needs a store the other processes share: a PostgreSQL URL in \
                 --database (a SQLite file belongs to one process)",
                a.role.as_str()
            );
        }
        c.role = a.role;
        if let Some(w) = a.workers {
            if w == 0 {
                bail!("--workers must be at least 1");
            }
            c.workers = w;
        }
        if let Some(t) = a.threads {
            if t == 0 {
                bail!("--threads must be at least 1");
            }
            c.threads = t;
        }
        if a.max_body_bytes == 0 {
            bail!("--max-body-bytes must be positive");
        }
        c.max_body_bytes = a.max_body_bytes;
        if !(a.lease_seconds.is_finite() && a.lease_seconds >= 1.0) {
            bail!(
                "--lease-seconds must be at least 1, got {}",
                a.lease_seconds
            );
        }
        c.lease = Duration::try_from_secs_f64(a.lease_seconds)
            .with_context(|| format!("--lease-seconds {}", a.lease_seconds))?;
        if a.max_attempts == 0 {
            bail!("--max-attempts must be at least 1");
        }
        c.max_attempts = a.max_attempts;
        let positive = [
            ("--max-mesh-bytes", a.max_mesh_bytes),
            ("--max-sequence-bytes", a.max_sequence_bytes),
            ("--max-frame-bytes", a.max_frame_bytes),
            ("--max-job-bytes", a.max_job_bytes),
            ("--max-vertices", a.max_vertices),
            ("--max-points-per-frame", a.max_points_per_frame),
            ("--max-frames", a.max_frames),
            ("--max-clusters", a.max_clusters),
            ("--max-iterations", a.max_iterations),
            ("--max-window", a.max_window),
            ("--max-restarts", a.max_restarts),
            ("--max-queued-jobs-per-key", a.max_queued_jobs_per_key),
            ("--max-name-chars", a.max_name_chars),
        ];
        if let Some((flag, _)) = positive.iter().find(|(_, v)| *v == 0) {
            bail!("{flag} must be at least 1");
        }
        c.body_limits = BodyLimits {
            mesh: a.max_mesh_bytes,
            sequence: a.max_sequence_bytes,
            frame: a.max_frame_bytes,
            job: a.max_job_bytes,
        };
        c.limits = Limits {
            max_vertices: a.max_vertices,
            max_points_per_frame: a.max_points_per_frame,
            max_frames: a.max_frames,
        };
        c.job_limits = JobLimits {
            max_clusters: a.max_clusters,
            max_iterations: a.max_iterations,
            max_window: a.max_window,
            max_restarts: a.max_restarts,
            max_queued_per_key: a.max_queued_jobs_per_key,
        };
        c.max_name_chars = a.max_name_chars;
        if a.job_timeout_seconds == 0 {
            bail!("--job-timeout-seconds must be at least 1");
        }
        c.job_timeout = Duration::from_secs(a.job_timeout_seconds);
        c.busy_timeout = Duration::from_millis(a.busy_timeout_ms);
        if a.database_max_pages == Some(0) {
            bail!("--database-max-pages must be at least 1");
        }
        c.database_max_pages = a.database_max_pages;
        let mut keys = ApiKeys::none();
        if let Some(path) = &a.api_keys_file {
            keys.add_file(path)?;
        }
        if let Some(text) = &a.api_keys {
            keys.add_text(&text.0, "RIGIDITY_API_KEYS", true)?;
        }
        c.api_keys = keys;
        c.protect_metrics = a.protect_metrics;
        c.protect_openapi = a.protect_openapi;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::db::Engine;

    fn parse(args: &[&str]) -> anyhow::Result<Config> {
        let mut argv = vec!["rigidity"];
        argv.extend_from_slice(args);
        let parsed = EnvOnly::try_parse_from(argv)?;
        Config::try_from(&parsed.args)
    }

    #[test]
    fn roles_other_than_all_need_postgres() {
        let c = parse(&[]).unwrap();
        assert_eq!((c.role, c.database.engine()), (Role::All, Engine::Sqlite));
        let e = parse(&["--role", "worker"]).unwrap_err().to_string();
        assert!(
            e.contains("--role worker needs") && e.contains("PostgreSQL"),
            "{e}"
        );
        let c = parse(&["--role", "api", "--database", "postgres://u@h:5432/d"]).unwrap();
        assert_eq!((c.role, c.database.engine()), (Role::Api, Engine::Postgres));
        assert!(parse(&["--role", "nobody"]).is_err());
    }

    #[test]
    fn defaults_are_the_documented_caps() {
        let c = parse(&[]).unwrap();
        assert_eq!(c.body_limits, BodyLimits::default());
        assert_eq!(c.body_limits.mesh, 64 * MIB);
        assert_eq!(c.body_limits.job, 64 * 1024);
        assert_eq!(c.job_limits, JobLimits::default());
        assert_eq!(c.limits, Limits::default());
        assert_eq!(c.max_name_chars, 200);
        assert_eq!(c.job_timeout, Duration::from_secs(3600));
        assert_eq!(c.busy_timeout, Duration::from_secs(5));
        assert!(!c.api_keys.is_enabled());
        assert!(!c.protect_metrics && !c.protect_openapi);
    }

    #[test]
    fn flags_set_the_caps() {
        let c = parse(&[
            "--max-points-per-frame",
            "7",
            "--max-clusters",
            "8",
            "--job-timeout-seconds",
            "9",
            "--database-max-pages",
            "100",
            "--protect-metrics",
        ])
        .unwrap();
        assert_eq!(c.limits.max_points_per_frame, 7);
        assert_eq!(c.job_limits.max_clusters, 8);
        assert_eq!(c.job_timeout, Duration::from_secs(9));
        assert_eq!(c.database_max_pages, Some(100));
        assert!(c.protect_metrics);
        let e = parse(&["--max-window", "0"]).unwrap_err();
        assert!(e.to_string().contains("--max-window"), "{e}");
    }

    #[test]
    fn keys_from_a_file_and_inline() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys");
        std::fs::write(
            &path,
            "# studio\nalice:aaaaaaaaaaaaaaaaaaaa\n\nbob:bbbbbbbbbbbbbbbbbbbb\n",
        )
        .unwrap();
        let file = path.to_str().unwrap();
        let c = parse(&[
            "--api-keys-file",
            file,
            "--api-keys",
            "carol:cccccccccccccccc",
        ])
        .unwrap();
        let names: Vec<&str> = c.api_keys.names().collect();
        assert_eq!(names, ["alice", "bob", "carol"]);
        assert!(
            !format!("{c:?}").contains("aaaaaaaa"),
            "Debug shows a secret"
        );

        std::fs::write(&path, "alice:aaaaaaaaaaaaaaaaaaaa\n\nbroken line\n").unwrap();
        let e = format!("{:#}", parse(&["--api-keys-file", file]).unwrap_err());
        assert!(e.contains("line 3"), "{e}");
        assert!(!e.contains("aaaaaaaa"), "{e}");
    }
}
