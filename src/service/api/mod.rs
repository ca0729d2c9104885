//! The HTTP routes (API v1), their middleware and the shared extractors.

pub mod jobs;
pub mod meshes;
pub mod sequences;
pub mod system;

use axum::body::{Body, Bytes};
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::AppState;
use super::config::Config;
use super::problem::{ApiError, ApiResult, FieldError, PROBLEM_JSON, kind_of};

/// Every documented route, with the OpenAPI document they make.
pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(super::openapi::base())
        .routes(routes!(meshes::create_mesh, meshes::list_meshes))
        .routes(routes!(meshes::get_mesh, meshes::delete_mesh))
        .routes(routes!(meshes::mesh_content))
        .routes(routes!(
            sequences::create_sequence,
            sequences::list_sequences
        ))
        .routes(routes!(sequences::get_sequence, sequences::delete_sequence))
        .routes(routes!(sequences::append_frame))
        .routes(routes!(sequences::get_frame))
        .routes(routes!(jobs::create_job, jobs::list_jobs))
        .routes(routes!(jobs::get_job))
        .routes(routes!(jobs::cancel_job))
        .routes(routes!(jobs::job_events))
        .routes(routes!(jobs::job_result))
        .routes(routes!(jobs::job_frame))
        .routes(routes!(jobs::skinned_glb))
        .routes(routes!(system::healthz))
        .routes(routes!(system::readyz))
        .routes(routes!(system::metrics))
        .routes(routes!(system::openapi_json))
}

/// The whole application: routes, 404 fallback, body limit, request ids, tracing, metrics
/// and the problem+json catch-all.
pub fn router(state: AppState) -> axum::Router {
    let router = if state.config.role.serves_api() {
        let (router, _) = routes().split_for_parts();
        router.merge(super::web::routes())
    } else {
        // A worker process: what a load balancer and Prometheus look at.
        let (router, _) = OpenApiRouter::with_openapi(super::openapi::base())
            .routes(routes!(system::healthz))
            .routes(routes!(system::readyz))
            .routes(routes!(system::metrics))
            .split_for_parts();
        router
    };
    let limit = state.config.max_body_bytes;
    router
        .route_layer(middleware::from_fn(tag_route))
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(limit))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            super::auth::authenticate,
        ))
        .layer(middleware::from_fn_with_state(state.clone(), observe))
        .layer(TraceLayer::new_for_http().make_span_with(|req: &Request| {
            let id = req
                .headers()
                .get("x-request-id")
                .and_then(|v| v.to_str().ok())
                .unwrap_or("-");
            tracing::info_span!(
                "request",
                method = %req.method(),
                uri = %req.uri(),
                request_id = %id,
                owner = tracing::field::Empty,
            )
        }))
        .layer(PropagateRequestIdLayer::x_request_id())
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
        .with_state(state)
}

/// The matched route, carried from the inner router to [`observe`].
#[derive(Debug, Clone)]
struct RouteTag(String);

async fn tag_route(req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|m| m.as_str().to_string());
    let mut response = next.run(req).await;
    if let Some(route) = route {
        response.extensions_mut().insert(RouteTag(route));
    }
    response
}

async fn not_found(req: Request) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "not-found",
        format!("no route {} {}", req.method(), req.uri().path()),
    )
}

/// Counts every answer by route and status and turns any error answer that is not yet
/// problem+json (axum's rejections, 405, 413) into one. A 5xx never carries its body on.
async fn observe(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let method = req.method().to_string();
    let response = next.run(req).await;
    let route = response
        .extensions()
        .get::<RouteTag>()
        .map_or_else(|| "unmatched".to_string(), |t| t.0.clone());
    let response = into_problem(response).await;
    state
        .metrics
        .record_request(&method, &route, response.status().as_u16());
    response
}

async fn into_problem(response: Response) -> Response {
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    let is_problem = response
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(PROBLEM_JSON.as_bytes()));
    if is_problem {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, 64 * 1024)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let detail = if status.is_server_error() {
        tracing::error!(%status, body = %text, "error answer from a layer");
        "the server failed to process the request; the cause is in its log".to_string()
    } else if text.is_empty() {
        status.canonical_reason().unwrap_or("error").to_string()
    } else {
        text
    };
    let problem = ApiError::new(status, kind_of(status), detail).into_response();
    let (problem_parts, problem_body) = problem.into_parts();
    for (name, value) in &problem_parts.headers {
        parts.headers.insert(name, value.clone());
    }
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(parts, problem_body)
}

/// A route with its own body limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BodyRoute {
    /// `POST /v1/meshes`.
    Mesh,
    /// `POST /v1/sequences`.
    Sequence,
    /// `POST /v1/sequences/{id}/frames`.
    Frame,
    /// `POST /v1/jobs`.
    Job,
}

