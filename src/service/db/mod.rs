//! The store: every SQL statement of the service, on SQLite or PostgreSQL.
//!
//! One interface, [`Db`], over two engines, each through its own native sqlx driver:
//!
//! - **SQLite** (a file path or `sqlite:` URL, the default): WAL mode with an explicit busy
//!   timeout. Writes go through a pool of one connection, so the process's writers queue in
//!   order instead of spinning on `SQLITE_BUSY`; reads use a pool of read-only connections
//!   that WAL never blocks. Read-modify-write transactions start with `BEGIN IMMEDIATE`.
//!   One server process per file.
//! - **PostgreSQL** (a `postgres://` URL): one pool for reads and writes, shared by any
//!   number of processes on any machines. Workers claim with `FOR UPDATE SKIP LOCKED`; a
//!   submission takes a transaction-scoped advisory lock on its owner, so a key's quota and
//!   idempotency checks see every other submission of that key; a statement that waits
//!   longer than the busy timeout for a lock fails (`lock_timeout`), and the client gets 503.
//!
//! Each statement is written once, in the SQL both engines read (`$1` parameters,
//! `ON CONFLICT`, `CASE`); the few that differ are chosen by [`Engine`]. The macros below run
//! one body against either driver, so both are type-checked from the same code. No
//! transaction is held across a solver run.
//!
//! - [`codec`] — time stamps and the f32/u32 blob formats.
//! - [`jobs`] — jobs: submission, listing, cancellation, the queue's claims, leases and
//!   results.
//! - [`resources`] — uploads, meshes, sequences and their frames.

pub mod codec;
pub mod jobs;
pub mod resources;

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use anyhow::Context;
use sqlx::postgres::{PgConnectOptions, PgPool, PgPoolOptions};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

pub use codec::*;

/// The SQLite migrations under `migrations/sqlite/`, embedded in the binary.
pub static SQLITE_MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/sqlite");
/// The PostgreSQL migrations under `migrations/postgres/`, embedded in the binary.
pub static POSTGRES_MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/postgres");

/// How long a statement waits for a lock before the request is answered 503 (default).
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(5);

/// Connections of a PostgreSQL pool (per process).
const POSTGRES_CONNECTIONS: u32 = 16;

/// Which engine a [`Db`] runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// An embedded SQLite file.
    Sqlite,
    /// A PostgreSQL server.
    Postgres,
}

impl Engine {
    /// Its name in `/readyz` and the logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Sqlite => "sqlite",
            Self::Postgres => "postgres",
        }
    }

    /// `clause` (` FOR UPDATE`, ` FOR SHARE`) on PostgreSQL, where it locks the rows a
    /// `SELECT` reads until the commit; nothing on SQLite, whose write transactions hold the
    /// whole file.
    pub(crate) fn row_lock(self, clause: &'static str) -> &'static str {
        match self {
            Self::Sqlite => "",
            Self::Postgres => clause,
        }
    }
}

/// Where the store lives: what `--database` names.
#[derive(Clone, PartialEq, Eq)]
pub enum Database {
    /// A SQLite file, created if missing.
    Sqlite(PathBuf),
    /// A PostgreSQL URL (`postgres://user:password@host:port/db`); the database must exist.
    Postgres(String),
}

impl Database {
    /// A `postgres://` or `postgresql://` URL is PostgreSQL; `sqlite:` URLs and anything
    /// else name a SQLite file.
    pub fn parse(s: &str) -> Self {
        if s.starts_with("postgres://") || s.starts_with("postgresql://") {
            return Self::Postgres(s.to_string());
        }
        let path = s
            .strip_prefix("sqlite://")
            .or_else(|| s.strip_prefix("sqlite:"))
            .unwrap_or(s);
        Self::Sqlite(PathBuf::from(path))
    }

    /// The engine it names.
    pub fn engine(&self) -> Engine {
        match self {
            Self::Sqlite(_) => Engine::Sqlite,
            Self::Postgres(_) => Engine::Postgres,
        }
    }
}

impl FromStr for Database {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(Self::parse(s))
    }
}

impl From<&Path> for Database {
    fn from(p: &Path) -> Self {
        Self::Sqlite(p.to_path_buf())
    }
}

impl From<PathBuf> for Database {
    fn from(p: PathBuf) -> Self {
        Self::Sqlite(p)
    }
}

impl From<&PathBuf> for Database {
    fn from(p: &PathBuf) -> Self {
        Self::Sqlite(p.clone())
    }
}

