//! The service layer: gRPC ([`grpc`]) and REST ([`http`]) adapters over the same service
//! functions ([`labelling`], [`covariance`]), errors mapped in one place ([`error`]), and the server process
//! ([`server`]).

pub mod covariance;
pub mod data_root;
pub mod error;
pub mod evaluation;
pub mod filter;
pub mod grpc;
pub mod http;
pub mod labelling;
pub mod server;

pub use error::ApiError;
