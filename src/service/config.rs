//! `rigidity serve` options (flags and environment variables) and the server configuration.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Parser;

use crate::io::Limits;

/// Default upload limit: 256 MiB, for a whole capture session in one request.
pub const DEFAULT_MAX_BODY_BYTES: usize = 256 * 1024 * 1024;

/// Options of `rigidity serve`; each flag is also an environment variable.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct ServeArgs {
    /// Address to listen on (`127.0.0.1:0` picks a free port).
    #[arg(long, env = "RIGIDITY_BIND", default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// SQLite database file, created if missing.
    #[arg(long, env = "RIGIDITY_DATABASE", default_value = "rigidity.sqlite3")]
    pub database: PathBuf,
    /// Worker tasks, each running one job at a time. Default: one per two cores, at least 1.
    #[arg(long, env = "RIGIDITY_WORKERS")]
    pub workers: Option<usize>,
    /// Threads of the solver's rayon pool, shared by all workers. Default: the cores.
    #[arg(long, env = "RIGIDITY_THREADS")]
    pub threads: Option<usize>,
    /// Largest request body accepted, in bytes.
    #[arg(long, env = "RIGIDITY_MAX_BODY_BYTES", default_value_t = DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,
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

/// Everything the server needs to run.
#[derive(Debug, Clone)]
pub struct Config {
    /// Address to listen on.
    pub bind: SocketAddr,
    /// SQLite database file.
    pub database: PathBuf,
    /// Worker tasks.
    pub workers: usize,
    /// Threads of the solver pool.
    pub threads: usize,
    /// Largest request body, in bytes.
    pub max_body_bytes: usize,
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

fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl Config {
    /// Defaults for a database file: `127.0.0.1:0`, workers and threads from the cores.
    pub fn new(database: impl Into<PathBuf>) -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            database: database.into(),
            workers: (cores() / 2).max(1),
            threads: cores(),
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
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
        let mut c = Config::new(&a.database);
        c.bind = a.bind;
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
        Ok(c)
    }
}
