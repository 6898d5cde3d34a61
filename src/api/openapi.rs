//! The REST contract: an OpenAPI 3.1 document generated from the handlers' annotations in
//! [`super::http`] (utoipa), served at `GET /v1/openapi.json` and committed as
//! `docs/openapi.json` (`tests/openapi.rs` keeps the copy current; `SCANCOV_UPDATE_OPENAPI=1`
//! rewrites it). The errors every operation can answer (401 and 403 from the key layer, 413
//! from the body limit, 500, and 504 from the request timeout) are added here once rather than
//! on each handler.

use std::sync::OnceLock;

use utoipa::openapi::path::Operation;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::openapi::{
    ContentBuilder, HttpMethod, OpenApi as Document, Ref, RefOr, ResponseBuilder,
    header::HeaderBuilder, schema::Type,
};
use utoipa::{Modify, OpenApi};

use super::{http, observe};

/// The security scheme's name in the document (the `security(...)` attribute of `ApiDoc` repeats it:
/// the macro takes only a literal).
const BEARER: &str = "api_key";

#[derive(OpenApi)]
#[openapi(
    info(
        title = "scancov",
        description = "Covariances of ICP registration errors predicted from one LiDAR scan, \
            Monte Carlo labelling jobs, an EKF over trajectories and evaluations. Errors are \
            `{\"error\": {\"code\", \"message\"}}` with the gRPC status name as `code`. Keys \
            are bearer tokens with a role (predict, jobs, admin); see the README's \
            \"Running in production\"."
    ),
    paths(
        http::submit, http::list, http::get_job, http::cancel, http::delete, http::labels,
        http::list_models, http::get_model, http::reload_model, http::predict_raw, http::filter,
        http::submit_evaluation, http::list_evaluations, http::get_evaluation,
        http::evaluation_plot, http::healthz, http::readyz, observe::scrape, openapi_json,
    ),
    security(("api_key" = [])),
    modifiers(&Contract),
    tags(
        (name = "jobs", description = "Monte Carlo labelling jobs and their labels"),
        (name = "evaluations", description = "Evaluations: APE/RPE of per-frame vs fixed covariances"),
        (name = "models", description = "The model repository"),
        (name = "filter", description = "The EKF over a trajectory"),
        (name = "health", description = "Open without a key"),
    )
)]
struct ApiDoc;

/// `GET /v1/openapi.json`: this document (open like the health endpoints).
#[utoipa::path(get, path = "/v1/openapi.json", tag = "health", security(()),
    responses((status = 200, description = "The OpenAPI 3.1 document", body = Object)))]
pub(super) async fn openapi_json() -> axum::response::Response {
    use axum::response::IntoResponse;
    (
        [(axum::http::header::CONTENT_TYPE, "application/json")],
        json(),
    )
        .into_response()
}

struct Contract;

impl Modify for Contract {
    fn modify(&self, doc: &mut Document) {
        doc.components
            .get_or_insert_with(Default::default)
            .add_security_scheme(
                BEARER,
                SecurityScheme::Http(
                    HttpBuilder::new()
                        .scheme(HttpAuthScheme::Bearer)
                        .description(Some(
                            "`authorization: Bearer <key>`; without a key file the server \
                             is open on loopback only",
                        ))
                        .build(),
                ),
            );
        for item in doc.paths.paths.values_mut() {
            for (method, operation) in [
                (HttpMethod::Get, &mut item.get),
                (HttpMethod::Post, &mut item.post),
                (HttpMethod::Delete, &mut item.delete),
            ] {
                if let Some(operation) = operation {
                    add_common_errors(method, operation);
                }
            }
        }
    }
}

fn add_common_errors(method: HttpMethod, operation: &mut Operation) {
    // `security(())` marks the open endpoints: no key, so no 401/403.
    let open = operation
        .security
        .as_ref()
        .is_some_and(|s| s.iter().all(|r| r == &Default::default()));
    let mut errors = vec![
        ("500", "An internal error (logged with the request id)"),
        (
            "504",
            "The request took longer than request_timeout_seconds",
        ),
    ];
    if !open {
        errors.push(("401", "A missing, malformed or unknown key"));
        errors.push(("403", "The key's role does not grant this call"));
    }
    if method == HttpMethod::Post {
        errors.push(("413", "The body is larger than the limit"));
    }
    for (status, description) in errors {
        if operation.responses.responses.contains_key(status) {
            continue;
        }
        let mut response = ResponseBuilder::new().description(description).content(
            "application/json",
            ContentBuilder::new()
                .schema(Some(RefOr::Ref(Ref::from_schema_name("ErrorBody"))))
                .build(),
        );
        if status == "401" {
            response = response.header(
                "WWW-Authenticate",
                HeaderBuilder::new()
                    .schema(utoipa::openapi::ObjectBuilder::new().schema_type(Type::String))
                    .description(Some("`Bearer` (RFC 6750)"))
                    .build(),
            );
        }
        operation
            .responses
            .responses
            .insert(status.into(), RefOr::T(response.build()));
    }
}

/// The document.
pub fn document() -> Document {
    ApiDoc::openapi()
}

/// The document as pretty JSON with a final newline (the committed `docs/openapi.json`).
pub fn json() -> String {
    static JSON: OnceLock<String> = OnceLock::new();
    JSON.get_or_init(|| {
        let mut text = document()
            .to_pretty_json()
            .expect("the OpenAPI document serialises");
        text.push('\n');
        text
    })
    .clone()
}
