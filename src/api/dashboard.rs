//! The web dashboard: static pages embedded in the binary, served at `/` and `/ui/{file}`.
//! They hold no data and need no key; everything they show they fetch from the REST API with
//! the key the user types in once (kept in the browser's localStorage).

use axum::Router;
use axum::extract::Path;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

use crate::service::ServiceError;

/// The embedded files: name, content type, bytes.
const ASSETS: [(&str, &str, &str); 3] = [
    (
        "index.html",
        "text/html; charset=utf-8",
        include_str!("dashboard/index.html"),
    ),
    (
        "app.js",
        "text/javascript; charset=utf-8",
        include_str!("dashboard/app.js"),
    ),
    (
        "style.css",
        "text/css; charset=utf-8",
        include_str!("dashboard/style.css"),
    ),
];

/// Scripts and styles only from this server; images may be blobs (the plots are fetched with
/// the key, then shown) or inline SVG.
const CSP: &str = "default-src 'self'; img-src 'self' blob: data:; style-src 'self'; \
                   script-src 'self'; connect-src 'self'; frame-ancestors 'none'";

fn asset(name: &str) -> Result<Response, ServiceError> {
    let (_, content_type, body) = ASSETS
        .iter()
        .find(|(n, _, _)| *n == name)
        .ok_or_else(|| ServiceError::NotFound(format!("the dashboard has no file {name:?}")))?;
    let mut response = (*body).into_response();
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    // A new binary may ship new pages: the browser asks again each time (they are small).
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    Ok(response)
}

async fn index() -> Result<Response, ServiceError> {
    asset("index.html")
}

async fn file(Path(name): Path<String>) -> Result<Response, ServiceError> {
    asset(&name)
}

pub fn router() -> Router {
    Router::new()
        .route("/", get(index))
        .route("/ui/{file}", get(file))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_asset_the_page_names_is_embedded() {
        let (_, _, html) = ASSETS[0];
        for (name, _, _) in &ASSETS[1..] {
            assert!(
                html.contains(&format!("/ui/{name}")),
                "index.html does not load {name}"
            );
        }
        assert!(asset("nope.js").is_err());
    }
}
