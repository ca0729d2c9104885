//! `/v1/meshes`: reference meshes (GLB or glTF JSON with embedded buffers).

use axum::extract::{Path, Query, Request, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use sqlx::Row;
use sqlx::sqlite::SqliteRow;
use utoipa::{IntoParams, ToSchema};

use super::{
    BodyRoute, Page, PageQuery, binary, blocking, content_type, created, page_of, read_body,
};
use crate::service::AppState;
use crate::service::auth::Owner;
use crate::service::db::{now_rfc3339, sha256_hex};
use crate::service::problem::{ApiError, ApiResult, Problem};

pub use crate::service::auth::OPEN_OWNER;

/// An axis-aligned bounding box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BboxDoc {
    /// Smallest x, y, z.
    pub min: [f64; 3],
    /// Largest x, y, z.
    pub max: [f64; 3],
}

/// A stored reference mesh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct MeshDoc {
    /// Its id.
    pub id: String,
    /// The `?name=` given at upload.
    pub name: Option<String>,
    /// Vertices (all primitives together).
    pub vertex_count: usize,
    /// Triangles.
    pub triangle_count: usize,
    /// Bounding box of the vertices.
    pub bbox: BboxDoc,
    /// Upload time, RFC 3339 UTC.
    pub created_at: String,
    /// Content type of the upload.
    pub content_type: String,
    /// Size of the upload in bytes.
    pub size_bytes: i64,
    /// Lower-case hex sha256 of the uploaded bytes, kept byte for byte.
    pub sha256: String,
}

/// `?name=` of an upload.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct NameQuery {
    /// A name for the resource: plain text, kept verbatim and never used as a path (at most
    /// `--max-name-chars` characters, default 200; no control characters).
    pub name: Option<String>,
}

/// Binary request body.
#[derive(Debug, ToSchema)]
#[schema(value_type = String, format = Binary)]
pub struct BinaryBody(pub Vec<u8>);

/// Checks a resource name: at most `max` characters, no control characters. A name is
/// plain text, stored and returned verbatim; it never names a file.
pub fn check_name(name: &Option<String>, max: usize) -> ApiResult<()> {
    if let Some(n) = name {
        let count = n.chars().count();
        if count > max {
            return Err(ApiError::over_limit(
                "name",
                "max_name_chars",
                max,
                format!("must be at most {max} characters, got {count}"),
            ));
        }
        if n.chars().any(char::is_control) {
            return Err(ApiError::invalid(
                "name",
                "must not contain control characters",
            ));
        }
    }
    Ok(())
}

const MESH_COLUMNS: &str = "m.seq, m.id, m.name, m.vertex_count, m.triangle_count, m.bbox, m.created_at, \
     u.content_type, u.size_bytes, u.sha256";

fn mesh_of(row: &SqliteRow) -> Result<MeshDoc, sqlx::Error> {
    let bbox: String = row.try_get("bbox")?;
    let bbox: BboxDoc = serde_json::from_str(&bbox).map_err(|e| sqlx::Error::ColumnDecode {
        index: "bbox".into(),
        source: Box::new(e),
    })?;
    Ok(MeshDoc {
        id: row.try_get("id")?,
        name: row.try_get("name")?,
        vertex_count: row.try_get::<i64, _>("vertex_count")? as usize,
        triangle_count: row.try_get::<i64, _>("triangle_count")? as usize,
        bbox,
        created_at: row.try_get("created_at")?,
        content_type: row.try_get("content_type")?,
        size_bytes: row.try_get("size_bytes")?,
        sha256: row.try_get("sha256")?,
    })
}

/// The mesh `id` of `owner`, if any.
pub async fn find_mesh(state: &AppState, owner: &str, id: &str) -> ApiResult<Option<MeshDoc>> {
    let sql = format!(
        "SELECT {MESH_COLUMNS} FROM meshes m JOIN uploads u ON u.id = m.upload_id \
         WHERE m.id = ? AND m.owner = ?"
    );
    let row = sqlx::query(&sql)
        .bind(id)
        .bind(owner)
        .fetch_optional(&state.db.read)
        .await?;
    Ok(row.as_ref().map(mesh_of).transpose()?)
}

