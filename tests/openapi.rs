//! The REST contract (`docs/openapi.json`, issue 16): the committed copy is the document the
//! handlers generate, and the document says what the transport does — OpenAPI 3.1, bearer keys
//! on every operation but the open ones, and the `{"error": {code, message}}` body on every
//! error answer. Against a live server, `tests/python/test_openapi.py` runs schemathesis.

use std::collections::BTreeSet;
use std::path::Path;

use serde_json::Value;

const OPEN: [&str; 4] = ["/healthz", "/readyz", "/metrics", "/v1/openapi.json"];

fn document() -> Value {
    serde_json::from_str(&scancov::api::openapi::json()).unwrap()
}

#[test]
fn the_committed_document_is_current() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/openapi.json");
    let current = scancov::api::openapi::json();
    if std::env::var_os("SCANCOV_UPDATE_OPENAPI").is_some() {
        std::fs::write(&path, &current).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == current,
        "docs/openapi.json is not what the handlers generate: rewrite it with \
         `SCANCOV_UPDATE_OPENAPI=1 cargo test --release --test openapi` and commit it"
    );
}

#[test]
fn every_route_is_described() {
    let doc = document();
    assert!(
        doc["openapi"].as_str().unwrap().starts_with("3.1"),
        "{}",
        doc["openapi"]
    );
    let paths: BTreeSet<&str> = doc["paths"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    // The router's routes (src/api/http.rs), written out: a route added without an annotation
    // fails here. The Open Inference Protocol's `/v2/…` (src/api/oip_http.rs) is described by
    // that protocol's own specification, not here; the dashboard's `/` and `/ui/{file}`
    // (src/api/dashboard.rs) are pages, not API.
    let routes: BTreeSet<&str> = [
        "/v1/jobs",
        "/v1/jobs/{id}",
        "/v1/jobs/{id}/cancel",
        "/v1/jobs/{id}/labels",
        "/v1/models",
        "/v1/models/{name}",
        "/v1/models/{name}/reload",
        "/v1/models/{name}/predict",
        "/v1/filter",
        "/v1/evaluations",
        "/v1/evaluations/{id}",
        "/v1/evaluations/{id}/plots/{file}",
    ]
    .into_iter()
    .chain(OPEN)
    .collect();
    assert_eq!(paths, routes);
}

#[test]
fn keys_and_errors_are_declared_on_every_operation() {
    let doc = document();
    assert_eq!(
        doc["components"]["securitySchemes"]["api_key"]["scheme"],
        "bearer"
    );
    let error_ref = "#/components/schemas/ErrorBody";
    let error = &doc["components"]["schemas"]["ErrorBody"];
    assert_eq!(error["required"], serde_json::json!(["error"]), "{error}");
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            let responses = op["responses"].as_object().unwrap();
            let open = op["security"] == serde_json::json!([{}]);
            assert_eq!(
                open,
                OPEN.contains(&path.as_str()),
                "{method} {path}: security"
            );
            for needed in ["500", "504"] {
                assert!(
                    responses.contains_key(needed),
                    "{method} {path}: no {needed}"
                );
            }
            if !open {
                for needed in ["401", "403"] {
                    assert!(
                        responses.contains_key(needed),
                        "{method} {path}: no {needed}"
                    );
                }
                assert!(
                    responses["401"]["headers"]
                        .get("WWW-Authenticate")
                        .is_some(),
                    "{method} {path}: a 401 names the scheme"
                );
            }
            for (status, response) in responses {
                if status.starts_with('4') || status.starts_with('5') {
                    assert_eq!(
                        response["content"]["application/json"]["schema"]["$ref"], error_ref,
                        "{method} {path} {status}"
                    );
                }
            }
        }
    }
}
