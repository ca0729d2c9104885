//! The SQLite store: connection pools, migrations, time stamps and the binary blob formats.
//!
//! WAL mode with an explicit busy timeout. Writes go through a pool of one connection, so
//! the process's writers queue in order instead of spinning on `SQLITE_BUSY`; reads use a
//! pool of read-only connections that WAL never blocks. Read-modify-write transactions
//! start with `BEGIN IMMEDIATE`; none is held across a solver run.

use std::path::Path;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::{Sqlite, Transaction};

use crate::geometry::Vec3;

/// The migrations under `migrations/`, embedded in the binary.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations");

/// How long a statement waits for SQLite's lock before `SQLITE_BUSY` (default).
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(5);

/// How a [`Db`] is opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DbOptions {
    /// How long a statement waits for SQLite's lock before `SQLITE_BUSY` (then 503).
    pub busy_timeout: Duration,
    /// SQLite `max_page_count` of the write connection: a cap on the file's size, past
    /// which writes fail with `SQLITE_FULL` (then 503) as on a full disk.
    pub max_page_count: Option<u32>,
}

impl Default for DbOptions {
    fn default() -> Self {
        Self {
            busy_timeout: BUSY_TIMEOUT,
            max_page_count: None,
        }
    }
}

/// The two pools over one database file.
#[derive(Debug, Clone)]
pub struct Db {
    /// One connection: every write.
    pub write: SqlitePool,
    /// Read-only connections.
    pub read: SqlitePool,
}

impl Db {
    /// Opens (creating if missing) and migrates the database at `path`.
    ///
    /// # Errors
    /// When the file cannot be opened or a migration fails.
    pub async fn open(path: &Path) -> anyhow::Result<Self> {
        Self::open_with(path, &DbOptions::default()).await
    }

    /// Opens (creating if missing) and migrates the database at `path` with `opts`.
    ///
    /// # Errors
    /// When the file cannot be opened or a migration fails.
    pub async fn open_with(path: &Path, opts: &DbOptions) -> anyhow::Result<Self> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // WAL + NORMAL: a killed process loses nothing committed; only a power cut may
            // lose the last transactions.
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(opts.busy_timeout)
            .foreign_keys(true);
        // Writers queue for the one connection; past this wait a request is answered 503.
        let acquire = (opts.busy_timeout * 2).max(Duration::from_secs(10));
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
        MIGRATOR
            .run(&write)
            .await
            .with_context(|| format!("migrating the database {}", path.display()))?;
        let read = SqlitePoolOptions::new()
            .max_connections(8)
            .acquire_timeout(acquire)
            .connect_with(options.read_only(true))
            .await
            .with_context(|| format!("opening the database {} for reading", path.display()))?;
        Ok(Self { write, read })
    }

    /// A write transaction that takes SQLite's write lock at once (`BEGIN IMMEDIATE`).
    ///
    /// # Errors
    /// When the lock cannot be taken within the busy timeout.
    pub async fn begin_immediate(&self) -> Result<Transaction<'static, Sqlite>, sqlx::Error> {
        self.write.begin_with("BEGIN IMMEDIATE").await
    }

    /// Whether every migration this binary knows is applied.
    ///
    /// # Errors
    /// When the database cannot be read.
    pub async fn migrations_applied(&self) -> Result<bool, sqlx::Error> {
        let applied: i64 =
            sqlx::query_scalar("SELECT COUNT(*) FROM _sqlx_migrations WHERE success = 1")
                .fetch_one(&self.read)
                .await?;
        Ok(applied as usize >= MIGRATOR.iter().count())
    }

    /// Closes both pools.
    pub async fn close(&self) {
        self.read.close().await;
        self.write.close().await;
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

/// Seconds since the Unix epoch.
pub fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The current time as RFC 3339 UTC with milliseconds: `2025-01-31T12:34:56.789Z`.
pub fn now_rfc3339() -> String {
    rfc3339(SystemTime::now())
}

/// `t` as RFC 3339 UTC with milliseconds.
pub fn rfc3339(t: SystemTime) -> String {
    let d = t.duration_since(UNIX_EPOCH).unwrap_or_default();
    let secs = d.as_secs() as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, day) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{day:02}T{:02}:{:02}:{:02}.{:03}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60,
        d.subsec_millis()
    )
}

/// Proleptic Gregorian date of a day count since 1970-01-01 (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

