//! RFC 9457 problem details: every 4xx and 5xx answer of the service.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::io::{InputError, Limits};

/// The media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// An RFC 9457 problem object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Problem {
    /// A URI naming the kind of problem (`urn:rigidity:problem:<kind>`).
    #[serde(rename = "type")]
    pub kind: String,
    /// A short summary of the kind of problem.
    pub title: String,
    /// The HTTP status code.
    pub status: u16,
    /// What went wrong in this occurrence.
    pub detail: String,
    /// For validation problems: each offending field, frame or accessor.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<FieldError>,
    /// For a refusal by a configured cap: its name (`max_points_per_frame`, `max_mesh_bytes`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limit: Option<String>,
    /// For a refusal by a configured cap: its value.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<u64>,
}

/// One validation error: where and what.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FieldError {
    /// The field, frame or accessor concerned (`params.clusters`, `frame 3, point 17`).
    pub location: String,
    /// What is wrong with it.
    pub message: String,
    /// The observation frame concerned, when there is one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<usize>,
}

impl From<&InputError> for FieldError {
    fn from(e: &InputError) -> Self {
        Self {
            location: if e.location.is_empty() {
                "body".into()
            } else {
                e.location.clone()
            },
            message: e.message.clone(),
            frame: e.frame,
        }
    }
}

/// An error answer: a problem object and, for 503, a `Retry-After`.
#[derive(Debug, Clone)]
pub struct ApiError {
    /// The body (boxed: handlers return `Result<_, ApiError>` everywhere).
    pub problem: Box<Problem>,
    /// Seconds for `Retry-After`.
    pub retry_after: Option<u32>,
}

/// The result type of every handler.
pub type ApiResult<T> = Result<T, ApiError>;

impl ApiError {
    /// A problem of `status` with a kind slug, title and detail.
    pub fn new(status: StatusCode, kind: &str, detail: impl Into<String>) -> Self {
        Self {
            problem: Box::new(Problem {
                kind: format!("urn:rigidity:problem:{kind}"),
                title: status.canonical_reason().unwrap_or("Error").to_string(),
                status: status.as_u16(),
                detail: detail.into(),
                errors: Vec::new(),
                limit: None,
                value: None,
            }),
            retry_after: None,
        }
    }

    /// The problem object alone.
    pub fn into_problem(self) -> Problem {
        *self.problem
    }

    /// Adds validation errors.
    pub fn with_errors(mut self, errors: Vec<FieldError>) -> Self {
        self.problem.errors = errors;
        self
    }

    /// 400: the request cannot be read (malformed JSON, bad multipart, bad query).
    pub fn bad_request(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "bad-request", detail)
    }

    /// 404: no `what` with this id.
    pub fn not_found(what: &str, id: &str) -> Self {
        Self::new(
            StatusCode::NOT_FOUND,
            "not-found",
            format!("no {what} with id `{id}`"),
        )
    }

    /// 409: the resource is not in a state that allows the request.
    pub fn conflict(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::CONFLICT, "conflict", detail)
    }

    /// 415: the route does not take this content type.
    pub fn unsupported_media_type(got: Option<&str>, accepted: &[&str]) -> Self {
        let got = got.map_or("no Content-Type".to_string(), |c| format!("`{c}`"));
        Self::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported-media-type",
            format!("{got} is not accepted here; use {}", accepted.join(", ")),
        )
    }

    /// 422: one invalid field.
    pub fn invalid(location: impl Into<String>, message: impl Into<String>) -> Self {
        Self::invalid_in(location.into(), message.into(), None)
    }

    /// 422: one invalid field, of frame `frame` when given.
    pub fn invalid_in(location: String, message: String, frame: Option<usize>) -> Self {
        Self::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid",
            format!("{location}: {message}"),
        )
        .with_errors(vec![FieldError {
            location,
            message,
            frame,
        }])
    }

    /// 422: invalid geometry from an I/O reader.
    pub fn input(e: &InputError) -> Self {
        Self::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid-input",
            e.to_string(),
        )
        .with_errors(vec![FieldError::from(e)])
    }

    /// Names the configured cap that refused the request (`limit`, `value` members).
    pub fn with_limit(mut self, limit: &str, value: usize) -> Self {
        self.problem.limit = Some(limit.to_string());
        self.problem.value = Some(value as u64);
        self
    }

    /// 413: the body is over the route's limit `limit` of `value` bytes.
    pub fn body_too_large(limit: &str, value: usize, length: Option<&str>) -> Self {
        Self::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload-too-large",
            format!(
                "the request body{} is over the limit {limit} of {value} bytes",
                length.map_or(String::new(), |l| format!(" ({l} bytes)"))
            ),
        )
        .with_limit(limit, value)
    }

    /// 422: `location` is over the configured cap `limit` of `value`.
    pub fn over_limit(location: &str, limit: &str, value: usize, message: String) -> Self {
        Self::invalid(location, message).with_limit(limit, value)
    }

    /// 429: too many requests of this kind now; retry after `seconds`.
    pub fn too_many(limit: &str, value: usize, detail: String, seconds: u32) -> Self {
        let mut e = Self::new(StatusCode::TOO_MANY_REQUESTS, "too-many-requests", detail)
            .with_limit(limit, value);
        e.retry_after = Some(seconds);
        e
    }

    /// 422: invalid input from an I/O reader; when a reader cap of `limits` refused it,
    /// the problem names that cap (`limit`, `value`).
    pub fn input_within(e: &InputError, limits: &Limits) -> Self {
        let err = Self::input(e);
        match reader_cap(&e.message, limits) {
            Some((name, value)) => err.with_limit(name, value),
            None => err,
        }
    }

    /// 503: try again later.
    pub fn unavailable(detail: impl Into<String>) -> Self {
        let mut e = Self::new(StatusCode::SERVICE_UNAVAILABLE, "unavailable", detail);
        e.retry_after = Some(1);
        e
    }

    /// 503: the store is full (disk, or the configured `--database-max-pages`).
    pub fn storage_full() -> Self {
        let mut e = Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "storage-full",
            "the store is full; nothing of this request was kept; retry later",
        );
        e.retry_after = Some(STORAGE_FULL_RETRY_SECONDS);
        e
    }

    /// 500: the cause is logged, never echoed.
    pub fn internal(cause: &dyn std::fmt::Display) -> Self {
        tracing::error!(%cause, "internal error");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "the server failed to process the request; the cause is in its log",
        )
    }
}

