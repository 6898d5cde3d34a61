//! The transports: gRPC ([`grpc`]) and REST ([`http`], and the Open Inference Protocol's `/v2` in
//! [`oip_http`]) render the results of the use cases in
//! `service/`; [`error`] maps a `ServiceError` to a gRPC status and an HTTP response, once each;
//! [`auth`] is the API-key layer around both, [`observe`] request ids, spans and metrics (and `/metrics`), [`tls`] TLS for both;
//! [`openapi`] the REST contract; [`dashboard`] the web pages at `/`, which use REST only.

pub mod auth;
pub mod dashboard;
pub mod error;
pub mod grpc;
pub mod http;
pub mod observe;
pub mod oip_http;
pub mod openapi;
pub mod tls;
