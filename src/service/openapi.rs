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
    let mut doc = crate::service::api::routes().split_for_parts().1;
    document_api_keys(&mut doc);
    doc
}

/// Name of the bearer security scheme in the document.
pub const SECURITY_SCHEME: &str = "api_key";

/// Adds the bearer scheme, and on every route that may need a key (every `/v1` route;
/// `/metrics` and `/openapi.json`, which need one only when protected) its 401 answer and
/// security requirement.
fn document_api_keys(doc: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::security::{
        HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme,
    };
    use utoipa::openapi::{
        ContentBuilder, HeaderBuilder, Ref, RefOr, ResponseBuilder, Type, schema::Object,
    };
    let components = doc.components.get_or_insert_with(Default::default);
    components.add_security_scheme(
        SECURITY_SCHEME,
        SecurityScheme::Http(
            HttpBuilder::new()
                .scheme(HttpAuthScheme::Bearer)
                .description(Some(
                    "An API key's secret, when the server is configured with keys \
                 (--api-keys-file, RIGIDITY_API_KEYS). Without keys the service is open.",
                ))
                .build(),
        ),
    );
    let unauthorized = ResponseBuilder::new()
        .description("No valid API key (keys are configured)")
        .content(
            crate::service::problem::PROBLEM_JSON,
            ContentBuilder::new()
                .schema(Some(Ref::from_schema_name("Problem")))
                .build(),
        )
        .header(
            "WWW-Authenticate",
            HeaderBuilder::new()
                .schema(Object::with_type(Type::String))
                .description(Some("`Bearer realm=\"rigidity\"`"))
                .build(),
        )
        .build();
    for (path, item) in doc.paths.paths.iter_mut() {
        let always = path.starts_with("/v1/");
        let optional = path == "/metrics" || path == "/openapi.json";
        if !(always || optional) {
            continue;
        }
        let key = SecurityRequirement::new(SECURITY_SCHEME, Vec::<String>::new());
        let security = if always {
            vec![key]
        } else {
            vec![SecurityRequirement::default(), key]
        };
        let operations = [
            &mut item.get,
            &mut item.put,
            &mut item.post,
            &mut item.delete,
            &mut item.patch,
        ];
        for op in operations.into_iter().flatten() {
            op.responses
                .responses
                .insert("401".into(), RefOr::T(unauthorized.clone()));
            op.security = Some(security.clone());
        }
    }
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
