//! `/v1/meshes`: reference meshes (GLB or glTF JSON with embedded buffers).

use axum::extract::{Path, Query, Request, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::{
    BodyRoute, Page, PageQuery, binary, blocking, content_type, created, page_of, read_body,
};
use crate::service::AppState;
use crate::service::auth::Owner;
use crate::service::db::resources::{Deleted, MeshRow, NewMesh, NewUpload};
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

fn mesh_of(row: MeshRow) -> Result<MeshDoc, sqlx::Error> {
    let bbox: BboxDoc = serde_json::from_str(&row.bbox).map_err(|e| sqlx::Error::ColumnDecode {
        index: "bbox".into(),
        source: Box::new(e),
    })?;
    Ok(MeshDoc {
        id: row.id,
        name: row.name,
        vertex_count: row.vertex_count as usize,
        triangle_count: row.triangle_count as usize,
        bbox,
        created_at: row.created_at,
        content_type: row.content_type,
        size_bytes: row.size_bytes,
        sha256: row.sha256,
    })
}

/// The mesh `id` of `owner`, if any.
pub async fn find_mesh(state: &AppState, owner: &str, id: &str) -> ApiResult<Option<MeshDoc>> {
    let row = state.db.find_mesh(owner, id).await?;
    Ok(row.map(mesh_of).transpose()?)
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
    let bbox_json = serde_json::to_string(&bbox).map_err(|e| ApiError::internal(&e))?;
    state
        .db
        .insert_mesh(&NewMesh {
            id: &id,
            owner: owner.as_str(),
            name: q.name.as_deref(),
            upload: NewUpload {
                id: &upload_id,
                content_type: &ct,
                sha256: &sha,
                bytes: &body,
            },
            vertex_count: mesh.vertices.len() as i64,
            triangle_count: mesh.triangles.len() as i64,
            bbox: &bbox_json,
            created_at: &now,
        })
        .await?;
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
    let rows = state.db.list_meshes(owner.as_str(), b.page()).await?;
    let rows = rows
        .into_iter()
        .map(|r| Ok((r.seq, mesh_of(r)?)))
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
    let (stored, bytes) = state
        .db
        .mesh_content(owner.as_str(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("mesh", &id))?;
    let content_type = MESH_TYPES
        .into_iter()
        .find(|t| *t == stored)
        .ok_or_else(|| ApiError::internal(&format!("mesh {id} is stored as `{stored}`")))?;
    Ok(binary(content_type, bytes))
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
    match state.db.delete_mesh(owner.as_str(), &id).await? {
        Deleted::Yes => {}
        Deleted::NotFound => return Err(ApiError::not_found("mesh", &id)),
        Deleted::InUse(busy) => {
            return Err(ApiError::conflict(format!(
                "mesh `{id}` is used by {busy} queued or running job(s); cancel them or wait"
            )));
        }
    }
    Ok(StatusCode::NO_CONTENT.into_response())
}
