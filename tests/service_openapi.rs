//! The OpenAPI document served at /openapi.json is the committed `openapi/openapi.json`.
//!
//! After changing a route, regenerate the copy with
//! `UPDATE_OPENAPI=1 cargo test --test service_openapi`.

mod common;

use std::path::Path;

use common::TestServer;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn served_spec_is_the_committed_copy() {
    let s = TestServer::start(|_| {}).await;
    let r = s.get("/openapi.json").await;
    assert_eq!(r.status().as_u16(), 200);
    let served = r.text().await.unwrap();
    s.shutdown().await;
    assert_eq!(served, rigidity::service::openapi::spec_json());
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.json");
    let served = format!("{served}\n");
    if std::env::var_os("UPDATE_OPENAPI").is_some() {
        std::fs::write(&path, &served).expect("write openapi/openapi.json");
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == served,
        "openapi/openapi.json differs from the served document; regenerate it with \
         `UPDATE_OPENAPI=1 cargo test --test service_openapi`"
    );
}

#[test]
fn every_operation_documents_its_errors() {
    let spec: serde_json::Value =
        serde_json::from_str(&rigidity::service::openapi::spec_json()).unwrap();
    let paths = spec["paths"].as_object().unwrap();
    assert!(paths.len() >= 14, "{:?}", paths.keys());
    for (path, item) in paths {
        for (method, op) in item.as_object().unwrap() {
            let responses = op["responses"].as_object().unwrap();
            assert!(
                responses.keys().any(|k| k.starts_with('2')),
                "{method} {path} documents no success"
            );
            if path.starts_with("/v1/") {
                assert!(
                    responses.contains_key("503"),
                    "{method} {path} does not document 503"
                );
                assert!(
                    responses.contains_key("401"),
                    "{method} {path} does not document 401"
                );
                assert_eq!(
                    op["security"][0]["api_key"],
                    serde_json::json!([]),
                    "{method} {path} names no API key requirement"
                );
            }
            if path.contains("{id}") {
                assert!(responses.contains_key("404"), "{method} {path} lacks 404");
            }
        }
    }
}