/// The reader cap an I/O refusal message names, if any (the readers word each one
/// distinctly: "… the limit is N points per frame", "more than N frames, the limit", "the
/// mesh would have N vertices, more than the limit of M").
fn reader_cap(message: &str, limits: &Limits) -> Option<(&'static str, usize)> {
    if !message.contains("limit") {
        return None;
    }
    if message.contains("points per frame") {
        Some(("max_points_per_frame", limits.max_points_per_frame))
    } else if message.contains("frames, the limit") {
        Some(("max_frames", limits.max_frames))
    } else if message.contains("vertices, more than the limit") {
        Some(("max_vertices", limits.max_vertices))
    } else {
        None
    }
}

/// `Retry-After` of a 503 for a full store, in seconds.
pub const STORAGE_FULL_RETRY_SECONDS: u32 = 30;

/// A database failure that is worth retrying later.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transient {
    /// Another writer holds the lock (SQLite `SQLITE_BUSY`/`SQLITE_LOCKED`; PostgreSQL
    /// `lock_timeout`, a deadlock or serialization failure, too many connections), or no
    /// connection became free in time.
    Busy,
    /// The disk, or SQLite's configured page cap, is full (`SQLITE_FULL`; PostgreSQL
    /// `disk_full`).
    Full,
    /// The database server cannot be reached, or it is shutting down.
    Unreachable,
}

/// Whether `e` is a [`Transient`] failure, and which (SQLite primary result codes 5, 6, 13;
/// PostgreSQL SQLSTATEs of classes 40, 53, 55P03 and 57P0x; connection failures).
pub fn transient(e: &sqlx::Error) -> Option<Transient> {
    match e {
        sqlx::Error::PoolTimedOut => Some(Transient::Busy),
        sqlx::Error::Io(_) | sqlx::Error::PoolClosed | sqlx::Error::Tls(_) => {
            Some(Transient::Unreachable)
        }
        sqlx::Error::Database(d) => {
            if let Some(pg) = d.try_downcast_ref::<sqlx::postgres::PgDatabaseError>() {
                return match pg.code() {
                    "55P03" | "40001" | "40P01" | "53300" => Some(Transient::Busy),
                    "53100" => Some(Transient::Full),
                    "57P01" | "57P02" | "57P03" => Some(Transient::Unreachable),
                    _ => None,
                };
            }
            let code = d.code().and_then(|c| c.parse::<i64>().ok())?;
            match code & 0xff {
                5 | 6 => Some(Transient::Busy),
                13 => Some(Transient::Full),
                _ => None,
            }
        }
        _ => None,
    }
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        match transient(&e) {
            Some(Transient::Busy) => {
                tracing::warn!(error = %e, "database busy");
                Self::unavailable(
                    "the database is busy; nothing of this request was kept; retry shortly",
                )
            }
            Some(Transient::Full) => {
                tracing::error!(error = %e, "database full");
                Self::storage_full()
            }
            Some(Transient::Unreachable) => {
                tracing::error!(error = %e, "database unreachable");
                Self::unavailable(
                    "the database is not reachable; nothing of this request was kept; retry \
                     shortly",
                )
            }
            None => Self::internal(&e),
        }
    }
}

impl From<anyhow::Error> for ApiError {
    fn from(e: anyhow::Error) -> Self {
        match e.downcast::<sqlx::Error>() {
            Ok(e) => e.into(),
            Err(e) => Self::internal(&format!("{e:#}")),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status =
            StatusCode::from_u16(self.problem.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        let body = serde_json::to_vec(&self.problem).unwrap_or_default();
        let mut response = (status, body).into_response();
        let headers = response.headers_mut();
        headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
        if let Some(s) = self.retry_after {
            headers.insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        response
    }
}

/// Kind slug for a status that reaches the catch-all (a rejection or a fallback).
pub(crate) fn kind_of(status: StatusCode) -> &'static str {
    match status.as_u16() {
        400 => "bad-request",
        404 => "not-found",
        405 => "method-not-allowed",
        401 => "unauthorized",
        413 => "payload-too-large",
        415 => "unsupported-media-type",
        422 => "invalid",
        429 => "too-many-requests",
        503 => "unavailable",
        s if s >= 500 => "internal",
        _ => "client-error",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_store_that_cannot_be_reached_is_503_not_500() {
        let lost = sqlx::Error::Io(std::io::Error::from(std::io::ErrorKind::ConnectionReset));
        assert_eq!(transient(&lost), Some(Transient::Unreachable));
        let e = ApiError::from(lost);
        assert_eq!(e.problem.status, 503);
        assert!(
            e.problem.detail.contains("not reachable"),
            "{}",
            e.problem.detail
        );
        assert_eq!(e.retry_after, Some(1));
        assert_eq!(transient(&sqlx::Error::PoolTimedOut), Some(Transient::Busy));
        assert_eq!(transient(&sqlx::Error::RowNotFound), None);
    }
}
