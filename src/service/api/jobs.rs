//! `/v1/jobs`: submission, status, cancellation, progress events and results.

use std::collections::VecDeque;
use std::convert::Infallible;
use std::time::Duration;

use axum::extract::{Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::meshes::find_mesh;
use super::sequences::find_sequence;
use super::{BodyRoute, Page, binary, created, json_body, page_of, read_body};
use crate::io::result::FrameDocument;
use crate::service::AppState;
use crate::service::auth::Owner;
use crate::service::config::JobLimits;
use crate::service::db::jobs::{Cancelled, JobRow, NewJob, Submitted};
use crate::service::db::{decode_f32, decode_points, decode_vertex_ids, now_rfc3339, sha256_hex};
use crate::service::problem::{ApiError, ApiResult, Problem};
use crate::solver::{AUTO_CLUSTERS, Clusters, SolverError, SolverParams};

/// Where a job is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobStatus {
    /// Waiting for a worker.
    Queued,
    /// A worker holds its lease and runs the solver.
    Running,
    /// Finished; the result is available.
    Succeeded,
    /// Finished with an error (`error` says why).
    Failed,
    /// Cancelled by a client.
    Cancelled,
}

impl JobStatus {
    /// Its name in the API and the store.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Cancelled => "cancelled",
        }
    }

    /// Every status, in life order.
    pub const ALL: [JobStatus; 5] = [
        Self::Queued,
        Self::Running,
        Self::Succeeded,
        Self::Failed,
        Self::Cancelled,
    ];

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.as_str() == s)
    }

    /// Whether the job will not change any more.
    pub fn is_final(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }
}

/// A job submission.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct JobRequest {
    /// The reference mesh.
    pub mesh_id: String,
    /// The sequence; the job uses the frames it has now.
    pub sequence_id: String,
    /// Solver parameters; each missing one takes the solver's default.
    #[serde(default)]
    pub params: Option<SolverParams>,
}

/// Progress of a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct ProgressDoc {
    /// Processed frames whose EM has finished (with `restarts`, counted on over the
    /// solves).
    pub frames_done: usize,
    /// Frames to process in all (every `frame_step`-th, once per restart).
    pub frames_total: usize,
    /// Iteration of the current frame's EM.
    pub iteration: usize,
}

/// Links of a job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobUrls {
    /// The job.
    #[serde(rename = "self")]
    pub self_: String,
    /// Its Server-Sent Events.
    pub events: String,
    /// Cancel it.
    pub cancel: String,
    /// The result summary (once succeeded).
    pub result: String,
    /// A processed frame in full: replace `{index}` with the sequence's frame index.
    pub frames: String,
    /// The skinned, animated GLB (once succeeded).
    pub skinned_glb: String,
}

/// A job: the API resource and the queue entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobDoc {
    /// Its id.
    pub id: String,
    /// Where it is in its life.
    pub status: JobStatus,
    /// The reference mesh.
    pub mesh_id: String,
    /// The sequence.
    pub sequence_id: String,
    /// Frames of the sequence the job uses (those it had at submission).
    pub frame_count: usize,
    /// Solver parameters, defaults filled in.
    pub params: SolverParams,
    /// Progress of the current (or last) run.
    pub progress: ProgressDoc,
    /// Times a worker claimed it.
    pub attempts: u32,
    /// Whether a cancellation was asked for while it ran.
    pub cancel_requested: bool,
    /// Why it failed or was cancelled; `null` otherwise.
    pub error: Option<Problem>,
    /// Submission time, RFC 3339 UTC.
    pub created_at: String,
    /// First claim time.
    pub started_at: Option<String>,
    /// Time it reached a final status.
    pub finished_at: Option<String>,
    /// Related URLs.
    pub urls: JobUrls,
}

fn decode_error(column: &str, e: impl std::error::Error + Send + Sync + 'static) -> sqlx::Error {
    sqlx::Error::ColumnDecode {
        index: column.into(),
        source: Box::new(e),
    }
}

