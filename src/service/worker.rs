//! The queue's workers: lease-based claims, heartbeats, and the solver on a rayon pool.
//!
//! A worker claims the oldest claimable job with one `UPDATE … RETURNING` that sets a
//! lease (owner, expiry). While the solver runs on the dedicated rayon pool (through
//! `spawn_blocking`, never on tokio's threads), the worker writes progress at most every
//! `progress_interval` and renews the lease; every write names the lease owner, so a
//! worker that lost its lease writes nothing more. A job whose lease expired is claimed
//! again, up to `max_attempts` claims, then fails. Cancellation reaches the solver through
//! its observer, checked every iteration; so does the wall-clock limit of a run
//! (`--job-timeout-seconds`): a run over it is stopped at its next iteration and the job
//! fails with a problem that names the limit, which frees the worker.

use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use axum::http::StatusCode;
use rayon::ThreadPool;
use tokio::sync::watch;

use super::AppState;
use super::api::jobs::cancelled_problem;
use super::db::jobs::{ClaimRequest, Claimed, Finish, ResultFrame};
use super::db::{decode_points, encode_f32, encode_points, encode_vertex_ids, now_rfc3339};
use super::problem::{ApiError, FieldError, Problem};
use crate::geometry::Frame;
use crate::io::result::ResultDocument;
use crate::solver::{Control, Observer, Progress, SolverError, SolverParams, solve};

/// The worker loop: claim, run, repeat, until shutdown.
pub async fn run(state: AppState, pool: Arc<ThreadPool>, index: usize) {
    let owner = format!("{}/{index}", uuid::Uuid::new_v4());
    let mut shutdown = state.shutdown.clone();
    loop {
        let stopping = *shutdown.borrow();
        if stopping {
            break;
        }
        match claim(&state, &owner).await {
            Ok(Some(job)) => execute(&state, &pool, &owner, job).await,
            Ok(None) => {
                tokio::select! {
                    () = state.wake.notified() => {},
                    () = tokio::time::sleep(state.config.poll_interval) => {},
                    _ = shutdown.wait_for(|s| *s) => break,
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, worker = %owner, "claim failed; retrying");
                tokio::time::sleep(state.config.poll_interval).await;
            }
        }
    }
    tracing::debug!(worker = %owner, "worker stopped");
}

fn problem_json(p: &Problem) -> String {
    serde_json::to_string(p).unwrap_or_default()
}

/// Settles expired leases (cancelled, or out of attempts), then claims the oldest job.
async fn claim(state: &AppState, owner: &str) -> Result<Option<Claimed>, sqlx::Error> {
    let now = state.db.clock().await?;
    let max = i64::from(state.config.max_attempts);
    let abandoned = ApiError::new(
        StatusCode::INTERNAL_SERVER_ERROR,
        "abandoned",
        format!(
            "the job's worker stopped without finishing it {max} times (crash, kill or lost \
             lease); it is not tried again"
        ),
    )
    .into_problem();
    state
        .db
        .claim(&ClaimRequest {
            worker: owner,
            now,
            stamp: &now_rfc3339(),
            lease_until: now + state.config.lease.as_secs_f64(),
            max_attempts: max,
            cancelled_problem: &problem_json(&cancelled_problem()),
            abandoned_problem: &problem_json(&abandoned),
        })
        .await
}

/// What a run computed, ready to store.
struct Computed {
    summary: String,
    glb: Vec<u8>,
    frames: Vec<ResultFrame>,
}

/// How a run ended.
enum Outcome {
    Succeeded(Computed),
    Failed(Problem),
    Cancelled,
}

/// Why the worker stopped the solver itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stop {
    None,
    LeaseLost,
    Shutdown,
    Timeout,
}

