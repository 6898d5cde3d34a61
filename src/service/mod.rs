//! The use cases, free of any transport: predict and models ([`covariance`]), labelling jobs and
//! job paging ([`labelling`]), what a request may ask for ([`limits`]), evaluations ([`evaluation`]), trajectory filtering ([`filter`]), the Open Inference Protocol's view of the models ([`inference`]), the state `/metrics`
//! reports ([`monitoring`])
//! and data-root resolution ([`data_root`]). gRPC, REST and the CLI call these; each renders
//! the results its own way. Every failure is one [`ServiceError`].

pub mod covariance;
pub mod data_root;
pub mod error;
pub mod evaluation;
pub mod filter;
pub mod inference;
pub mod labelling;
pub mod limits;
pub mod monitoring;
pub mod pools;

pub use error::ServiceError;