/// Shows the file, or the URL without its password (it goes to logs and errors).
impl fmt::Display for Database {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Sqlite(p) => write!(f, "{}", p.display()),
            Self::Postgres(url) => match PgConnectOptions::from_str(url) {
                Ok(o) => write!(
                    f,
                    "postgres://{}@{}:{}/{}",
                    o.get_username(),
                    o.get_host(),
                    o.get_port(),
                    o.get_database().unwrap_or("")
                ),
                Err(_) => f.write_str("postgres://…"),
            },
        }
    }
}

impl fmt::Debug for Database {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Database({self})")
    }
}

/// How a [`Db`] is opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DbOptions {
    /// How long a statement waits for a lock (SQLite's write lock, or a PostgreSQL row
    /// lock) before it fails, and the request is answered 503.
    pub busy_timeout: Duration,
    /// SQLite `max_page_count` of the write connection: a cap on the file's size, past
    /// which writes fail with `SQLITE_FULL` (then 503) as on a full disk. SQLite only.
    pub max_page_count: Option<u32>,
    /// Whether to apply the migrations at open; without, an unmigrated store is an error.
    pub migrate: bool,
}

impl Default for DbOptions {
    fn default() -> Self {
        Self {
            busy_timeout: BUSY_TIMEOUT,
            max_page_count: None,
            migrate: true,
        }
    }
}

/// The connection pools of one engine.
#[derive(Debug, Clone)]
pub(crate) enum Pools {
    /// One write connection, several read-only ones.
    Sqlite {
        /// Every write.
        write: SqlitePool,
        /// Read-only connections.
        read: SqlitePool,
    },
    /// One pool for everything.
    Postgres(PgPool),
}

/// The store.
#[derive(Debug, Clone)]
pub struct Db {
    pub(crate) pools: Pools,
}

/// Runs `$body` with `$p` bound to the pool that reads (`&SqlitePool` or `&PgPool`).
macro_rules! on_read {
    ($db:expr, |$p:ident| $body:expr) => {
        match &$db.pools {
            $crate::service::db::Pools::Sqlite { read: $p, .. } => $body,
            $crate::service::db::Pools::Postgres($p) => $body,
        }
    };
}

/// Runs `$body` with `$p` bound to the pool that writes (`&SqlitePool` or `&PgPool`).
macro_rules! on_write {
    ($db:expr, |$p:ident| $body:expr) => {
        match &$db.pools {
            $crate::service::db::Pools::Sqlite { write: $p, .. } => $body,
            $crate::service::db::Pools::Postgres($p) => $body,
        }
    };
}

/// Runs `$body` inside a write transaction `$tx` (SQLite: `BEGIN IMMEDIATE`, which takes
/// the write lock at once; PostgreSQL: `BEGIN`, read committed), with `$engine` the
/// [`Engine`]. The body commits; a return without a commit rolls back.
macro_rules! in_transaction {
    ($db:expr, |$tx:ident, $engine:ident| $body:expr) => {
        match &$db.pools {
            $crate::service::db::Pools::Sqlite { write, .. } => {
                let mut $tx = write.begin_with("BEGIN IMMEDIATE").await?;
                let $engine = $crate::service::db::Engine::Sqlite;
                $body
            }
            $crate::service::db::Pools::Postgres(pool) => {
                let mut $tx = pool.begin().await?;
                let $engine = $crate::service::db::Engine::Postgres;
                $body
            }
        }
    };
}

pub(crate) use {in_transaction, on_read, on_write};

impl Db {
    /// Opens (creating a SQLite file if missing) and migrates the store at `database`.
    ///
    /// # Errors
    /// When it cannot be reached or opened, or a migration fails.
    pub async fn open(database: &Database) -> anyhow::Result<Self> {
        Self::open_with(database, &DbOptions::default()).await
    }