const MESH_TYPES: [&str; 2] = ["model/gltf-binary", "model/gltf+json"];

/// Upload a reference mesh.
#[utoipa::path(
    post,
    path = "/v1/meshes",
    tag = "meshes",
    params(NameQuery),
    request_body(
        description = "A GLB, or a glTF JSON document whose buffers are embedded as data: URIs.",
        content(
            (BinaryBody = "model/gltf-binary"),
            (BinaryBody = "model/gltf+json"),
        )
    ),
    responses(
        (status = 201, description = "Stored", body = MeshDoc,
         headers(("Location" = String, description = "The mesh's URL"))),
        (status = 400, description = "Malformed request", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body over the route's limit (`limit`: `max_mesh_bytes`)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not a glTF content type", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid glTF or geometry (`errors` names the accessor), more vertices than `max_vertices`, or a bad name", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn create_mesh(
    State(state): State<AppState>,
    owner: Owner,
    Query(q): Query<NameQuery>,
    request: Request,
) -> ApiResult<Response> {
    let ct = content_type(request.headers());
    let ct = match ct.as_deref() {
        Some(c) if MESH_TYPES.contains(&c) => c.to_string(),
        other => return Err(ApiError::unsupported_media_type(other, &MESH_TYPES)),
    };
    check_name(&q.name, state.config.max_name_chars)?;
    let (_, body) = read_body(&state, BodyRoute::Mesh, request).await?;
    let limits = state.config.limits;
    let bytes = body.clone();
    let mesh = blocking(move || crate::io::mesh::read_mesh(&bytes, &limits))
        .await?
        .map_err(|e| ApiError::input_within(&e, &limits))?;
    if mesh.vertices.is_empty() {
        return Err(ApiError::invalid("body", "the mesh has no vertices"));
    }
    let bbox = mesh.bbox();
    let bbox = BboxDoc {
        min: bbox.min.into(),
        max: bbox.max.into(),
    };
    let id = uuid::Uuid::new_v4().to_string();
    let upload_id = uuid::Uuid::new_v4().to_string();
    let now = now_rfc3339();
    let sha = sha256_hex(&body);
    let mut tx = state.db.begin_immediate().await?;
    sqlx::query(
        "INSERT INTO uploads (id, owner, content_type, sha256, size_bytes, bytes, created_at) \
         VALUES (?, ?, ?, ?, ?, ?, ?)",
    )
    .bind(&upload_id)
    .bind(owner.as_str())
    .bind(&ct)
    .bind(&sha)
    .bind(body.len() as i64)
    .bind(body.as_ref())
    .bind(&now)
    .execute(&mut *tx)
    .await?;
    sqlx::query(
        "INSERT INTO meshes (id, owner, name, upload_id, vertex_count, triangle_count, bbox, created_at) \
         VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
    )
    .bind(&id)
    .bind(owner.as_str())
    .bind(&q.name)
    .bind(&upload_id)
    .bind(mesh.vertices.len() as i64)
    .bind(mesh.triangles.len() as i64)
    .bind(serde_json::to_string(&bbox).map_err(|e| ApiError::internal(&e))?)
    .bind(&now)
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    let doc = MeshDoc {
        id: id.clone(),
        name: q.name,
        vertex_count: mesh.vertices.len(),
        triangle_count: mesh.triangles.len(),
        bbox,
        created_at: now,
        content_type: ct,
        size_bytes: body.len() as i64,
        sha256: sha,
    };
    Ok(created(
        StatusCode::CREATED,
        &format!("/v1/meshes/{id}"),
        &doc,
    ))
}

/// List meshes, oldest first.
#[utoipa::path(
    get,
    path = "/v1/meshes",
    tag = "meshes",
    params(PageQuery),
    responses(
        (status = 200, description = "A page of meshes", body = Page<MeshDoc>),
        (status = 400, description = "Malformed query", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Bad page size or token", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn list_meshes(
    State(state): State<AppState>,
    owner: Owner,
    Query(q): Query<PageQuery>,
) -> ApiResult<axum::Json<Page<MeshDoc>>> {
    let b = q.bounds()?;
    let sql = format!(
        "SELECT {MESH_COLUMNS} FROM meshes m JOIN uploads u ON u.id = m.upload_id \
         WHERE m.owner = ? AND {} LIMIT ?",
        b.sql("m.seq", "?")
    );
    let rows = sqlx::query(&sql)
        .bind(owner.as_str())
        .bind(b.after)
        .bind(b.size + 1)
        .fetch_all(&state.db.read)
        .await?;
    let rows = rows
        .iter()
        .map(|r| Ok((r.try_get::<i64, _>("seq")?, mesh_of(r)?)))
        .collect::<Result<Vec<_>, sqlx::Error>>()?;
    Ok(axum::Json(page_of(rows, b.size)))
}

/// One mesh.
#[utoipa::path(
    get,
    path = "/v1/meshes/{id}",
    tag = "meshes",
    params(("id" = String, Path, description = "Mesh id")),
    responses(
        (status = 200, description = "The mesh", body = MeshDoc),
        (status = 404, description = "No such mesh", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn get_mesh(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<MeshDoc>> {
    find_mesh(&state, owner.as_str(), &id)
        .await?
        .map(axum::Json)
        .ok_or_else(|| ApiError::not_found("mesh", &id))
}

/// The mesh's bytes, exactly as uploaded.
#[utoipa::path(
    get,
    path = "/v1/meshes/{id}/content",
    tag = "meshes",
    params(("id" = String, Path, description = "Mesh id")),
    responses(
        (status = 200, description = "The uploaded glTF, byte for byte (its `sha256` is the mesh's)",
         content(
            (BinaryBody = "model/gltf-binary"),
            (BinaryBody = "model/gltf+json"),
         )),
        (status = 404, description = "No such mesh", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn mesh_content(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let row = sqlx::query(
        "SELECT u.content_type, u.bytes FROM meshes m JOIN uploads u ON u.id = m.upload_id \
         WHERE m.id = ? AND m.owner = ?",
    )
    .bind(&id)
    .bind(owner.as_str())
    .fetch_optional(&state.db.read)
    .await?
    .ok_or_else(|| ApiError::not_found("mesh", &id))?;
    let stored: String = row.try_get("content_type")?;
    let content_type = MESH_TYPES
        .into_iter()
        .find(|t| *t == stored)
        .ok_or_else(|| ApiError::internal(&format!("mesh {id} is stored as `{stored}`")))?;
    Ok(binary(content_type, row.try_get("bytes")?))
}

/// Delete a mesh (refused while a queued or running job uses it).
#[utoipa::path(
    delete,
    path = "/v1/meshes/{id}",
    tag = "meshes",
    params(("id" = String, Path, description = "Mesh id")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "No such mesh", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "A queued or running job uses it", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Database busy", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn delete_mesh(
    State(state): State<AppState>,
    owner: Owner,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let mut tx = state.db.begin_immediate().await?;
    let upload: Option<String> =
        sqlx::query_scalar("SELECT upload_id FROM meshes WHERE id = ? AND owner = ?")
            .bind(&id)
            .bind(owner.as_str())
            .fetch_optional(&mut *tx)
            .await?;
    let Some(upload) = upload else {
        return Err(ApiError::not_found("mesh", &id));
    };
    let busy: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM jobs WHERE mesh_id = ? AND status IN ('queued', 'running')",
    )
    .bind(&id)
    .fetch_one(&mut *tx)
    .await?;
    if busy > 0 {
        return Err(ApiError::conflict(format!(
            "mesh `{id}` is used by {busy} queued or running job(s); cancel them or wait"
        )));
    }
    sqlx::query("DELETE FROM meshes WHERE id = ?")
        .bind(&id)
        .execute(&mut *tx)
        .await?;
    sqlx::query("DELETE FROM uploads WHERE id = ?")
        .bind(&upload)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(StatusCode::NO_CONTENT.into_response())
}