/// A job from its row.
pub fn job_of(row: &JobRow) -> Result<JobDoc, sqlx::Error> {
    let status = JobStatus::parse(&row.status).ok_or_else(|| sqlx::Error::ColumnDecode {
        index: "status".into(),
        source: format!("unknown status `{}`", row.status).into(),
    })?;
    let params = serde_json::from_str(&row.params).map_err(|e| decode_error("params", e))?;
    let error = row
        .error
        .as_deref()
        .map(serde_json::from_str)
        .transpose()
        .map_err(|e| decode_error("error", e))?;
    let base = format!("/v1/jobs/{}", row.id);
    Ok(JobDoc {
        id: row.id.clone(),
        status,
        mesh_id: row.mesh_id.clone(),
        sequence_id: row.sequence_id.clone(),
        frame_count: row.frame_count as usize,
        params,
        progress: ProgressDoc {
            frames_done: row.frames_done as usize,
            frames_total: row.frames_total as usize,
            iteration: row.iteration as usize,
        },
        attempts: row.attempts as u32,
        cancel_requested: row.cancel_requested != 0,
        error,
        created_at: row.created_at.clone(),
        started_at: row.started_at.clone(),
        finished_at: row.finished_at.clone(),
        urls: JobUrls {
            self_: base.clone(),
            events: format!("{base}/events"),
            cancel: format!("{base}/cancel"),
            result: format!("{base}/result"),
            frames: format!("{base}/frames/{{index}}"),
            skinned_glb: format!("{base}/skinned.glb"),
        },
    })
}

/// The job `id` of `owner`, if any.
pub async fn find_job(state: &AppState, owner: &str, id: &str) -> ApiResult<Option<JobDoc>> {
    let row = state.db.find_job(owner, id).await?;
    Ok(row.as_ref().map(job_of).transpose()?)
}

async fn job_or_404(state: &AppState, owner: &Owner, id: &str) -> ApiResult<JobDoc> {
    find_job(state, owner.as_str(), id)
        .await?
        .ok_or_else(|| ApiError::not_found("job", id))
}

/// What tells a retry from another request under one `Idempotency-Key`: the SHA-256 of
/// the body as the client sent it, with object keys sorted and no whitespace. It is taken
/// before the server fills in defaults, so a retry after an upgrade that changed a default
/// is still the same request.
fn request_hash(body: &[u8]) -> ApiResult<String> {
    fn canonical(v: &serde_json::Value, out: &mut String) {
        match v {
            serde_json::Value::Object(map) => {
                let mut entries: Vec<_> = map.iter().collect();
                entries.sort_by(|a, b| a.0.cmp(b.0));
                out.push('{');
                for (i, (k, v)) in entries.into_iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    out.push_str(&serde_json::Value::from(k.as_str()).to_string());
                    out.push(':');
                    canonical(v, out);
                }
                out.push('}');
            }
            serde_json::Value::Array(items) => {
                out.push('[');
                for (i, v) in items.iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    canonical(v, out);
                }
                out.push(']');
            }
            scalar => out.push_str(&scalar.to_string()),
        }
    }
    let value: serde_json::Value =
        serde_json::from_slice(body).map_err(|e| ApiError::bad_request(e.to_string()))?;
    let mut text = String::new();
    canonical(&value, &mut text);
    Ok(sha256_hex(text.as_bytes()))
}

/// Longest `Idempotency-Key` accepted.
const MAX_IDEMPOTENCY_KEY: usize = 255;

fn idempotency_key(headers: &HeaderMap) -> ApiResult<Option<String>> {
    let Some(v) = headers.get("idempotency-key") else {
        return Ok(None);
    };
    let key = v
        .to_str()
        .ok()
        .filter(|k| !k.is_empty() && k.len() <= MAX_IDEMPOTENCY_KEY)
        .ok_or_else(|| {
            ApiError::invalid(
                "Idempotency-Key",
                format!("must be 1 to {MAX_IDEMPOTENCY_KEY} visible ASCII characters"),
            )
        })?;
    Ok(Some(key.to_string()))
}

/// `Retry-After` of a 429 for a full queue, in seconds.
const QUEUE_FULL_RETRY_SECONDS: u32 = 10;

