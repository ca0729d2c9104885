//! Jobs: the API's resource and the queue (claims with leases, heartbeats, outcomes).

use super::{Db, Engine, PageBounds, in_transaction, on_read, on_write};

/// The columns of a [`JobRow`].
const JOB_COLUMNS: &str = "seq, id, status, mesh_id, sequence_id, frame_count, params, \
     frames_done, frames_total, iteration, attempts, cancel_requested, error, created_at, \
     started_at, finished_at";

/// A job as stored.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct JobRow {
    /// Its place in the listing order.
    pub seq: i64,
    pub id: String,
    pub status: String,
    pub mesh_id: String,
    pub sequence_id: String,
    pub frame_count: i64,
    /// The solver parameters (JSON).
    pub params: String,
    pub frames_done: i64,
    pub frames_total: i64,
    pub iteration: i64,
    pub attempts: i64,
    /// 1 once a client asked for cancellation.
    pub cancel_requested: i64,
    /// A problem object (JSON).
    pub error: Option<String>,
    pub created_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
}

/// A submission.
#[derive(Debug)]
pub struct NewJob<'a> {
    pub id: &'a str,
    pub owner: &'a str,
    pub mesh_id: &'a str,
    pub sequence_id: &'a str,
    /// The solver parameters (JSON).
    pub params: &'a str,
    pub idempotency_key: Option<&'a str>,
    /// The hash that tells a retry (same body) from a reuse of the key.
    pub request_hash: &'a str,
    pub created_at: &'a str,
    /// The owner's limit of queued jobs.
    pub max_queued: usize,
    /// The solver processes every `frame_step`-th frame of the sequence's frames now,
    /// once per restart: `frames_total` counts them.
    pub frame_step: u64,
    /// Solves of the sequence.
    pub restarts: u64,
}

/// What became of a submission.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Submitted {
    /// Queued.
    Created,
    /// The idempotency key names this job already; it was submitted with `request_hash`.
    Existing {
        id: String,
        request_hash: Option<String>,
    },
    /// The owner has this many jobs queued, the limit or more.
    QueueFull(i64),
    /// The mesh or the sequence (this one) was deleted meanwhile.
    InputGone(&'static str),
}

/// What became of a cancellation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Cancelled {
    /// It was queued: now cancelled.
    Now,
    /// It is running: the flag is set; its worker stops it at the next iteration.
    Requested,
    /// No such job of this owner.
    NotFound,
    /// It had finished with this status.
    Finished(String),
}

/// A claim's inputs.
#[derive(Debug)]
pub struct ClaimRequest<'a> {
    /// The worker's lease name.
    pub worker: &'a str,
    /// Unix seconds now.
    pub now: f64,
    /// Now as RFC 3339.
    pub stamp: &'a str,
    /// Unix seconds the new lease runs to.
    pub lease_until: f64,
    /// Claims a job may have; an expired lease past them fails the job.
    pub max_attempts: i64,
    /// The problem (JSON) of a job cancelled while its worker was gone.
    pub cancelled_problem: &'a str,
    /// The problem (JSON) of a job out of attempts.
    pub abandoned_problem: &'a str,
}

/// A claimed job.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct Claimed {
    pub id: String,
    pub mesh_id: String,
    pub sequence_id: String,
    pub frame_count: i64,
    pub params: String,
    /// This claim's number (1 for the first).
    #[sqlx(rename = "attempts")]
    pub attempt: i64,
    /// Its row in `solver_runs`.
    #[sqlx(skip)]
    pub run_id: i64,
}

/// A frame of a job's input.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct InputFrame {
    pub idx: i64,
    pub time: f64,
    /// Little-endian f32 x, y, z per point.
    pub points: Vec<u8>,
}

/// A processed frame of a result.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct ResultFrame {
    pub idx: i64,
    pub time: f64,
    /// Little-endian f32 x, y, z per reference vertex.
    pub vertices: Vec<u8>,
    /// f32 per observation.
    pub outlier_probability: Vec<u8>,
    /// u32 per observation, 0xFFFFFFFF for none.
    pub vertex_of_observation: Vec<u8>,
}