/// Points as little-endian f32 x, y, z.
pub fn encode_points(points: &[Vec3]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 12);
    for p in points {
        for c in p.iter() {
            out.extend_from_slice(&(*c as f32).to_le_bytes());
        }
    }
    out
}

/// The inverse of [`encode_points`]; `None` when the length is not a multiple of 12.
pub fn decode_points(bytes: &[u8]) -> Option<Vec<Vec3>> {
    if bytes.len() % 12 != 0 {
        return None;
    }
    let f = decode_f32(bytes)?;
    Some(
        f.chunks_exact(3)
            .map(|c| Vec3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2])))
            .collect(),
    )
}

/// Values as little-endian f32.
pub fn encode_f32(values: &[f64]) -> Vec<u8> {
    values
        .iter()
        .flat_map(|v| (*v as f32).to_le_bytes())
        .collect()
}

/// The inverse of [`encode_f32`]; `None` when the length is not a multiple of 4.
pub fn decode_f32(bytes: &[u8]) -> Option<Vec<f32>> {
    if bytes.len() % 4 != 0 {
        return None;
    }
    Some(
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
    )
}

/// Marker of "no vertex" in a `vertex_of_observation` blob.
const NO_VERTEX: u32 = u32::MAX;

/// Optional vertex indices as little-endian u32, [`NO_VERTEX`] for `None`.
pub fn encode_vertex_ids(ids: &[Option<u32>]) -> Vec<u8> {
    ids.iter()
        .flat_map(|v| v.unwrap_or(NO_VERTEX).to_le_bytes())
        .collect()
}

/// The inverse of [`encode_vertex_ids`].
pub fn decode_vertex_ids(bytes: &[u8]) -> Option<Vec<Option<u32>>> {
    if bytes.len() % 4 != 0 {
        return None;
    }
    Some(
        bytes
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .map(|v| (v != NO_VERTEX).then_some(v))
            .collect(),
    )
}

/// Lower-case hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex(&sha2::Sha256::digest(bytes))
}

/// Bytes as lower-case hex.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_of_known_instants() {
        assert_eq!(rfc3339(UNIX_EPOCH), "1970-01-01T00:00:00.000Z");
        let t = UNIX_EPOCH + Duration::from_millis(1_709_210_096_789);
        assert_eq!(rfc3339(t), "2024-02-29T12:34:56.789Z");
    }

    #[test]
    fn blobs_round_trip() {
        let p = vec![Vec3::new(1.0, -2.5, 3.25), Vec3::new(0.0, 0.5, -0.125)];
        assert_eq!(decode_points(&encode_points(&p)), Some(p));
        assert_eq!(decode_points(&[0; 5]), None);
        let ids = vec![Some(3), None, Some(0)];
        assert_eq!(decode_vertex_ids(&encode_vertex_ids(&ids)), Some(ids));
        assert_eq!(decode_f32(&encode_f32(&[0.5, 2.0])), Some(vec![0.5, 2.0]));
    }

    /// Migration 0003 rewrites the parameters of jobs stored before `clusters` became a
    /// count or "auto" into ones the solver reads.
    #[tokio::test]
    async fn stored_parameters_of_the_old_solver_are_read_by_the_new_one() {
        let dir = tempfile::tempdir().unwrap();
        let db = Db::open(&dir.path().join("old.sqlite3")).await.unwrap();
        let insert = |id: &str, params: &str| {
            sqlx::query(
                "INSERT INTO jobs (id, mesh_id, sequence_id, frame_count, params, status, \
                 created_at) VALUES (?, 'm', 's', 1, ?, 'succeeded', '')",
            )
            .bind(id.to_owned())
            .bind(params.to_owned())
            .execute(&db.write)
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
        sqlx::raw_sql(include_str!("../../migrations/0003_solver_params_v2.sql"))
            .execute(&db.write)
            .await
            .unwrap();
        for (id, clusters) in [
            ("auto", crate::solver::Clusters::Auto),
            ("fixed", crate::solver::Clusters::Count(3)),
        ] {
            let (params,): (String,) = sqlx::query_as("SELECT params FROM jobs WHERE id = ?")
                .bind(id)
                .fetch_one(&db.read)
                .await
                .unwrap();
            let p: crate::solver::SolverParams = serde_json::from_str(&params).unwrap();
            assert_eq!(p.clusters, clusters, "{params}");
        }
    }
}
