//! # The service: HTTP API, store (SQLite or PostgreSQL), durable job queue and worker pool
//!
//! `rigidity serve` (and plain `rigidity`): clients upload a reference mesh and a capture
//! sequence, submit a job, watch it progress and fetch transforms, weights and a skinned
//! GLB. The API (v1) is described by the OpenAPI document the code generates
//! ([`openapi::spec`], served at `/openapi.json`, committed as `openapi/openapi.json`).
//!
//! - [`auth`] — API keys: the `Authorization: Bearer` check and the owner of resources.
//! - [`config`] — flags, environment variables and the [`Config`] of a server.
//! - [`db`] — the store, and every SQL statement: SQLite in WAL mode or PostgreSQL, pools,
//!   migrations, the f32/u32 blob formats.
//! - [`problem`] — RFC 9457 problem+json errors, for every 4xx and 5xx.
//! - [`api`] — the routes: meshes, sequences, jobs, health, metrics.
//! - [`worker`] — the queue: lease-based claims, heartbeats, the solver on a rayon pool.
//! - [`metrics`] — the Prometheus text at `/metrics`.
//! - [`web`] — the viewer's pages and assets (`/`, `/jobs/{id}`, `/assets/…`), built into the binary.
//!
//! On SQLite, one server process per database file: at start every job left `running` is
//! released for an immediate new claim, since the process that held it is gone. On
//! PostgreSQL any number of processes share the store, each in a [`Role`] (`api`, `worker`
//! or both); a dead process's jobs are claimed again when their leases expire, and
//! `LISTEN`/`NOTIFY` carries new jobs and cancellations between processes.

pub mod api;
pub mod auth;
pub mod config;
pub mod db;
pub mod metrics;
pub mod openapi;
pub mod problem;
pub mod web;
pub mod worker;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use tokio::sync::{Notify, watch};
use tokio::task::JoinHandle;

pub use config::{Config, Role, ServeArgs};

use db::Db;
use metrics::Metrics;

/// What handlers and workers share.
#[derive(Debug, Clone)]
pub struct AppState(Arc<Shared>);

/// The shared parts of a running server.
#[derive(Debug)]
pub struct Shared {
    /// The store.
    pub db: Db,
    /// The configuration it was started with.
    pub config: Config,
    /// In-memory counters.
    pub metrics: Metrics,
    /// Woken when a job is queued.
    pub wake: Notify,
    /// Cancellation flags of the jobs this process is running, by job id.
    pub running: Mutex<HashMap<String, Arc<AtomicBool>>>,
    /// Becomes `true` when the server shuts down.
    pub shutdown: watch::Receiver<bool>,
}

impl std::ops::Deref for AppState {
    type Target = Shared;
    fn deref(&self) -> &Shared {
        &self.0
    }
}

impl AppState {
    /// Sets the cancellation flag of a job this process is running, if it is.
    pub fn signal_cancel(&self, job_id: &str) {
        if let Ok(map) = self.running.lock() {
            if let Some(flag) = map.get(job_id) {
                flag.store(true, std::sync::atomic::Ordering::Relaxed);
            }
        }
    }
}

/// A server started by [`start`].
#[derive(Debug)]
pub struct RunningServer {
    /// The address it listens on.
    pub addr: SocketAddr,
    state: AppState,
    stop: watch::Sender<bool>,
    server: JoinHandle<std::io::Result<()>>,
    workers: Vec<JoinHandle<()>>,
}