/// How a run ended, as the store records it.
#[derive(Debug)]
pub enum Finish<'a> {
    /// The result, written in the same transaction.
    Succeeded {
        summary: &'a str,
        glb: &'a [u8],
        frames: &'a [ResultFrame],
    },
    /// Back to the queue (a graceful stop); the claim does not count as an attempt.
    Requeue,
    /// Failed with this problem (JSON).
    Failed(&'a str),
    /// Cancelled, with this problem (JSON).
    Cancelled(&'a str),
}

/// The claim on SQLite: `BEGIN IMMEDIATE` serialises the claimers.
const CLAIM_SQLITE: &str = "UPDATE jobs SET status = 'running', attempts = attempts + 1, \
     lease_owner = $1, lease_expires_at = $2, started_at = COALESCE(started_at, $3), \
     frames_done = 0, iteration = 0 \
     WHERE id = (SELECT id FROM jobs \
                 WHERE status = 'queued' OR (status = 'running' AND lease_expires_at < $4) \
                 ORDER BY seq LIMIT 1) \
     RETURNING id, mesh_id, sequence_id, frame_count, params, attempts";

/// The claim on PostgreSQL: claimers in other processes skip the row one of them locked.
const CLAIM_POSTGRES: &str = "UPDATE jobs SET status = 'running', attempts = attempts + 1, \
     lease_owner = $1, lease_expires_at = $2, started_at = COALESCE(started_at, $3), \
     frames_done = 0, iteration = 0 \
     WHERE id = (SELECT id FROM jobs \
                 WHERE status = 'queued' OR (status = 'running' AND lease_expires_at < $4) \
                 ORDER BY seq LIMIT 1 FOR UPDATE SKIP LOCKED) \
     RETURNING id, mesh_id, sequence_id, frame_count, params, attempts";

/// The PostgreSQL channel that carries the id of a job just queued.
const JOBS_CHANNEL: &str = "rigidity_jobs";
/// The PostgreSQL channel that carries the id of a running job a client cancelled.
const CANCEL_CHANNEL: &str = "rigidity_cancel";

/// Sends `$payload` on `$channel` when `$tx` commits (PostgreSQL `NOTIFY`; a macro, so
/// that it type-checks inside [`in_transaction!`]'s SQLite arm, where it never runs).
macro_rules! notify {
    ($tx:ident, $channel:expr, $payload:expr) => {
        sqlx::query("SELECT pg_notify($1, $2)")
            .bind($channel)
            .bind($payload)
            .execute(&mut *$tx)
            .await?
    };
}

/// What another process announced (PostgreSQL `LISTEN`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Announcement {
    /// A job was queued.
    Queued(String),
    /// A client cancelled this running job.
    Cancel(String),
}

/// Hears what every process of a shared store announces: queued jobs and cancellations.
/// The connection comes back by itself after a loss; what was said meanwhile is lost, and
/// the workers' polling finds it.
#[derive(Debug)]
pub struct Listener(sqlx::postgres::PgListener);

impl Listener {
    /// The next announcement.
    ///
    /// # Errors
    /// When the connection is lost and cannot be made again.
    pub async fn recv(&mut self) -> Result<Announcement, sqlx::Error> {
        loop {
            let n = self.0.recv().await?;
            let payload = n.payload().to_string();
            match n.channel() {
                JOBS_CHANNEL => return Ok(Announcement::Queued(payload)),
                CANCEL_CHANNEL => return Ok(Announcement::Cancel(payload)),
                _ => {}
            }
        }
    }
}