/// The problem of a job stopped by the wall-clock limit.
pub fn timeout_problem(limit: std::time::Duration) -> Problem {
    let secs = limit.as_secs_f64();
    ApiError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        "job-timeout",
        format!("job exceeded the wall-clock limit of {secs} s (job_timeout_seconds)"),
    )
    .with_limit("job_timeout_seconds", limit.as_secs() as usize)
    .into_problem()
}

struct JobObserver {
    progress: watch::Sender<Option<Progress>>,
    cancel: Arc<AtomicBool>,
}

impl Observer for JobObserver {
    fn on_iteration(&mut self, p: &Progress) -> Control {
        self.progress.send_replace(Some(*p));
        if self.cancel.load(Ordering::Relaxed) {
            Control::Cancel
        } else {
            Control::Continue
        }
    }
}

async fn load_inputs(state: &AppState, job: &Claimed) -> Result<(Vec<u8>, Vec<Frame>), Problem> {
    let internal = |e: &dyn std::fmt::Display| ApiError::internal(e).into_problem();
    let mesh = state
        .db
        .mesh_bytes(&job.mesh_id)
        .await
        .map_err(|e| internal(&e))?;
    let mesh = mesh.ok_or_else(|| {
        ApiError::new(
            StatusCode::CONFLICT,
            "input-gone",
            format!("mesh `{}` no longer exists", job.mesh_id),
        )
        .into_problem()
    })?;
    let rows = state
        .db
        .input_frames(&job.sequence_id, job.frame_count)
        .await
        .map_err(|e| internal(&e))?;
    if rows.len() as i64 != job.frame_count {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "input-gone",
            format!(
                "sequence `{}` holds {} of the job's {} frames",
                job.sequence_id,
                rows.len(),
                job.frame_count
            ),
        )
        .into_problem());
    }
    let mut frames = Vec::with_capacity(rows.len());
    for r in rows {
        let points = decode_points(&r.points)
            .ok_or_else(|| internal(&format!("corrupt points blob of frame {}", r.idx)))?;
        frames.push(Frame {
            time: r.time,
            points,
        });
    }
    Ok((mesh, frames))
}

fn solver_problem(e: &SolverError) -> Problem {
    let (location, frame) = match e {
        SolverError::InvalidParameter { field, .. } => (format!("params.{field}"), None),
        SolverError::InvalidMesh(_) => ("mesh".to_string(), None),
        SolverError::InvalidFrame { frame, .. } => (format!("frame {frame}"), Some(*frame)),
        SolverError::NoFrames => ("sequence".to_string(), None),
        SolverError::Cancelled { .. } => ("job".to_string(), None),
    };
    ApiError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        "solver-error",
        e.to_string(),
    )
    .with_errors(vec![FieldError {
        location,
        message: e.to_string(),
        frame,
    }])
    .into_problem()
}

/// Runs the solver and prepares everything to store (on the rayon pool).
fn compute(
    job_id: String,
    mesh_bytes: &[u8],
    frames: &[Frame],
    params: &SolverParams,
    limits: &crate::io::Limits,
    observer: &mut JobObserver,
) -> Outcome {
    let mesh = match crate::io::mesh::read_mesh(mesh_bytes, limits) {
        Ok(m) => m,
        Err(e) => return Outcome::Failed(ApiError::input(&e).into_problem()),
    };
    let out = match solve(&mesh, frames, params, observer) {
        Ok(out) => out,
        Err(SolverError::Cancelled { .. }) => return Outcome::Cancelled,
        Err(e) => return Outcome::Failed(solver_problem(&e)),
    };
    let glb = crate::io::skinned::write_skinned_glb(&mesh, &out);
    let summary = match serde_json::to_string(&ResultDocument::new(&out, Some(job_id))) {
        Ok(s) => s,
        Err(e) => return Outcome::Failed(ApiError::internal(&e).into_problem()),
    };
    let frames = out
        .frames
        .iter()
        .map(|f| ResultFrame {
            idx: f.index as i64,
            time: f.time,
            vertices: encode_points(&f.deformed),
            outlier_probability: encode_f32(&f.outlier_probability),
            vertex_of_observation: encode_vertex_ids(&f.vertex_of_observation),
        })
        .collect();
    Outcome::Succeeded(Computed {
        summary,
        glb,
        frames,
    })
}

