//! The use cases, free of any transport: predict and models ([`covariance`]), labelling jobs and
//! job paging ([`labelling`]), evaluations ([`evaluation`]), trajectory filtering ([`filter`]), the state `/metrics`
//! reports ([`monitoring`])
//! and data-root resolution ([`data_root`]). gRPC, REST and the CLI call these; each renders
//! the results its own way. Every failure is one [`ServiceError`].

pub mod covariance;
pub mod data_root;
pub mod error;
pub mod evaluation;
pub mod filter;
pub mod labelling;
pub mod monitoring;
pub mod pools;

pub use error::ServiceError;