/// The body limit of `route`: `(name of the cap, bytes)`, the route's own or the global
/// `max_body_bytes`, whichever is smaller.
pub fn body_cap(config: &Config, route: BodyRoute) -> (&'static str, usize) {
    let l = &config.body_limits;
    let (name, value) = match route {
        BodyRoute::Mesh => ("max_mesh_bytes", l.mesh),
        BodyRoute::Sequence => ("max_sequence_bytes", l.sequence),
        BodyRoute::Frame => ("max_frame_bytes", l.frame),
        BodyRoute::Job => ("max_job_bytes", l.job),
    };
    if config.max_body_bytes < value {
        ("max_body_bytes", config.max_body_bytes)
    } else {
        (name, value)
    }
}

/// Of a body refused as too large, at most this much is read and thrown away before the
/// 413 is sent, so that a client still sending it reads the answer instead of a reset
/// connection. A larger body gets the 413 at once, and the connection closes.
const DRAIN_BYTES: usize = 32 * 1024 * 1024;

/// The longest time spent draining a refused body.
const DRAIN_TIME: std::time::Duration = std::time::Duration::from_secs(5);

/// Reads and discards up to [`DRAIN_BYTES`] of what is left of a body, within [`DRAIN_TIME`].
async fn drain(mut stream: axum::body::BodyDataStream) {
    use futures_util::StreamExt;
    let read = async {
        let mut n = 0usize;
        while let Some(Ok(chunk)) = stream.next().await {
            n += chunk.len();
            if n > DRAIN_BYTES {
                break;
            }
        }
    };
    let _ = tokio::time::timeout(DRAIN_TIME, read).await;
}

/// Reads a request's whole body within `route`'s limit: a body over it is a 413 naming
/// the cap (refused from its `Content-Length` before any byte is kept, when it announces
/// one); a body that breaks off is a 400.
pub async fn read_body(
    state: &AppState,
    route: BodyRoute,
    req: Request,
) -> ApiResult<(axum::http::request::Parts, Bytes)> {
    use futures_util::StreamExt;
    let (name, cap) = body_cap(&state.config, route);
    let (parts, body) = req.into_parts();
    let length = parts
        .headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let announced = length.as_deref().and_then(|l| l.parse::<u64>().ok());
    let too_large = || ApiError::body_too_large(name, cap, length.as_deref());
    let mut stream = body.into_data_stream();
    if let Some(n) = announced.filter(|n| *n > cap as u64) {
        if n <= DRAIN_BYTES as u64 {
            drain(stream).await;
        }
        return Err(too_large());
    }
    let mut bytes = Vec::with_capacity(announced.map_or(0, |n| n as usize).min(cap));
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(|e| {
            ApiError::bad_request(format!("the request body could not be read: {e}"))
        })?;
        if bytes.len() + chunk.len() > cap {
            drain(stream).await;
            return Err(too_large());
        }
        bytes.extend_from_slice(&chunk);
    }
    Ok((parts, Bytes::from(bytes)))
}

/// The media type of a request, lower case, without parameters.
pub fn content_type(headers: &HeaderMap) -> Option<String> {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(media_type)
}

/// Whether `ct` is JSON (`application/json` or `…+json`).
pub fn is_json(ct: Option<&str>) -> bool {
    ct.is_some_and(|c| {
        c == "application/json" || (c.starts_with("application/") && c.ends_with("+json"))
    })
}

/// A media type (`text/html; charset=utf-8`), lower case, without its parameters.
pub fn media_type(value: &str) -> String {
    value
        .split(';')
        .next()
        .unwrap_or_default()
        .trim()
        .to_ascii_lowercase()
}

/// The comma-separated items of every `name` header, trimmed (`Accept`, `If-None-Match`).
pub fn header_items(headers: &HeaderMap, name: header::HeaderName) -> impl Iterator<Item = &str> {
    headers
        .get_all(name)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(str::trim)
}

/// Parses a JSON body: a syntax error is a 400, a wrong field a 422 naming it.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> ApiResult<T> {
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    match serde_path_to_error::deserialize::<_, T>(de) {
        Ok(v) => Ok(v),
        Err(e) => {
            let path = e.path().to_string();
            let inner = e.into_inner();
            use serde_json::error::Category;
            match inner.classify() {
                Category::Data => {
                    let location = if path == "." { "body".into() } else { path };
                    Err(ApiError::new(
                        StatusCode::UNPROCESSABLE_ENTITY,
                        "invalid",
                        format!("{location}: {inner}"),
                    )
                    .with_errors(vec![FieldError {
                        location,
                        message: inner.to_string(),
                        frame: None,
                    }]))
                }
                _ => Err(ApiError::bad_request(format!("malformed JSON: {inner}"))),
            }
        }
    }
}