/// Requires the body and its `params` to be JSON objects (serde would otherwise take an
/// array positionally: `["mesh", "sequence"]`, `"params": [3]`).
fn check_job_shape(body: &[u8]) -> ApiResult<()> {
    let value: serde_json::Value = serde_json::from_slice(body)
        .map_err(|e| ApiError::bad_request(format!("malformed JSON: {e}")))?;
    let Some(object) = value.as_object() else {
        return Err(ApiError::invalid("body", "must be a JSON object"));
    };
    match object.get("params") {
        None | Some(serde_json::Value::Null | serde_json::Value::Object(_)) => Ok(()),
        Some(_) => Err(ApiError::invalid("params", "must be a JSON object")),
    }
}

/// Refuses parameters over the configured caps (before the solver's own validation).
fn check_param_caps(p: &SolverParams, caps: &JobLimits) -> ApiResult<()> {
    if p.clusters == Clusters::Auto && AUTO_CLUSTERS > caps.max_clusters {
        return Err(ApiError::over_limit(
            "params.clusters",
            "max_clusters",
            caps.max_clusters,
            format!(
                "\"auto\" learns up to {AUTO_CLUSTERS} parts, over this server's limit of {}: \
                 give a count",
                caps.max_clusters
            ),
        ));
    }
    let count = match p.clusters {
        Clusters::Count(k) => k,
        Clusters::Auto => 0,
    };
    let checks = [
        ("clusters", "max_clusters", count, caps.max_clusters),
        (
            "max_iterations",
            "max_iterations",
            p.max_iterations,
            caps.max_iterations,
        ),
        ("window", "max_window", p.window, caps.max_window),
        ("restarts", "max_restarts", p.restarts, caps.max_restarts),
    ];
    for (field, limit, value, max) in checks {
        if value > max {
            return Err(ApiError::over_limit(
                &format!("params.{field}"),
                limit,
                max,
                format!("{value} is over this server's limit of {max}"),
            ));
        }
    }
    Ok(())
}

/// Submit a job.
#[utoipa::path(
    post,
    path = "/v1/jobs",
    tag = "jobs",
    params(("Idempotency-Key" = Option<String>, Header,
            description = "A retried submission with the same key and body returns the same job")),
    request_body(content = JobRequest, content_type = "application/json"),
    responses(
        (status = 202, description = "Queued (or the job an earlier submission with this Idempotency-Key made)",
         body = JobDoc, headers(("Location" = String, description = "The job's URL"))),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body over the route's limit (`limit`: `max_job_bytes`)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unknown mesh or sequence (another key's counts as unknown), invalid parameter or one over a cap (`limit`: `max_clusters`, `max_iterations`, `max_window`, `max_restarts`), or an Idempotency-Key reused with another body; `errors` names the field",
         body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "The key has `max_queued_jobs_per_key` jobs queued already; retry after `Retry-After` seconds",
         body = Problem, content_type = "application/problem+json",
         headers(("Retry-After" = u32, description = "Seconds to wait"))),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn create_job(
    State(state): State<AppState>,
    owner: Owner,
    request: Request,
) -> ApiResult<Response> {
    let ct = super::content_type(request.headers());
    if !super::is_json(ct.as_deref()) {
        return Err(ApiError::unsupported_media_type(
            ct.as_deref(),
            &["application/json"],
        ));
    }
    let (head, body) = read_body(&state, BodyRoute::Job, request).await?;
    let headers = head.headers;
    super::check_json_syntax(&body)?;
    check_job_shape(&body)?;
    let request: JobRequest = json_body(&headers, &body)?;
    let solver_params = request.params.clone().unwrap_or_default();
    let key = idempotency_key(&headers)?;
    check_param_caps(&solver_params, &state.config.job_limits)?;
    let mesh = find_mesh(&state, owner.as_str(), &request.mesh_id)
        .await?
        .ok_or_else(|| {
            ApiError::invalid("mesh_id", format!("no mesh with id `{}`", request.mesh_id))
        })?;
    let sequence = find_sequence(&state, owner.as_str(), &request.sequence_id)
        .await?
        .ok_or_else(|| {
            ApiError::invalid(
                "sequence_id",
                format!("no sequence with id `{}`", request.sequence_id),
            )
        })?;
    if sequence.frame_count == 0 {
        return Err(ApiError::invalid(
            "sequence_id",
            format!("sequence `{}` has no frames yet", sequence.id),
        ));
    }
    if let Err(SolverError::InvalidParameter { field, message }) =
        solver_params.validate(mesh.vertex_count)
    {
        return Err(ApiError::invalid(format!("params.{field}"), message));
    }
    let params = serde_json::to_string(&solver_params).map_err(|e| ApiError::internal(&e))?;
    let hash = request_hash(&body)?;
    let id = uuid::Uuid::new_v4().to_string();
    let max_queued = state.config.job_limits.max_queued_per_key;
    let submitted = state
        .db
        .create_job(&NewJob {
            id: &id,
            owner: owner.as_str(),
            mesh_id: &mesh.id,
            sequence_id: &sequence.id,
            params: &params,
            idempotency_key: key.as_deref(),
            request_hash: &hash,
            created_at: &now_rfc3339(),
            max_queued,
            frame_step: solver_params.frame_step as u64,
            restarts: solver_params.restarts as u64,
        })
        .await?;
    match submitted {
        Submitted::Created => {}
        Submitted::Existing {
            id,
            request_hash: existing_hash,
        } => {
            if existing_hash.as_deref() != Some(hash.as_str()) {
                return Err(ApiError::invalid(
                    "Idempotency-Key",
                    format!("key already used by job `{id}` with another body"),
                ));
            }
            let job = job_or_404(&state, &owner, &id).await?;
            let mut r = created(StatusCode::ACCEPTED, &job.urls.self_, &job);
            r.headers_mut()
                .insert("idempotent-replayed", HeaderValue::from_static("true"));
            return Ok(r);
        }
        Submitted::QueueFull(queued) => {
            return Err(ApiError::too_many(
                "max_queued_jobs_per_key",
                max_queued,
                format!(
                    "this key has {queued} jobs queued, the limit of {max_queued} \
                     (max_queued_jobs_per_key); retry once some have started"
                ),
                QUEUE_FULL_RETRY_SECONDS,
            ));
        }
        Submitted::InputGone(what) => {
            return Err(ApiError::invalid(
                format!("{what}_id"),
                format!("the {what} was just deleted"),
            ));
        }
    }
    state.wake.notify_one();
    let job = job_or_404(&state, &owner, &id).await?;
    Ok(created(StatusCode::ACCEPTED, &job.urls.self_, &job))
}

