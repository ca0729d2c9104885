//! The OpenAPI document, generated from the routes (utoipa + utoipa-axum).
//!
//! Committed as `openapi/openapi.json`; `tests/service_openapi.rs` fails when the two
//! differ. Regenerate with `UPDATE_OPENAPI=1 cargo test --test service_openapi`.

use std::sync::OnceLock;

use utoipa::OpenApi;

/// The document's fixed parts; paths and schemas come from the routes.
#[derive(OpenApi, Debug)]
#[openapi(
    info(
        title = "rigidity",
        description = "Learns the rigid parts of a moving object from unaligned point clouds and \
                       tracks them. Upload a reference mesh and a capture sequence, submit a job, \
                       watch it, fetch transforms, weights and a skinned GLB. Every error is \
                       RFC 9457 application/problem+json.",
        license(name = "MIT OR Apache-2.0")
    ),
    tags(
        (name = "meshes", description = "Reference meshes"),
        (name = "sequences", description = "Capture sequences"),
        (name = "jobs", description = "Solver jobs: the queue"),
        (name = "results", description = "Results of succeeded jobs"),
        (name = "system", description = "Health, readiness, metrics, this document"),
    )
)]
pub struct ApiDoc;

/// The base document the routes are added to.
pub fn base() -> utoipa::openapi::OpenApi {
    let mut doc = ApiDoc::openapi();
    // The crate version would make every release change the committed copy; the API
    // version is what the paths carry.
    doc.info.version = "1".into();
    doc
}

/// The whole document.
pub fn spec() -> utoipa::openapi::OpenApi {
    crate::service::api::routes().split_for_parts().1
}

/// The whole document as pretty JSON (computed once).
pub fn spec_json() -> String {
    static JSON: OnceLock<String> = OnceLock::new();
    JSON.get_or_init(|| {
        spec()
            .to_pretty_json()
            .unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    })
    .clone()
}