impl Db {
    /// Unix seconds now by the store's clock, which leases are measured by: the server's on
    /// PostgreSQL (the processes that share it may run on machines whose clocks differ;
    /// one ahead would take live leases for expired), this machine's on SQLite.
    ///
    /// # Errors
    /// When the server cannot be reached.
    pub async fn clock(&self) -> Result<f64, sqlx::Error> {
        match &self.pools {
            super::Pools::Sqlite { .. } => Ok(super::unix_now()),
            super::Pools::Postgres(pool) => {
                sqlx::query_scalar("SELECT EXTRACT(EPOCH FROM clock_timestamp())::float8")
                    .fetch_one(pool)
                    .await
            }
        }
    }

    /// A [`Listener`] on a PostgreSQL store; `None` on SQLite, whose one process tells its
    /// workers in memory.
    ///
    /// # Errors
    /// When the server cannot be reached.
    pub async fn listener(&self) -> Result<Option<Listener>, sqlx::Error> {
        let super::Pools::Postgres(pool) = &self.pools else {
            return Ok(None);
        };
        let mut l = sqlx::postgres::PgListener::connect_with(pool).await?;
        l.listen_all([JOBS_CHANNEL, CANCEL_CHANNEL]).await?;
        Ok(Some(Listener(l)))
    }

