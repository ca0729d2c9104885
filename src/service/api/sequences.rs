//! `/v1/sequences`: capture sequences, uploaded whole or streamed frame by frame.

use axum::body::Body;
use axum::extract::{FromRequest, Multipart, Path, Query, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::meshes::{BinaryBody, check_name};
use super::{
    BodyRoute, Page, PageQuery, blocking, content_type, created, is_json, page_of, read_body,
};
use crate::geometry::Frame;
use crate::io::InputError;
use crate::service::AppState;
use crate::service::auth::Owner;
use crate::service::db::resources::{
    Appended, Deleted, NewFrame, NewSequence, NewUpload, SequenceRow,
};
use crate::service::db::{decode_points, encode_points, now_rfc3339, sha256_hex};
use crate::service::problem::{ApiError, ApiResult, Problem};

/// One stored request body of a sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct UploadDoc {
    /// Its id.
    pub id: String,
    /// Its content type.
    pub content_type: String,
    /// Its size in bytes.
    pub size_bytes: i64,
    /// Lower-case hex sha256 of the bytes, kept byte for byte.
    pub sha256: String,
    /// When it arrived.
    pub created_at: String,
}

/// A stored sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SequenceDoc {
    /// Its id.
    pub id: String,
    /// Its name (from the document or `?name=`).
    pub name: Option<String>,
    /// Frames stored so far.
    pub frame_count: usize,
    /// Points of each frame, in order.
    pub point_counts: Vec<usize>,
    /// Time of each frame in seconds, strictly increasing.
    pub times: Vec<f64>,
    /// Creation time, RFC 3339 UTC.
    pub created_at: String,
    /// The request bodies that made it, in order (one per PLY part or appended frame).
    pub uploads: Vec<UploadDoc>,
}

/// A frame appended to a sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FrameAppended {
    /// The sequence.
    pub sequence_id: String,
    /// The new frame's index.
    pub index: usize,
    /// Its time in seconds.
    pub time: f64,
    /// Its points.
    pub point_count: usize,
    /// Frames in the sequence now.
    pub frame_count: usize,
    /// sha256 of the uploaded bytes.
    pub sha256: String,
}

/// The JSON form of a sequence upload (documentation only; parsed by the I/O reader).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SequenceUpload {
    /// Optional name.
    pub name: Option<String>,
    /// The frames, in order.
    pub frames: Vec<FrameUpload>,
}

/// One frame in JSON.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FrameUpload {
    /// Seconds; default `index / 30`. Strictly increasing along the sequence.
    pub time: Option<f64>,
    /// Observed points `[x, y, z]`, in capture order; at least one.
    #[schema(min_items = 1)]
    pub points: Vec<[f64; 3]>,
}

/// `?time=` of a PLY or raw frame.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct TimeQuery {
    /// Time of a PLY or raw frame in seconds (default `index / 30`); JSON frames carry theirs.
    pub time: Option<f64>,
}

/// Frames must move forward in time: the skinned animation needs increasing key times.
fn check_times(frames: &[Frame], previous: Option<f64>, first_index: usize) -> ApiResult<()> {
    let mut last = previous;
    for (i, f) in frames.iter().enumerate() {
        let index = first_index + i;
        if !f.time.is_finite() {
            return Err(time_error(index, format!("must be finite, got {}", f.time)));
        }
        if let Some(l) = last {
            if f.time <= l {
                return Err(time_error(
                    index,
                    format!(
                        "must be later than the previous frame's time {l}, got {}",
                        f.time
                    ),
                ));
            }
        }
        last = Some(f.time);
    }
    Ok(())
}

fn time_error(index: usize, message: String) -> ApiError {
    ApiError::invalid_in(format!("frames[{index}].time"), message, Some(index))
}

struct Part {
    content_type: String,
    bytes: Vec<u8>,
}

/// What the store keeps of a part: its id, its hash and the bytes.
fn upload_of(part: &Part) -> (String, String) {
    (uuid::Uuid::new_v4().to_string(), sha256_hex(&part.bytes))
}

fn frame_of<'a>(frame: &Frame, upload: &'a str) -> NewFrame<'a> {
    NewFrame {
        time: frame.time,
        point_count: frame.points.len() as i64,
        points: encode_points(&frame.points),
        upload,
    }
}