/// Filters and paging of the job listing.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct JobsQuery {
    /// Only jobs with this status.
    pub status: Option<JobStatus>,
    /// Items per page, 1 to 200 (default 50).
    #[param(minimum = 1, maximum = 200)]
    pub page_size: Option<u32>,
    /// `next_page_token` of the previous page.
    #[param(pattern = "^[0-9]{1,18}$")]
    pub page_token: Option<String>,
    /// `oldest` first (the default) or `newest` first; a token goes on in the order it came from.
    pub order: Option<super::Order>,
}

/// List jobs, oldest first (or newest first with `order=newest`).
#[utoipa::path(
    get,
    path = "/v1/jobs",
    tag = "jobs",
    params(JobsQuery),
    responses(
        (status = 200, description = "A page of jobs", body = Page<JobDoc>),
        (status = 400, description = "Malformed query (e.g. an unknown status)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Bad page size or token", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn list_jobs(
    State(state): State<AppState>,
    owner: Owner,
    Query(q): Query<JobsQuery>,
) -> ApiResult<axum::Json<Page<JobDoc>>> {
    let b = super::PageQuery {
        page_size: q.page_size,
        page_token: q.page_token.clone(),
        order: q.order,
    }
    .bounds()?;
    let rows = state
        .db
        .list_jobs(owner.as_str(), q.status.map(JobStatus::as_str), b.page())
        .await?;
    let rows = rows
        .iter()
        .map(|r| Ok((r.seq, job_of(r)?)))
        .collect::<Result<Vec<_>, sqlx::Error>>()?;
    Ok(axum::Json(page_of(rows, b.size)))
}

/// One job.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}",
    tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "The job", body = JobDoc),
        (status = 404, description = "No such job", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn get_job(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<JobDoc>> {
    job_or_404(&state, &owner, &id).await.map(axum::Json)
}

/// Cancel a job: a queued one at once, a running one at its next iteration.
#[utoipa::path(
    post,
    path = "/v1/jobs/{id}/cancel",
    tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "Cancelled (it was queued)", body = JobDoc),
        (status = 202, description = "Cancellation requested (it is running; it stops at its next iteration)", body = JobDoc),
        (status = 404, description = "No such job", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The job has already finished", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn cancel_job(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let problem = serde_json::to_string(&cancelled_problem()).unwrap_or_default();
    let code = match state
        .db
        .cancel_job(owner.as_str(), &id, &problem, &now_rfc3339())
        .await?
    {
        Cancelled::Now => StatusCode::OK,
        Cancelled::Requested => StatusCode::ACCEPTED,
        Cancelled::NotFound => return Err(ApiError::not_found("job", &id)),
        Cancelled::Finished(status) => {
            return Err(ApiError::conflict(format!(
                "job `{id}` has already finished ({status})"
            )));
        }
    };
    state.signal_cancel(&id);
    let job = job_or_404(&state, &owner, &id).await?;
    Ok((code, axum::Json(job)).into_response())
}

/// The problem object of a job cancelled by a client.
pub fn cancelled_problem() -> Problem {
    ApiError::new(
        StatusCode::CONFLICT,
        "cancelled",
        "the job was cancelled by a client",
    )
    .into_problem()
}

/// How often an event stream looks at its job.
const EVENT_POLL: Duration = Duration::from_millis(150);

struct EventCursor {
    state: AppState,
    owner: Owner,
    id: String,
    status: Option<JobStatus>,
    progress: Option<ProgressDoc>,
    pending: VecDeque<Event>,
    first: bool,
    done: bool,
}

fn event(name: &str, data: &impl Serialize) -> Event {
    Event::default()
        .event(name)
        .data(serde_json::to_string(data).unwrap_or_default())
}

impl EventCursor {
    /// Looks at the job once and queues what changed.
    async fn poll(&mut self) {
        let job = match find_job(&self.state, self.owner.as_str(), &self.id).await {
            Ok(Some(job)) => job,
            Ok(None) => {
                self.pending.push_back(event(
                    "done",
                    &serde_json::json!({"id": self.id, "status": "deleted"}),
                ));
                self.done = true;
                return;
            }
            // A busy database: try again at the next tick.
            Err(_) => return,
        };
        if self.status != Some(job.status) {
            self.status = Some(job.status);
            self.pending.push_back(event("status", &job));
        }
        if self.progress != Some(job.progress) {
            self.progress = Some(job.progress);
            self.pending.push_back(event("progress", &job.progress));
        }
        if job.status.is_final() {
            self.pending.push_back(event("done", &job));
            self.done = true;
        }
    }

    async fn next(mut self) -> Option<(Result<Event, Infallible>, Self)> {
        loop {
            if let Some(e) = self.pending.pop_front() {
                return Some((Ok(e), self));
            }
            if self.done {
                return None;
            }
            if !self.first {
                let mut shutdown = self.state.shutdown.clone();
                tokio::select! {
                    () = tokio::time::sleep(EVENT_POLL) => {},
                    _ = shutdown.wait_for(|s| *s) => return None,
                }
            }
            self.first = false;
            self.poll().await;
        }
    }
}

/// Server-Sent Events of a job: `status` (with the job), `progress` (throttled), and a last
/// `done` (with the final job), then the stream closes. The current state comes first.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/events",
    tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "An event stream: `status`, `progress`, then `done`",
         body = String, content_type = "text/event-stream"),
        (status = 404, description = "No such job", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn job_events(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    job_or_404(&state, &owner, &id).await?;
    let cursor = EventCursor {
        state,
        owner,
        id,
        status: None,
        progress: None,
        pending: VecDeque::new(),
        first: true,
        done: false,
    };
    let stream = futures_util::stream::unfold(cursor, EventCursor::next);
    Ok(Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response())
}

async fn succeeded_job(state: &AppState, owner: &Owner, id: &str) -> ApiResult<JobDoc> {
    let job = job_or_404(state, owner, id).await?;
    if job.status != JobStatus::Succeeded {
        return Err(ApiError::conflict(format!(
            "job `{id}` is {}; its result exists once it has succeeded",
            job.status.as_str()
        )));
    }
    Ok(job)
}

/// The result summary: parts, weights β, labels and every frame's transforms.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/result",
    tag = "results",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "The result document: `job_id`, `vertex_count`, `clusters`, \
          `parts`, `weights` (V rows of K), `labels`, `frames` (transforms, fit statistics and the \
          number of parts in use), `part_events` (parts re-seeded, retired, merged and split, \
          with their frames), `seed` (the seed of the solve kept) and `restarts` (with \
          `params.restarts` above 1: every solve's `seed`, `mean_rms`, `roughness` and `score`)",
         body = Object),
        (status = 404, description = "No such job", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The job has not succeeded (yet)", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn job_result(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    succeeded_job(&state, &owner, &id).await?;
    let summary = state.db.result_summary(&id).await?;
    let summary = summary
        .ok_or_else(|| ApiError::internal(&format!("job {id} succeeded without a result")))?;
    let mut r = Response::new(axum::body::Body::from(summary));
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    Ok(r)
}

/// One processed frame in full: the deformed reference and per-observation results.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/frames/{index}",
    tag = "results",
    params(
        ("id" = String, Path, description = "Job id"),
        ("index" = u32, Path, description = "The sequence's frame index", minimum = 0, maximum = 2147483647),
    ),
    responses(
        (status = 200, description = "`index`, `time`, `vertices` (V × [x, y, z]), \
          `outlier_probability` and `vertex_of_observation` (one per observation, upload order)",
         body = Object),
        (status = 400, description = "The index is not a number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such job, or the job did not process this frame", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The job has not succeeded (yet)", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn job_frame(
    State(state): State<AppState>,
    owner: Owner,
    Path((id, index)): Path<(String, u32)>,
) -> ApiResult<axum::Json<FrameDocument>> {
    succeeded_job(&state, &owner, &id).await?;
    let row = state
        .db
        .result_frame(&id, i64::from(index))
        .await?
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                "not-found",
                format!("job `{id}` did not process frame {index}"),
            )
        })?;
    let corrupt = || ApiError::internal(&format!("corrupt result blob for job {id} frame {index}"));
    let vertices = decode_points(&row.vertices).ok_or_else(corrupt)?;
    let outliers = decode_f32(&row.outlier_probability).ok_or_else(corrupt)?;
    let owners = decode_vertex_ids(&row.vertex_of_observation).ok_or_else(corrupt)?;
    Ok(axum::Json(FrameDocument {
        index: index as usize,
        time: row.time,
        vertices: vertices.iter().map(|p| [p.x, p.y, p.z]).collect(),
        outlier_probability: outliers.into_iter().map(f64::from).collect(),
        vertex_of_observation: owners,
    }))
}