    /// The job `id` of `owner`.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn find_job(&self, owner: &str, id: &str) -> Result<Option<JobRow>, sqlx::Error> {
        let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1 AND owner = $2");
        on_read!(self, |p| sqlx::query_as(&sql)
            .bind(id)
            .bind(owner)
            .fetch_optional(p)
            .await)
    }

    /// A page of `owner`'s jobs, only those in `status` if given.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn list_jobs(
        &self,
        owner: &str,
        status: Option<&str>,
        page: PageBounds,
    ) -> Result<Vec<JobRow>, sqlx::Error> {
        let sql = format!(
            "SELECT {JOB_COLUMNS} FROM jobs WHERE owner = $1 \
             AND ($2 IS NULL OR status = $2) AND {} LIMIT $4",
            page.sql("seq", "$3")
        );
        on_read!(self, |p| sqlx::query_as(&sql)
            .bind(owner)
            .bind(status)
            .bind(page.after)
            .bind(page.limit)
            .fetch_all(p)
            .await)
    }

    /// Queues a job, unless its idempotency key names one already, the owner's queue is
    /// full, or the sequence is gone. One transaction; on PostgreSQL it holds an advisory
    /// lock on the owner, so concurrent submissions of one key take turns.
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn create_job(&self, job: &NewJob<'_>) -> Result<Submitted, sqlx::Error> {
        in_transaction!(self, |tx, engine| {
            if engine == Engine::Postgres {
                sqlx::query("SELECT pg_advisory_xact_lock(hashtextextended($1, 0))")
                    .bind(job.owner)
                    .execute(&mut *tx)
                    .await?;
            }
            if let Some(key) = job.idempotency_key {
                let existing: Option<(String, Option<String>)> = sqlx::query_as(
                    "SELECT id, request_hash FROM jobs WHERE owner = $1 AND idempotency_key = $2",
                )
                .bind(job.owner)
                .bind(key)
                .fetch_optional(&mut *tx)
                .await?;
                if let Some((id, request_hash)) = existing {
                    return Ok(Submitted::Existing { id, request_hash });
                }
            }
            let queued: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM jobs WHERE owner = $1 AND status = 'queued'",
            )
            .bind(job.owner)
            .fetch_one(&mut *tx)
            .await?;
            if queued as usize >= job.max_queued {
                return Ok(Submitted::QueueFull(queued));
            }
            // On PostgreSQL the inputs' rows are share-locked until the commit, so a
            // deletion (which locks them for update) waits and then sees this job.
            let lock = engine.row_lock(" FOR SHARE");
            let mesh: Option<i64> =
                sqlx::query_scalar(&format!("SELECT seq FROM meshes WHERE id = $1{lock}"))
                    .bind(job.mesh_id)
                    .fetch_optional(&mut *tx)
                    .await?;
            if mesh.is_none() {
                return Ok(Submitted::InputGone("mesh"));
            }
            let frame_count: Option<i64> = sqlx::query_scalar(&format!(
                "SELECT frame_count FROM sequences WHERE id = $1{lock}"
            ))
            .bind(job.sequence_id)
            .fetch_optional(&mut *tx)
            .await?;
            let Some(frame_count) = frame_count else {
                return Ok(Submitted::InputGone("sequence"));
            };
            sqlx::query(
                "INSERT INTO jobs (id, owner, mesh_id, sequence_id, frame_count, frames_total, \
                 params, status, idempotency_key, request_hash, created_at) \
                 VALUES ($1, $2, $3, $4, $5, $6, $7, 'queued', $8, $9, $10)",
            )
            .bind(job.id)
            .bind(job.owner)
            .bind(job.mesh_id)
            .bind(job.sequence_id)
            .bind(frame_count)
            .bind(
                ((frame_count as u64).div_ceil(job.frame_step.max(1)) * job.restarts.max(1)) as i64,
            )
            .bind(job.params)
            .bind(job.idempotency_key)
            .bind(job.request_hash)
            .bind(job.created_at)
            .execute(&mut *tx)
            .await?;
            if engine == Engine::Postgres {
                notify!(tx, JOBS_CHANNEL, job.id);
            }
            tx.commit().await?;
            Ok(Submitted::Created)
        })
    }

    /// Cancels `owner`'s job `id`: a queued one at once (with `problem`, JSON), a running
    /// one by its flag.
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn cancel_job(
        &self,
        owner: &str,
        id: &str,
        problem: &str,
        now: &str,
    ) -> Result<Cancelled, sqlx::Error> {
        in_transaction!(self, |tx, engine| {
            // The row stays locked until the commit (PostgreSQL), so a worker cannot hand
            // the job back to the queue, or finish it, between this read and the update.
            let status: Option<String> = sqlx::query_scalar(&format!(
                "SELECT status FROM jobs WHERE id = $1 AND owner = $2{}",
                engine.row_lock(" FOR UPDATE")
            ))
            .bind(id)
            .bind(owner)
            .fetch_optional(&mut *tx)
            .await?;
            let outcome = match status.as_deref() {
                None => return Ok(Cancelled::NotFound),
                Some("queued") => {
                    sqlx::query(
                        "UPDATE jobs SET status = 'cancelled', cancel_requested = 1, \
                         error = $1, finished_at = $2 WHERE id = $3",
                    )
                    .bind(problem)
                    .bind(now)
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                    Cancelled::Now
                }
                Some("running") => {
                    sqlx::query("UPDATE jobs SET cancel_requested = 1 WHERE id = $1")
                        .bind(id)
                        .execute(&mut *tx)
                        .await?;
                    if engine == Engine::Postgres {
                        notify!(tx, CANCEL_CHANNEL, id);
                    }
                    Cancelled::Requested
                }
                Some(done) => return Ok(Cancelled::Finished(done.to_string())),
            };
            tx.commit().await?;
            Ok(outcome)
        })
    }

    /// The result document of job `id`.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn result_summary(&self, id: &str) -> Result<Option<String>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_scalar(
            "SELECT summary FROM results WHERE job_id = $1"
        )
        .bind(id)
        .fetch_optional(p)
        .await)
    }

    /// The skinned GLB of job `id`.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn result_glb(&self, id: &str) -> Result<Option<Vec<u8>>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_scalar(
            "SELECT glb FROM results WHERE job_id = $1"
        )
        .bind(id)
        .fetch_optional(p)
        .await)
    }

    /// Processed frame `index` of job `id`.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn result_frame(
        &self,
        id: &str,
        index: i64,
    ) -> Result<Option<ResultFrame>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_as(
            "SELECT idx, time, vertices, outlier_probability, vertex_of_observation \
             FROM result_frames WHERE job_id = $1 AND idx = $2",
        )
        .bind(id)
        .bind(index)
        .fetch_optional(p)
        .await)
    }

    /// How many jobs are in each status (only the statuses that have some).
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn job_counts(&self) -> Result<Vec<(String, i64)>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_as(
            "SELECT status, COUNT(*) FROM jobs GROUP BY status"
        )
        .fetch_all(p)
        .await)
    }

    /// Releases the leases of every job left `running`, so they are claimed again at once;
    /// returns how many. Only for a store one process owns (a SQLite file), at its start:
    /// on a shared store the other processes' leases are theirs.
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn release_orphans(&self) -> Result<u64, sqlx::Error> {
        on_write!(self, |p| sqlx::query(
            "UPDATE jobs SET lease_owner = NULL, lease_expires_at = 0 WHERE status = 'running'",
        )
        .execute(p)
        .await
        .map(|r| r.rows_affected()))
    }

    /// Settles expired leases (cancelled, or out of attempts), then claims the oldest
    /// claimable job for `req.worker` and records the run; one transaction.
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn claim(&self, req: &ClaimRequest<'_>) -> Result<Option<Claimed>, sqlx::Error> {
        in_transaction!(self, |tx, engine| {
            sqlx::query(
                "UPDATE jobs SET status = 'cancelled', error = $1, finished_at = $2, \
                 lease_owner = NULL \
                 WHERE status = 'running' AND lease_expires_at < $3 AND cancel_requested = 1",
            )
            .bind(req.cancelled_problem)
            .bind(req.stamp)
            .bind(req.now)
            .execute(&mut *tx)
            .await?;
            sqlx::query(
                "UPDATE jobs SET status = 'failed', error = $1, finished_at = $2, \
                 lease_owner = NULL \
                 WHERE status = 'running' AND lease_expires_at < $3 AND attempts >= $4",
            )
            .bind(req.abandoned_problem)
            .bind(req.stamp)
            .bind(req.now)
            .bind(req.max_attempts)
            .execute(&mut *tx)
            .await?;
            let sql = match engine {
                Engine::Sqlite => CLAIM_SQLITE,
                Engine::Postgres => CLAIM_POSTGRES,
            };
            let claimed: Option<Claimed> = sqlx::query_as(sql)
                .bind(req.worker)
                .bind(req.lease_until)
                .bind(req.stamp)
                .bind(req.now)
                .fetch_optional(&mut *tx)
                .await?;
            let Some(mut claimed) = claimed else {
                tx.commit().await?;
                return Ok(None);
            };
            claimed.run_id = sqlx::query_scalar(
                "INSERT INTO solver_runs (job_id, attempt, worker, started_at) \
                 VALUES ($1, $2, $3, $4) RETURNING id",
            )
            .bind(&claimed.id)
            .bind(claimed.attempt)
            .bind(req.worker)
            .bind(req.stamp)
            .fetch_one(&mut *tx)
            .await?;
            tx.commit().await?;
            Ok(Some(claimed))
        })
    }

    /// The bytes of mesh `id` as uploaded, for a worker.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn mesh_bytes(&self, id: &str) -> Result<Option<Vec<u8>>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_scalar(
            "SELECT u.bytes FROM meshes m JOIN uploads u ON u.id = m.upload_id WHERE m.id = $1",
        )
        .bind(id)
        .fetch_optional(p)
        .await)
    }

    /// Frames `[0, count)` of sequence `id`, in order, for a worker.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn input_frames(&self, id: &str, count: i64) -> Result<Vec<InputFrame>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_as(
            "SELECT idx, time, points FROM frames WHERE sequence_id = $1 AND idx < $2 \
             ORDER BY idx",
        )
        .bind(id)
        .bind(count)
        .fetch_all(p)
        .await)
    }

    /// Writes a running job's progress and renews its lease to `lease_until`:
    /// `Some(cancel_requested)` while `worker` holds the lease, `None` once it does not.
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn heartbeat(
        &self,
        id: &str,
        worker: &str,
        lease_until: f64,
        (done, total, iteration): (i64, i64, i64),
    ) -> Result<Option<bool>, sqlx::Error> {
        let row: Option<i64> = on_write!(self, |p| sqlx::query_scalar(
            "UPDATE jobs SET lease_expires_at = $1, frames_done = $2, frames_total = $3, \
             iteration = $4 WHERE id = $5 AND lease_owner = $6 AND status = 'running' \
             RETURNING cancel_requested",
        )
        .bind(lease_until)
        .bind(done)
        .bind(total)
        .bind(iteration)
        .bind(id)
        .bind(worker)
        .fetch_optional(p)
        .await)?;
        Ok(row.map(|c| c != 0))
    }

    /// Records how job `id`'s run ended, in one transaction, if `worker` still holds its
    /// lease; `Ok(false)` if not (then nothing is written).
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn finish_job(
        &self,
        id: &str,
        worker: &str,
        now: &str,
        finish: &Finish<'_>,
    ) -> Result<bool, sqlx::Error> {
        const OWNED: &str = "WHERE id = $1 AND lease_owner = $2 AND status = 'running'";
        let (sql, detail) = match finish {
            Finish::Succeeded { .. } => (
                "UPDATE jobs SET status = 'succeeded', finished_at = $3, lease_owner = NULL, \
                 frames_done = frames_total, error = NULL",
                None,
            ),
            Finish::Requeue => (
                "UPDATE jobs SET status = 'queued', lease_owner = NULL, \
                 lease_expires_at = NULL, \
                 attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END, \
                 finished_at = $3",
                None,
            ),
            Finish::Failed(problem) => (
                "UPDATE jobs SET status = 'failed', finished_at = $3, lease_owner = NULL, \
                 error = $4",
                Some(*problem),
            ),
            Finish::Cancelled(problem) => (
                "UPDATE jobs SET status = 'cancelled', finished_at = $3, lease_owner = NULL, \
                 error = $4",
                Some(*problem),
            ),
        };
        let sql = format!("{sql} {OWNED}");
        in_transaction!(self, |tx, engine| {
            let mut update = sqlx::query(&sql).bind(id).bind(worker);
            // A requeued job keeps no finish time: the statement sets it to NULL.
            update = match finish {
                Finish::Requeue => update.bind(None::<&str>),
                _ => update.bind(now),
            };
            if let Some(problem) = detail {
                update = update.bind(problem);
            }
            if update.execute(&mut *tx).await?.rows_affected() == 0 {
                return Ok(false);
            }
            if matches!(finish, Finish::Requeue) && engine == Engine::Postgres {
                notify!(tx, JOBS_CHANNEL, id);
            }
            if let Finish::Succeeded {
                summary,
                glb,
                frames,
            } = finish
            {
                sqlx::query(
                    "INSERT INTO results (job_id, summary, glb) VALUES ($1, $2, $3) \
                     ON CONFLICT (job_id) DO UPDATE SET summary = excluded.summary, \
                     glb = excluded.glb",
                )
                .bind(id)
                .bind(*summary)
                .bind(*glb)
                .execute(&mut *tx)
                .await?;
                sqlx::query("DELETE FROM result_frames WHERE job_id = $1")
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                for f in *frames {
                    sqlx::query(
                        "INSERT INTO result_frames (job_id, idx, time, vertices, \
                         outlier_probability, vertex_of_observation) \
                         VALUES ($1, $2, $3, $4, $5, $6)",
                    )
                    .bind(id)
                    .bind(f.idx)
                    .bind(f.time)
                    .bind(&f.vertices)
                    .bind(&f.outlier_probability)
                    .bind(&f.vertex_of_observation)
                    .execute(&mut *tx)
                    .await?;
                }
            }
            tx.commit().await?;
            Ok(true)
        })
    }

    /// Notes when run `run_id` ended and how (`outcome`).
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn finish_run(
        &self,
        run_id: i64,
        outcome: &str,
        now: &str,
    ) -> Result<(), sqlx::Error> {
        on_write!(self, |p| sqlx::query(
            "UPDATE solver_runs SET finished_at = $1, outcome = $2 WHERE id = $3"
        )
        .bind(now)
        .bind(outcome)
        .bind(run_id)
        .execute(p)
        .await
        .map(|_| ()))
    }
}