/// A job whose solver panicked or whose task died: the cause goes to the log, not to the
/// client.
fn unexpected_failure() -> Outcome {
    Outcome::Failed(
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "the solver failed unexpectedly; the cause is in the server log",
        )
        .into_problem(),
    )
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic payload".into())
}

/// Runs one claimed job to its end and records the outcome (when the lease is still ours).
async fn execute(state: &AppState, pool: &Arc<ThreadPool>, owner: &str, job: Claimed) {
    let started = Instant::now();
    tracing::info!(job = %job.id, attempt = job.attempt, worker = %owner, "job started");
    let cancel = Arc::new(AtomicBool::new(false));
    if let Ok(mut map) = state.running.lock() {
        map.insert(job.id.clone(), cancel.clone());
    }
    let (outcome, stop) = match load_inputs(state, &job).await {
        Err(problem) => (Outcome::Failed(problem), Stop::None),
        Ok((mesh, frames)) => match serde_json::from_str::<SolverParams>(&job.params) {
            Err(e) => (
                Outcome::Failed(ApiError::internal(&e).into_problem()),
                Stop::None,
            ),
            Ok(params) => supervise(state, pool, owner, &job, mesh, frames, params, cancel).await,
        },
    };
    if let Ok(mut map) = state.running.lock() {
        map.remove(&job.id);
    }
    let label = match (&outcome, stop) {
        (_, Stop::LeaseLost) => "lease_lost",
        (Outcome::Succeeded(_), _) => "succeeded",
        (_, Stop::Shutdown) => "interrupted",
        (Outcome::Failed(_), Stop::Timeout) => "timed_out",
        (Outcome::Failed(_), _) => "failed",
        (Outcome::Cancelled, _) => "cancelled",
    };
    let recorded = record(state, owner, &job, outcome, stop).await;
    let label = match recorded {
        Ok(true) => label,
        Ok(false) => "lease_lost",
        Err(e) => {
            tracing::error!(job = %job.id, error = %e, "could not record the job's outcome");
            "unrecorded"
        }
    };
    if let Err(e) = state.db.finish_run(job.run_id, label, &now_rfc3339()).await {
        tracing::warn!(job = %job.id, error = %e, "could not note the run's end");
    }
    let seconds = started.elapsed().as_secs_f64();
    state.metrics.record_run(label, seconds);
    tracing::info!(job = %job.id, outcome = label, seconds, "job finished");
}

