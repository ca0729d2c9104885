//! The web viewer: the pages and their assets, compiled into the binary from `web/`.
//!
//! `GET /` is the home page (jobs, meshes, sequences, and a form to submit a job);
//! `GET /jobs/{id}` a job's page (the skinned GLB played with three.js, the frame's points,
//! per-frame charts, the parts). Every file under `web/` is served at `/assets/<path>`:
//! the pages' ES modules and the vendored three.js, so the viewer works with no internet.
//! The pages talk to the v1 API like any client, with the key the user typed (kept in the
//! tab's `sessionStorage`); these routes themselves need no key: they hold no data.

use std::borrow::Cow;

use axum::Router;
use axum::body::Bytes;
use axum::extract::Path;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use rust_embed::Embed;

use super::AppState;
use super::api::header_items;
use super::db::hex;
use super::problem::ApiError;

/// The files under `web/`, embedded at compile time (in every profile).
#[derive(Debug, Embed)]
#[folder = "web/"]
struct Assets;

/// The pages may load only what this server serves: no CDN, no other origin.
const CONTENT_SECURITY_POLICY: &str = "default-src 'self'; script-src 'self' 'unsafe-inline'; \
     style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; connect-src 'self' data: blob:; \
     object-src 'none'; base-uri 'none'; frame-ancestors 'none'";

/// The viewer's routes (outside `/v1`, not in the OpenAPI document).
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/", get(home))
        .route("/jobs/{id}", get(job_page))
        .route("/assets/{*path}", get(asset))
}

async fn home(headers: HeaderMap) -> Response {
    page("index.html", &headers)
}

async fn job_page(Path(_id): Path<String>, headers: HeaderMap) -> Response {
    // The page reads the id from its URL and asks the API; an unknown id shows the 404 there.
    page("job.html", &headers)
}

async fn asset(Path(path): Path<String>, headers: HeaderMap) -> Response {
    match Assets::get(&path) {
        Some(file) => serve(&path, file, &headers),
        None => ApiError::new(
            StatusCode::NOT_FOUND,
            "not-found",
            format!("no asset `{path}`"),
        )
        .into_response(),
    }
}

fn page(name: &str, headers: &HeaderMap) -> Response {
    match Assets::get(name) {
        Some(file) => serve(name, file, headers),
        None => ApiError::internal(&format!("the viewer's {name} is not embedded")).into_response(),
    }
}

/// One embedded file with its content type, a strong ETag (its SHA-256) and cache headers;
/// `304 Not Modified` when the client's `If-None-Match` names it.
fn serve(path: &str, file: rust_embed::EmbeddedFile, headers: &HeaderMap) -> Response {
    let hash = file.metadata.sha256_hash();
    let etag = format!("\"{}\"", hex(&hash[..16]));
    let fresh = header_items(headers, header::IF_NONE_MATCH).any(|t| t == etag || t == "*");
    let mut response = if fresh {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        // Embedded files are 'static: serve them without a copy.
        let body = match file.data {
            Cow::Borrowed(bytes) => Bytes::from_static(bytes),
            Cow::Owned(bytes) => Bytes::from(bytes),
        };
        body.into_response()
    };
    let h = response.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(content_type(path)),
    );
    if let Ok(v) = HeaderValue::from_str(&etag) {
        h.insert(header::ETAG, v);
    }
    // The vendored libraries are pinned: cache them for a day. The pages and their own code
    // change with the server: revalidate every time (a 304 while unchanged).
    let cache = if path.starts_with("vendor/") {
        "public, max-age=86400"
    } else {
        "no-cache"
    };
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static(cache));
    h.insert(
        "x-content-type-options",
        HeaderValue::from_static("nosniff"),
    );
    if path.ends_with(".html") {
        h.insert(
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static(CONTENT_SECURITY_POLICY),
        );
    }
    response
}

/// The content type of a served file, by its extension.
fn content_type(path: &str) -> &'static str {
    match path.rsplit_once('.').map(|(_, ext)| ext) {
        Some("html") => "text/html; charset=utf-8",
        Some("js" | "mjs") => "text/javascript; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("json") => "application/json",
        Some("svg") => "image/svg+xml",
        Some("png") => "image/png",
        Some("txt") | None => "text/plain; charset=utf-8",
        Some(_) => "application/octet-stream",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_asset_has_a_known_content_type() {
        let names: Vec<_> = Assets::iter().collect();
        assert!(names.iter().any(|n| n == "index.html"), "{names:?}");
        assert!(names.iter().any(|n| n == "job.html"), "{names:?}");
        for name in names {
            // LICENSE and VERSION are plain text; everything else has its own type.
            let known = content_type(&name) != "application/octet-stream";
            assert!(known, "{name} would be served as application/octet-stream");
        }
    }

    #[test]
    fn pages_import_only_what_is_embedded() {
        // Every `/assets/…` path a page or module names must be a file we serve.
        for name in Assets::iter() {
            if !(name.ends_with(".html") || name.ends_with(".js")) || name.starts_with("vendor/") {
                continue;
            }
            let file = Assets::get(&name).unwrap();
            let text = String::from_utf8_lossy(&file.data);
            for (i, _) in text.match_indices("/assets/") {
                let rest = &text[i + "/assets/".len()..];
                let end = rest
                    .find(['"', '\'', '`', ')', ' ', '?', '#'])
                    .unwrap_or(rest.len());
                let path = &rest[..end];
                if path.is_empty() || path.ends_with('/') {
                    continue; // an import map prefix such as /assets/vendor/three/addons/
                }
                assert!(Assets::get(path).is_some(), "{name} names /assets/{path}");
            }
        }
    }
}