    /// Opens the store at `database` with `opts`.
    ///
    /// # Errors
    /// When it cannot be reached or opened, a migration fails, or (without
    /// `opts.migrate`) it is not migrated.
    pub async fn open_with(database: &Database, opts: &DbOptions) -> anyhow::Result<Self> {
        // Requests queue for a connection; past this wait they are answered 503.
        let acquire = (opts.busy_timeout * 2).max(Duration::from_secs(10));
        let db = match database {
            Database::Sqlite(path) => Self::open_sqlite(path, opts, acquire).await?,
            Database::Postgres(url) => {
                let options = PgConnectOptions::from_str(url)
                    .with_context(|| format!("the database URL {database}"))?
                    .options([(
                        "lock_timeout",
                        opts.busy_timeout.as_millis().max(1).to_string(),
                    )]);
                // No floor of 10 s as for SQLite's queue of writers: a server that cannot be
                // reached (sqlx retries the connection until this passes) is answered 503
                // within twice the busy timeout.
                let acquire = (opts.busy_timeout * 2).max(Duration::from_secs(1));
                let pool = PgPoolOptions::new()
                    .max_connections(POSTGRES_CONNECTIONS)
                    .acquire_timeout(acquire)
                    .connect_with(options)
                    .await
                    .with_context(|| format!("connecting to {database}"))?;
                Self {
                    pools: Pools::Postgres(pool),
                }
            }
        };
        if opts.migrate {
            db.migrate()
                .await
                .with_context(|| format!("migrating {database}"))?;
        } else if !db
            .migrations_applied()
            .await
            .with_context(|| format!("reading {database}"))?
        {
            anyhow::bail!("{database} is not migrated: run `rigidity migrate` first");
        }
        Ok(db)
    }

    async fn open_sqlite(path: &Path, opts: &DbOptions, acquire: Duration) -> anyhow::Result<Self> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // WAL + NORMAL: a killed process loses nothing committed; only a power cut may
            // lose the last transactions.
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(opts.busy_timeout)
            .foreign_keys(true);
        let write_options = match opts.max_page_count {
            Some(n) => options.clone().pragma("max_page_count", n.to_string()),
            None => options.clone(),
        };
        let write = SqlitePoolOptions::new()
            .max_connections(1)
            .acquire_timeout(acquire)
            .before_acquire(|conn, _| Box::pin(discard_if_in_failed_transaction(conn)))
            .connect_with(write_options)
            .await
            .with_context(|| format!("opening the database {}", path.display()))?;
        // The file exists now (the write pool created it), so the read-only pool can open it.
        let read = SqlitePoolOptions::new()
            .max_connections(8)
            .acquire_timeout(acquire)
            .connect_with(options.read_only(true))
            .await
            .with_context(|| format!("opening the database {} for reading", path.display()))?;
        Ok(Self {
            pools: Pools::Sqlite { write, read },
        })
    }

    /// The engine it runs on.
    pub fn engine(&self) -> Engine {
        match self.pools {
            Pools::Sqlite { .. } => Engine::Sqlite,
            Pools::Postgres(_) => Engine::Postgres,
        }
    }

    /// Applies the migrations this binary knows that the store lacks. On PostgreSQL,
    /// processes starting together take turns (sqlx holds an advisory lock meanwhile).
    ///
    /// # Errors
    /// When a migration fails.
    pub async fn migrate(&self) -> Result<(), sqlx::migrate::MigrateError> {
        match &self.pools {
            Pools::Sqlite { write, .. } => SQLITE_MIGRATOR.run(write).await,
            Pools::Postgres(pool) => {
                // On a connection of its own without the pool's `lock_timeout`: processes
                // starting together wait for the one that migrates (sqlx's advisory lock),
                // however long it takes.
                let mut conn = pool.acquire().await?.detach();
                sqlx::query("SET lock_timeout = 0")
                    .execute(&mut conn)
                    .await?;
                POSTGRES_MIGRATOR.run(&mut conn).await
            }
        }
    }

    /// Whether every migration this binary knows is applied.
    ///
    /// # Errors
    /// When the database cannot be read.
    pub async fn migrations_applied(&self) -> Result<bool, sqlx::Error> {
        let known = match self.engine() {
            Engine::Sqlite => SQLITE_MIGRATOR.iter().count(),
            Engine::Postgres => POSTGRES_MIGRATOR.iter().count(),
        };
        let sql = "SELECT COUNT(*) FROM _sqlx_migrations WHERE success";
        let applied: Result<i64, sqlx::Error> =
            on_read!(self, |p| sqlx::query_scalar(sql).fetch_one(p).await);
        match applied {
            Ok(n) => Ok(n as usize >= known),
            // No table of migrations yet: nothing is applied.
            Err(sqlx::Error::Database(e))
                if e.message().contains("no such table")
                    || e.code().as_deref() == Some("42P01") =>
            {
                Ok(false)
            }
            Err(e) => Err(e),
        }
    }

    /// Closes the pools.
    pub async fn close(&self) {
        match &self.pools {
            Pools::Sqlite { write, read } => {
                read.close().await;
                write.close().await;
            }
            Pools::Postgres(pool) => pool.close().await,
        }
    }
}