/// Whether a JSON sequence document holds no frame at all (a session to be streamed).
fn empty_sequence(bytes: &[u8]) -> Option<Option<String>> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Empty {
        name: Option<String>,
        frames: Vec<serde_json::Value>,
    }
    serde_json::from_slice::<Empty>(bytes)
        .ok()
        .filter(|e| e.frames.is_empty())
        .map(|e| e.name)
}

async fn read_multipart(mut multipart: Multipart) -> ApiResult<Vec<Part>> {
    let mut parts = Vec::new();
    loop {
        let field = match multipart.next_field().await {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => return Err(multipart_error(e)),
        };
        let ct = field
            .content_type()
            .unwrap_or("application/x-ply")
            .to_string();
        let bytes = field.bytes().await.map_err(multipart_error)?;
        parts.push(Part {
            content_type: ct,
            bytes: bytes.to_vec(),
        });
    }
    Ok(parts)
}

fn multipart_error(e: axum::extract::multipart::MultipartError) -> ApiError {
    // The body is already in memory within the route's limit: any error is malformation.
    ApiError::bad_request(format!("malformed multipart body: {}", e.body_text()))
}

/// 422 naming `max_frames`: `count` frames are more than a sequence may hold.
fn too_many_frames(location: &str, count: usize, max: usize) -> ApiError {
    ApiError::over_limit(
        location,
        "max_frames",
        max,
        format!("{count} frames are more than the limit of {max} frames per sequence"),
    )
}

const SEQUENCE_TYPES: [&str; 2] = ["application/json", "multipart/form-data"];

/// Upload a sequence: a JSON document, or one PLY part per frame in order.
#[utoipa::path(
    post,
    path = "/v1/sequences",
    tag = "sequences",
    params(super::meshes::NameQuery),
    request_body(
        description = "A JSON sequence (`frames` may be empty, to stream frames later), or \
                       multipart/form-data with one PLY part per frame, in order.",
        content(
            (SequenceUpload = "application/json"),
            (BinaryBody = "multipart/form-data"),
        )
    ),
    responses(
        (status = 201, description = "Stored", body = SequenceDoc,
         headers(("Location" = String, description = "The sequence's URL"))),
        (status = 400, description = "Malformed JSON or multipart body", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body over the route's limit (`limit`: `max_sequence_bytes`)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Neither JSON nor multipart", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid frames (`errors` names the frame and point), over `max_frames` or `max_points_per_frame`, or a bad name", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn create_sequence(
    State(state): State<AppState>,
    owner: Owner,
    Query(q): Query<super::meshes::NameQuery>,
    request: Request,
) -> ApiResult<Response> {
    let max_name = state.config.max_name_chars;
    check_name(&q.name, max_name)?;
    let ct = content_type(request.headers());
    let limits = state.config.limits;
    let json = is_json(ct.as_deref());
    let multipart = ct.as_deref() == Some("multipart/form-data");
    if !json && !multipart {
        return Err(ApiError::unsupported_media_type(
            ct.as_deref(),
            &SEQUENCE_TYPES,
        ));
    }
    let (head, body) = read_body(&state, BodyRoute::Sequence, request).await?;
    let (name, frames, parts) = if json {
        super::check_json_syntax(&body)?;
        let bytes = body.to_vec();
        let (name, frames) = if let Some(name) = empty_sequence(&bytes) {
            (name, Vec::new())
        } else {
            let b = bytes.clone();
            let seq = blocking(move || crate::io::frames::read_sequence_json(&b, &limits))
                .await?
                .map_err(|e| ApiError::input_within(&e, &limits))?;
            (seq.name, seq.frames)
        };
        let part = Part {
            content_type: "application/json".into(),
            bytes,
        };
        (name, frames, vec![part])
    } else {
        let request = Request::from_parts(head, Body::from(body));
        let multipart = Multipart::from_request(request, &state)
            .await
            .map_err(|e| ApiError::bad_request(e.body_text()))?;
        let parts = read_multipart(multipart).await?;
        if parts.len() > limits.max_frames {
            return Err(too_many_frames("body", parts.len(), limits.max_frames));
        }
        let owned: Vec<Vec<u8>> = parts.iter().map(|p| p.bytes.clone()).collect();
        let frames = blocking(move || {
            owned
                .iter()
                .enumerate()
                .map(|(i, b)| crate::io::frames::read_ply(b, i, None, &limits))
                .collect::<Result<Vec<_>, InputError>>()
        })
        .await?
        .map_err(|e| ApiError::input_within(&e, &limits))?;
        (None, frames, parts)
    };
    check_times(&frames, None, 0)?;
    let name = q.name.or(name);
    check_name(&name, max_name)?;
    let id = uuid::Uuid::new_v4().to_string();
    let now = now_rfc3339();
    let ids: Vec<(String, String)> = parts.iter().map(upload_of).collect();
    let uploads: Vec<NewUpload> = parts
        .iter()
        .zip(&ids)
        .map(|(p, (id, sha))| NewUpload {
            id,
            content_type: &p.content_type,
            sha256: sha,
            bytes: &p.bytes,
        })
        .collect();
    // JSON: one upload for the document and all its frames; multipart: one per part.
    let document = if json {
        ids.first().map(|u| u.0.as_str())
    } else {
        None
    };
    let stored: Vec<NewFrame> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            frame_of(
                f,
                document.or(ids.get(i).map(|u| u.0.as_str())).unwrap_or(""),
            )
        })
        .collect();
    state
        .db
        .insert_sequence(&NewSequence {
            id: &id,
            owner: owner.as_str(),
            name: name.as_deref(),
            uploads: &uploads,
            document,
            frames: &stored,
            created_at: &now,
        })
        .await?;
    let doc = find_sequence(&state, owner.as_str(), &id)
        .await?
        .ok_or_else(|| ApiError::internal(&"a sequence vanished after its insert"))?;
    Ok(created(
        StatusCode::CREATED,
        &format!("/v1/sequences/{id}"),
        &doc,
    ))
}