/// The skinned, animated GLB of the result.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/skinned.glb",
    tag = "results",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "glTF binary: the mesh skinned to one joint per part, animated through the frames",
         body = super::meshes::BinaryBody, content_type = "model/gltf-binary"),
        (status = 404, description = "No such job", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The job has not succeeded (yet)", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn skinned_glb(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    succeeded_job(&state, &owner, &id).await?;
    let glb = state.db.result_glb(&id).await?;
    let glb =
        glb.ok_or_else(|| ApiError::internal(&format!("job {id} succeeded without a GLB")))?;
    Ok(binary("model/gltf-binary", glb))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_request_hash_is_of_the_body_as_sent_not_of_the_defaults() {
        let a = br#"{"mesh_id": "m", "sequence_id": "s", "params": {"clusters": 3, "seed": 1}}"#;
        let reordered = br#"{"params":{"seed":1,"clusters":3},"sequence_id":"s","mesh_id":"m"}"#;
        assert_eq!(request_hash(a).unwrap(), request_hash(reordered).unwrap());
        let other =
            br#"{"mesh_id": "m", "sequence_id": "s", "params": {"clusters": 2, "seed": 1}}"#;
        assert_ne!(request_hash(a).unwrap(), request_hash(other).unwrap());
        // Stating a default is another body: the hash never sees the server's defaults.
        let stated = br#"{"mesh_id": "m", "sequence_id": "s", "params": {"clusters": 3, "seed": 1,
                         "window": 3}}"#;
        assert_ne!(request_hash(a).unwrap(), request_hash(stated).unwrap());
    }
}