/// Whether a pooled write connection may be handed out: `false` (discard it, the pool opens
/// a fresh one) when it is still inside a transaction. That happens after `SQLITE_FULL`:
/// SQLite rolls the transaction back by itself, the `ROLLBACK` of the dropped
/// `Transaction` then fails, and sqlx would count the connection inside a transaction
/// forever ("begin at non-zero transaction depth" on every later write).
async fn discard_if_in_failed_transaction(
    conn: &mut sqlx::SqliteConnection,
) -> Result<bool, sqlx::Error> {
    use sqlx::Connection;
    // Runs after every command queued before it, such as a dropped transaction's rollback.
    conn.ping().await?;
    if conn.is_in_transaction() {
        tracing::warn!("discarding a write connection left inside a failed transaction");
        return Ok(false);
    }
    Ok(true)
}

/// The page of a listing a query asks for: rows after (or before, newest first) the
/// sequence number `after`, `limit` of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PageBounds {
    /// The sequence number the page starts after, in its order.
    pub after: i64,
    /// How many rows to fetch.
    pub limit: i64,
    /// Newest first rather than oldest first.
    pub newest_first: bool,
}

impl PageBounds {
    /// `column > $n ORDER BY column` (or `<` and `DESC`, newest first), `$n` the parameter
    /// that binds [`PageBounds::after`].
    fn sql(&self, column: &str, after: &str) -> String {
        if self.newest_first {
            format!("{column} < {after} ORDER BY {column} DESC")
        } else {
            format!("{column} > {after} ORDER BY {column}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn database_names_choose_the_engine() {
        assert_eq!(
            Database::parse("rigidity.sqlite3"),
            Database::Sqlite("rigidity.sqlite3".into())
        );
        assert_eq!(
            Database::parse("sqlite:///tmp/x.db"),
            Database::Sqlite("/tmp/x.db".into())
        );
        assert_eq!(
            Database::parse("sqlite:x.db"),
            Database::Sqlite("x.db".into())
        );
        let pg = Database::parse("postgres://u:secret@db.example:6543/rig");
        assert_eq!(pg.engine(), Engine::Postgres);
        assert_eq!(pg.to_string(), "postgres://u@db.example:6543/rig");
    }

    /// Migration 0003 rewrites the parameters of jobs stored before `clusters` became a
    /// count or "auto" into ones the solver reads.
    #[tokio::test]
    async fn stored_parameters_of_the_old_solver_are_read_by_the_new_one() {
        let dir = tempfile::tempdir().unwrap();
        let db = Db::open(&Database::Sqlite(dir.path().join("old.sqlite3")))
            .await
            .unwrap();
        let Pools::Sqlite { write, read } = &db.pools else {
            unreachable!()
        };
        let insert = |id: &str, params: &str| {
            sqlx::query(
                "INSERT INTO jobs (id, mesh_id, sequence_id, frame_count, params, status, \
                 created_at) VALUES (?, 'm', 's', 1, ?, 'succeeded', '')",
            )
            .bind(id.to_owned())
            .bind(params.to_owned())
            .execute(write)
        };
        insert(
            "auto",
            r#"{"clusters": 24, "learn_parts": true, "initial_parts": 6, "history_refit": true,
               "coverage_refit": true, "registered_start": true, "seed": 3}"#,
        )
        .await
        .unwrap();
        insert(
            "fixed",
            r#"{"clusters": 3, "learn_parts": false, "smoothness": 0.0, "motion_prior": 0.0,
               "area_prior": false, "motion_prediction": false, "spatial_weight": 1.0}"#,
        )
        .await
        .unwrap();
        sqlx::raw_sql(include_str!(
            "../../../migrations/sqlite/0003_solver_params_v2.sql"
        ))
        .execute(write)
        .await
        .unwrap();
        for (id, clusters) in [
            ("auto", crate::solver::Clusters::Auto),
            ("fixed", crate::solver::Clusters::Count(3)),
        ] {
            let (params,): (String,) = sqlx::query_as("SELECT params FROM jobs WHERE id = ?")
                .bind(id)
                .fetch_one(read)
                .await
                .unwrap();
            let p: crate::solver::SolverParams = serde_json::from_str(&params).unwrap();
            assert_eq!(p.clusters, clusters, "{params}");
        }
    }
}