const FRAME_TYPES: [&str; 3] = [
    "application/json",
    "application/x-ply",
    "application/octet-stream",
];

/// Append one frame to a sequence (a capture client streaming a session).
#[utoipa::path(
    post,
    path = "/v1/sequences/{id}/frames",
    tag = "sequences",
    params(("id" = String, Path, description = "Sequence id"), TimeQuery),
    request_body(
        description = "JSON `{\"time\"?, \"points\"}`, a PLY file, or raw little-endian f32 x, y, z.",
        content(
            (FrameUpload = "application/json"),
            (BinaryBody = "application/x-ply"),
            (BinaryBody = "application/octet-stream"),
        )
    ),
    responses(
        (status = 201, description = "Appended", body = FrameAppended,
         headers(("Location" = String, description = "The sequence's URL"))),
        (status = 400, description = "Malformed body", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such sequence", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Another frame was appended at the same moment; retry", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body over the route's limit (`limit`: `max_frame_bytes`)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Unsupported content type", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid frame, a time not after the last frame's, or over `max_frames` or `max_points_per_frame`", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn append_frame(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
    Query(q): Query<TimeQuery>,
    request: Request,
) -> ApiResult<Response> {
    let ct = content_type(request.headers());
    let kind = match ct.as_deref() {
        c if is_json(c) => "application/json",
        Some("application/x-ply") => "application/x-ply",
        Some("application/octet-stream") => "application/octet-stream",
        other => return Err(ApiError::unsupported_media_type(other, &FRAME_TYPES)),
    };
    if let Some(t) = q.time {
        if !t.is_finite() {
            return Err(ApiError::invalid(
                "time",
                format!("must be finite, got {t}"),
            ));
        }
    }
    let (count, last_time) = sequence_tail(&state, owner.as_str(), &id).await?;
    let limits = state.config.limits;
    if count >= limits.max_frames {
        return Err(too_many_frames("frames", count + 1, limits.max_frames));
    }
    let (_, body) = read_body(&state, BodyRoute::Frame, request).await?;
    if kind == "application/json" {
        super::check_json_syntax(&body)?;
    }
    let bytes = body.to_vec();
    let b = bytes.clone();
    let time = q.time;
    let frame = blocking(move || match kind {
        "application/json" => crate::io::frames::read_frame_json(&b, count, &limits),
        "application/x-ply" => crate::io::frames::read_ply(&b, count, time, &limits),
        _ => crate::io::frames::read_raw_f32(&b, count, time, &limits),
    })
    .await?
    .map_err(|e| ApiError::input_within(&e, &limits))?;
    if let Some(last) = last_time {
        if !(frame.time > last) {
            return Err(ApiError::invalid(
                "time",
                format!(
                    "must be later than the last frame's time {last}, got {}",
                    frame.time
                ),
            ));
        }
    }
    let now = now_rfc3339();
    let part = Part {
        content_type: kind.to_string(),
        bytes,
    };
    let (upload_id, sha) = upload_of(&part);
    let upload = NewUpload {
        id: &upload_id,
        content_type: &part.content_type,
        sha256: &sha,
        bytes: &part.bytes,
    };
    let appended = state
        .db
        .append_frame(
            owner.as_str(),
            &id,
            count as i64,
            &upload,
            &frame_of(&frame, &upload_id),
            &now,
        )
        .await?;
    match appended {
        Appended::Yes(_) => {}
        Appended::NotFound => return Err(ApiError::not_found("sequence", &id)),
        Appended::Raced => {
            return Err(ApiError::conflict(
                "another frame was appended to this sequence at the same moment; retry",
            ));
        }
    }
    let doc = FrameAppended {
        sequence_id: id.clone(),
        index: count,
        time: frame.time,
        point_count: frame.points.len(),
        frame_count: count + 1,
        sha256: sha,
    };
    Ok(created(
        StatusCode::CREATED,
        &format!("/v1/sequences/{id}"),
        &doc,
    ))
}

/// `(frame_count, last frame's time)` of a sequence, or 404.
async fn sequence_tail(state: &AppState, owner: &str, id: &str) -> ApiResult<(usize, Option<f64>)> {
    let Some(count) = state.db.frame_count(owner, id).await? else {
        return Err(ApiError::not_found("sequence", id));
    };
    let last = state.db.last_frame_time(id).await?;
    Ok((count as usize, last))
}

fn sequence_head(row: SequenceRow) -> (i64, SequenceDoc) {
    (
        row.seq,
        SequenceDoc {
            id: row.id,
            name: row.name,
            frame_count: row.frame_count as usize,
            point_counts: Vec::new(),
            times: Vec::new(),
            created_at: row.created_at,
            uploads: Vec::new(),
        },
    )
}

async fn fill_sequence(state: &AppState, doc: &mut SequenceDoc) -> Result<(), sqlx::Error> {
    for f in state.db.frame_heads(&doc.id).await? {
        doc.point_counts.push(f.point_count as usize);
        doc.times.push(f.time);
    }
    for u in state.db.sequence_uploads(&doc.id).await? {
        doc.uploads.push(UploadDoc {
            id: u.id,
            content_type: u.content_type,
            size_bytes: u.size_bytes,
            sha256: u.sha256,
            created_at: u.created_at,
        });
    }
    Ok(())
}

/// The sequence `id` of `owner`, with its frames' counts and times.
pub async fn find_sequence(
    state: &AppState,
    owner: &str,
    id: &str,
) -> ApiResult<Option<SequenceDoc>> {
    let Some(row) = state.db.find_sequence(owner, id).await? else {
        return Ok(None);
    };
    let (_, mut doc) = sequence_head(row);
    fill_sequence(state, &mut doc).await?;
    Ok(Some(doc))
}

/// List sequences, oldest first.
#[utoipa::path(
    get,
    path = "/v1/sequences",
    tag = "sequences",
    params(PageQuery),
    responses(
        (status = 200, description = "A page of sequences", body = Page<SequenceDoc>),
        (status = 400, description = "Malformed query", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Bad page size or token", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn list_sequences(
    State(state): State<AppState>,
    owner: Owner,
    Query(q): Query<PageQuery>,
) -> ApiResult<axum::Json<Page<SequenceDoc>>> {
    let b = q.bounds()?;
    let rows = state.db.list_sequences(owner.as_str(), b.page()).await?;
    let mut items: Vec<_> = rows.into_iter().map(sequence_head).collect();
    for (_, doc) in items.iter_mut().take(b.size as usize) {
        fill_sequence(&state, doc).await?;
    }
    Ok(axum::Json(page_of(items, b.size)))
}

/// One sequence.
#[utoipa::path(
    get,
    path = "/v1/sequences/{id}",
    tag = "sequences",
    params(("id" = String, Path, description = "Sequence id")),
    responses(
        (status = 200, description = "The sequence", body = SequenceDoc),
        (status = 404, description = "No such sequence", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn get_sequence(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<SequenceDoc>> {
    find_sequence(&state, owner.as_str(), &id)
        .await?
        .map(axum::Json)
        .ok_or_else(|| ApiError::not_found("sequence", &id))
}

/// One stored frame's points, as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StoredFrameDoc {
    /// The frame's index in the sequence.
    pub index: usize,
    /// Its time in seconds.
    pub time: f64,
    /// Its points, in upload order (stored as f32).
    pub points: Vec<[f64; 3]>,
}

/// One stored frame: its points as the service keeps them (parsed, as f32).
#[utoipa::path(
    get,
    path = "/v1/sequences/{id}/frames/{index}",
    tag = "sequences",
    params(
        ("id" = String, Path, description = "Sequence id"),
        ("index" = u32, Path, description = "The frame's index", minimum = 0, maximum = 2147483647),
    ),
    responses(
        (status = 200, description = "`Accept: application/octet-stream`: little-endian f32 x, y, z per \
          point, upload order, the time in `X-Frame-Time`; otherwise JSON",
         content(
            (StoredFrameDoc = "application/json"),
            (BinaryBody = "application/octet-stream"),
         ),
         headers(("X-Frame-Time" = f64, description = "The frame's time in seconds"))),
        (status = 400, description = "The index is not a number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such sequence, or no such frame in it", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn get_frame(
    State(state): State<AppState>,
    owner: Owner,
    Path((id, index)): Path<(String, u32)>,
    headers: axum::http::HeaderMap,
) -> ApiResult<Response> {
    let row = state
        .db
        .stored_frame(owner.as_str(), &id, i64::from(index))
        .await?;
    let Some((time, points)) = row else {
        let frames = state.db.frame_count(owner.as_str(), &id).await?;
        return Err(match frames {
            None => ApiError::not_found("sequence", &id),
            Some(n) => ApiError::new(
                StatusCode::NOT_FOUND,
                "not-found",
                format!("sequence `{id}` has no frame {index} (it has {n})"),
            ),
        });
    };
    let corrupt = || {
        ApiError::internal(&format!(
            "corrupt points blob for sequence {id} frame {index}"
        ))
    };
    let mut response = if wants_raw(&headers) {
        if points.len() % 12 != 0 {
            return Err(corrupt());
        }
        super::binary("application/octet-stream", points)
    } else {
        let points = decode_points(&points).ok_or_else(corrupt)?;
        axum::Json(StoredFrameDoc {
            index: index as usize,
            time,
            points: points.iter().map(|p| [p.x, p.y, p.z]).collect(),
        })
        .into_response()
    };
    let h = response.headers_mut();
    h.insert(header::VARY, HeaderValue::from_static("accept"));
    if let Ok(v) = HeaderValue::from_str(&time.to_string()) {
        h.insert("x-frame-time", v);
    }
    Ok(response)
}

/// Whether the client asked for raw f32 (`Accept: application/octet-stream`) rather than JSON.
fn wants_raw(headers: &axum::http::HeaderMap) -> bool {
    super::header_items(headers, header::ACCEPT)
        .any(|t| super::media_type(t) == "application/octet-stream")
}

/// Delete a sequence (refused while a queued or running job uses it).
#[utoipa::path(
    delete,
    path = "/v1/sequences/{id}",
    tag = "sequences",
    params(("id" = String, Path, description = "Sequence id")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "No such sequence", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "A queued or running job uses it", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn delete_sequence(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    match state.db.delete_sequence(owner.as_str(), &id).await? {
        Deleted::Yes => {}
        Deleted::NotFound => return Err(ApiError::not_found("sequence", &id)),
        Deleted::InUse(busy) => {
            return Err(ApiError::conflict(format!(
                "sequence `{id}` is used by {busy} queued or running job(s); cancel them or wait"
            )));
        }
    }
    Ok(StatusCode::NO_CONTENT.into_response())
}