/// A 400 when `bytes` is not well-formed JSON (what the readers would report as invalid
/// input is, at this level, a malformed request).
pub fn check_json_syntax(bytes: &[u8]) -> ApiResult<()> {
    match serde_json::from_slice::<serde::de::IgnoredAny>(bytes) {
        Err(e) if !e.is_data() => Err(ApiError::bad_request(format!("malformed JSON: {e}"))),
        _ => Ok(()),
    }
}

/// Requires a JSON content type (415 otherwise) and parses the body.
pub fn json_body<T: DeserializeOwned>(headers: &HeaderMap, body: &[u8]) -> ApiResult<T> {
    let ct = content_type(headers);
    if !is_json(ct.as_deref()) {
        return Err(ApiError::unsupported_media_type(
            ct.as_deref(),
            &["application/json"],
        ));
    }
    parse_json(body)
}

/// A `201 Created` or `202 Accepted` with `Location` and a JSON body.
pub fn created<T: Serialize>(status: StatusCode, location: &str, body: &T) -> Response {
    let mut r = (status, axum::Json(body)).into_response();
    if let Ok(v) = HeaderValue::from_str(location) {
        r.headers_mut().insert(header::LOCATION, v);
    }
    r
}

/// A binary answer of `content_type`.
pub fn binary(content_type: &'static str, bytes: Vec<u8>) -> Response {
    let mut r = Response::new(Body::from(bytes));
    r.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    r
}

/// Paging of a listing.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PageQuery {
    /// Items per page, 1 to 200 (default 50).
    #[param(minimum = 1, maximum = 200)]
    pub page_size: Option<u32>,
    /// `next_page_token` of the previous page.
    #[param(pattern = "^[0-9]{1,18}$")]
    pub page_token: Option<String>,
    /// `oldest` first (the default) or `newest` first; a token goes on in the order it came from.
    pub order: Option<Order>,
}

/// The order of a listing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Order {
    /// In the order they were created.
    #[default]
    Oldest,
    /// The most recent first.
    Newest,
}

/// Where a page starts and which way it runs.
#[derive(Debug, Clone, Copy)]
pub struct Bounds {
    /// Items per page.
    pub size: i64,
    /// The sequence number the page starts after (in its order).
    pub after: i64,
    /// The order.
    pub order: Order,
}

impl Bounds {
    /// What the store fetches: one row more than the page, to tell whether another follows.
    pub fn page(&self) -> crate::service::db::PageBounds {
        crate::service::db::PageBounds {
            after: self.after,
            limit: self.size + 1,
            newest_first: self.order == Order::Newest,
        }
    }
}

/// The largest page.
pub const MAX_PAGE_SIZE: u32 = 200;

impl PageQuery {
    /// The page size, the sequence number to start after and the order.
    pub fn bounds(&self) -> ApiResult<Bounds> {
        let size = self.page_size.unwrap_or(50);
        if !(1..=MAX_PAGE_SIZE).contains(&size) {
            return Err(ApiError::invalid(
                "page_size",
                format!("must be between 1 and {MAX_PAGE_SIZE}, got {size}"),
            ));
        }
        let order = self.order.unwrap_or_default();
        let after = match &self.page_token {
            None if order == Order::Newest => i64::MAX,
            None => 0,
            Some(t) => t.parse::<i64>().ok().filter(|v| *v >= 0).ok_or_else(|| {
                ApiError::invalid("page_token", "not a token this service gave out")
            })?,
        };
        Ok(Bounds {
            size: i64::from(size),
            after,
            order,
        })
    }
}

/// A page of a listing.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Page<T> {
    /// The items, in the order asked for (oldest first by default).
    pub items: Vec<T>,
    /// Pass as `page_token` for the next page; `null` on the last page.
    pub next_page_token: Option<String>,
}

/// Builds a page from rows `(seq, item)` fetched with `LIMIT size + 1`.
pub fn page_of<T>(mut rows: Vec<(i64, T)>, size: i64) -> Page<T> {
    let more = rows.len() as i64 > size;
    rows.truncate(size as usize);
    let next_page_token = if more {
        rows.last().map(|(seq, _)| seq.to_string())
    } else {
        None
    };
    Page {
        items: rows.into_iter().map(|(_, t)| t).collect(),
        next_page_token,
    }
}

/// Runs CPU-bound parsing off the async threads.
pub async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> ApiResult<T> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::internal(&e))
}