/// Runs the solver on the pool; meanwhile writes progress, renews the lease and watches
/// for cancellation, lease loss and shutdown.
#[allow(clippy::too_many_arguments)]
async fn supervise(
    state: &AppState,
    pool: &Arc<ThreadPool>,
    owner: &str,
    job: &Claimed,
    mesh: Vec<u8>,
    frames: Vec<Frame>,
    params: SolverParams,
    cancel: Arc<AtomicBool>,
) -> (Outcome, Stop) {
    let (progress_tx, mut progress_rx) = watch::channel(None::<Progress>);
    let mut observer = JobObserver {
        progress: progress_tx,
        cancel: cancel.clone(),
    };
    let pool = pool.clone();
    let limits = state.config.limits;
    let job_id = job.id.clone();
    let mut handle = tokio::task::spawn_blocking(move || {
        pool.install(|| {
            std::panic::catch_unwind(AssertUnwindSafe(|| {
                compute(job_id, &mesh, &frames, &params, &limits, &mut observer)
            }))
        })
    });
    let mut stop = Stop::None;
    let mut shutdown = state.shutdown.clone();
    let mut tick = tokio::time::interval(state.config.progress_interval);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let renew_every = state.config.lease / 3;
    let mut last_write = Instant::now();
    let deadline = tokio::time::Instant::now() + state.config.job_timeout;
    let result = loop {
        tokio::select! {
            r = &mut handle => break r,
            () = tokio::time::sleep_until(deadline), if stop == Stop::None => {
                tracing::warn!(job = %job.id, limit = ?state.config.job_timeout, "job over its wall-clock limit; stopping the solver");
                stop = Stop::Timeout;
                cancel.store(true, Ordering::Relaxed);
            }
            _ = tick.tick() => {
                let changed = progress_rx.has_changed().unwrap_or(false);
                if !changed && last_write.elapsed() < renew_every {
                    continue;
                }
                let p = *progress_rx.borrow_and_update();
                match heartbeat(state, owner, &job.id, p).await {
                    Ok(Some(cancel_requested)) => {
                        last_write = Instant::now();
                        if cancel_requested {
                            cancel.store(true, Ordering::Relaxed);
                        }
                    }
                    Ok(None) => {
                        tracing::warn!(job = %job.id, "lease lost; stopping the solver");
                        stop = Stop::LeaseLost;
                        cancel.store(true, Ordering::Relaxed);
                    }
                    Err(e) => tracing::warn!(job = %job.id, error = %e, "heartbeat failed"),
                }
            }
            () = async { let _ = shutdown.wait_for(|s| *s).await; }, if stop == Stop::None => {
                stop = Stop::Shutdown;
                cancel.store(true, Ordering::Relaxed);
            }
        }
    };
    let outcome = match result {
        Ok(Ok(outcome)) => outcome,
        Ok(Err(payload)) => {
            tracing::error!(job = %job.id, panic = %panic_message(payload.as_ref()), "the solver panicked");
            unexpected_failure()
        }
        Err(e) => {
            tracing::error!(job = %job.id, error = %e, "the solver task failed");
            unexpected_failure()
        }
    };
    if stop == Stop::Timeout && !matches!(outcome, Outcome::Succeeded(_)) {
        return (
            Outcome::Failed(timeout_problem(state.config.job_timeout)),
            stop,
        );
    }
    (outcome, stop)
}

/// Writes progress and renews the lease. `Some(cancel_requested)` while the lease is ours,
/// `None` once it is not.
async fn heartbeat(
    state: &AppState,
    owner: &str,
    id: &str,
    p: Option<Progress>,
) -> Result<Option<bool>, sqlx::Error> {
    let (done, total, iteration) = p.map_or((0, 0, 0), |p| {
        (
            p.frames_done as i64,
            p.frames_total as i64,
            p.iteration as i64,
        )
    });
    let lease_until = state.db.clock().await? + state.config.lease.as_secs_f64();
    state
        .db
        .heartbeat(id, owner, lease_until, (done, total, iteration))
        .await
}

/// Stores the outcome in one transaction if the lease is still ours; `Ok(false)` if not.
async fn record(
    state: &AppState,
    owner: &str,
    job: &Claimed,
    outcome: Outcome,
    stop: Stop,
) -> Result<bool, sqlx::Error> {
    if stop == Stop::LeaseLost {
        return Ok(false);
    }
    let cancelled = problem_json(&cancelled_problem());
    let failed;
    let finish = match (&outcome, stop) {
        (Outcome::Succeeded(c), _) => Finish::Succeeded {
            summary: &c.summary,
            glb: &c.glb,
            frames: &c.frames,
        },
        // A graceful stop: back to the queue; this claim does not count as an attempt.
        (_, Stop::Shutdown) => Finish::Requeue,
        (Outcome::Failed(problem), _) => {
            failed = problem_json(problem);
            Finish::Failed(&failed)
        }
        (Outcome::Cancelled, _) => Finish::Cancelled(&cancelled),
    };
    state
        .db
        .finish_job(&job.id, owner, &now_rfc3339(), &finish)
        .await
}