impl RunningServer {
    /// `http://ADDR`.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// The shared state (store, counters), for tests and tools.
    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Stops accepting requests, lets in-flight ones finish, stops the workers (a running
    /// job goes back to the queue) and closes the store.
    ///
    /// # Errors
    /// When the listener failed.
    pub async fn shutdown(self) -> anyhow::Result<()> {
        let _ = self.stop.send(true);
        let served = self.server.await;
        for w in self.workers {
            let _ = w.await;
        }
        self.state.db.close().await;
        served.context("the HTTP server task")??;
        Ok(())
    }
}

/// Opens the store, applies the migrations, binds `config.bind` and starts the HTTP server
/// and the workers on the current tokio runtime.
///
/// # Errors
/// When the database cannot be opened or migrated, or the address cannot be bound.
pub async fn start(config: Config) -> anyhow::Result<RunningServer> {
    let db = Db::open_with(
        &config.database,
        &db::DbOptions {
            busy_timeout: config.busy_timeout,
            max_page_count: config.database_max_pages,
            migrate: true,
        },
    )
    .await?;
    // A SQLite file has one server process: the jobs it finds running were the last
    // process's. On a shared store they may be another process's, whose leases stand.
    if db.engine() == db::Engine::Sqlite {
        let released = db.release_orphans().await?;
        if released > 0 {
            tracing::info!(
                jobs = released,
                "released jobs left running by a previous process"
            );
        }
    }
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(config.threads)
            .thread_name(|i| format!("rigidity-solver-{i}"))
            .build()
            .context("building the solver thread pool")?,
    );
    let listener = tokio::net::TcpListener::bind(config.bind)
        .await
        .with_context(|| format!("binding {}", config.bind))?;
    let addr = listener.local_addr()?;
    let (stop, shutdown) = watch::channel(false);
    let state = AppState(Arc::new(Shared {
        db,
        metrics: Metrics::default(),
        wake: Notify::new(),
        running: Mutex::new(HashMap::new()),
        shutdown: shutdown.clone(),
        config,
    }));
    let mut workers: Vec<JoinHandle<()>> = Vec::new();
    if state.config.role.runs_workers() {
        workers.extend(
            (0..state.config.workers)
                .map(|i| tokio::spawn(worker::run(state.clone(), pool.clone(), i))),
        );
        if state.db.engine() == db::Engine::Postgres {
            workers.push(tokio::spawn(listen(state.clone())));
        }
    }
    let worker_tasks = if state.config.role.runs_workers() {
        state.config.workers
    } else {
        0
    };
    let app = api::router(state.clone());
    let mut signal = shutdown;
    let server = tokio::spawn(async move {
        axum::serve(listener, app)
            .with_graceful_shutdown(async move {
                let _ = signal.wait_for(|stop| *stop).await;
            })
            .await
    });
    tracing::info!(
        %addr,
        role = state.config.role.as_str(),
        engine = state.db.engine().as_str(),
        workers = worker_tasks,
        threads = state.config.threads,
        "serving"
    );
    if state.config.api_keys.is_enabled() {
        let keys: Vec<&str> = state.config.api_keys.names().collect();
        tracing::info!(keys = ?keys, "API keys required on /v1");
    } else if !addr.ip().is_loopback() {
        tracing::warn!(
            %addr,
            "no API keys configured (--api-keys-file, RIGIDITY_API_KEYS): the service is open \
             to anyone who can reach this non-loopback address"
        );
    }
    Ok(RunningServer {
        addr,
        state,
        stop,
        server,
        workers,
    })
}

/// Wakes this process's workers when another process queues a job, and stops a job it
/// runs when a client cancels it through another process (PostgreSQL `LISTEN`). Without
/// it the workers still find the job at their next poll, and the cancellation at the next
/// heartbeat.
async fn listen(state: AppState) {
    let mut shutdown = state.shutdown.clone();
    loop {
        match state.db.listener().await {
            Ok(Some(mut listener)) => loop {
                tokio::select! {
                    heard = listener.recv() => match heard {
                        Ok(db::jobs::Announcement::Queued(_)) => state.wake.notify_one(),
                        Ok(db::jobs::Announcement::Cancel(id)) => state.signal_cancel(&id),
                        Err(e) => {
                            tracing::warn!(error = %e, "listening for new jobs failed; polling");
                            break;
                        }
                    },
                    _ = shutdown.wait_for(|s| *s) => return,
                }
            },
            Ok(None) => return,
            Err(e) => tracing::warn!(error = %e, "cannot listen for new jobs; polling"),
        }
        tokio::select! {
            () = tokio::time::sleep(state.config.poll_interval) => {},
            _ = shutdown.wait_for(|s| *s) => return,
        }
    }
}

/// `rigidity serve`: logs to stderr, prints `listening on http://ADDR` on stdout, serves
/// until SIGTERM or Ctrl-C, then shuts down gracefully.
///
/// # Errors
/// Bad options, or a failure to start (see [`start`]).
pub fn serve_blocking(args: ServeArgs) -> anyhow::Result<()> {
    let filter = tracing_subscriber::EnvFilter::try_new(&args.log)
        .with_context(|| format!("--log `{}`", args.log))?;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
    let config = Config::try_from(&args)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("rigidity-http")
        .build()
        .context("building the tokio runtime")?;
    runtime.block_on(async move {
        let server = start(config).await?;
        println!("listening on {}", server.url());
        use std::io::Write;
        let _ = std::io::stdout().flush();
        shutdown_signal().await;
        tracing::info!("shutting down");
        server.shutdown().await
    })
}

/// Options of `rigidity migrate`.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct MigrateArgs {
    /// The store, as `serve --database` names it.
    #[arg(long, env = "RIGIDITY_DATABASE", default_value = "rigidity.sqlite3")]
    pub database: db::Database,
}

/// `rigidity migrate`: applies the migrations this binary knows, prints what it did.
///
/// # Errors
/// When the store cannot be reached or a migration fails.
pub fn migrate_blocking(args: &MigrateArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("building the tokio runtime")?;
    runtime.block_on(async {
        let db = Db::open_with(&args.database, &db::DbOptions::default()).await?;
        db.close().await;
        println!("{} ({}) is migrated", args.database, db.engine().as_str());
        anyhow::Ok(())
    })
}

/// Resolves on Ctrl-C or, on Unix, SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
}
