//! The transports: gRPC ([`grpc`]) and REST ([`http`]) render the results of the use cases in
//! `service/`; [`error`] maps a `ServiceError` to a gRPC status and an HTTP response, once each.

pub mod error;
pub mod grpc;
pub mod http;
