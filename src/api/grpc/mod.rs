//! gRPC adapters (tonic): each converts messages, calls the use cases of `service/` and renders
//! their results into the typed messages of [`crate::proto`] ([`convert`]).

pub mod convert;
pub mod covariance;
pub mod evaluation;
pub mod filter;
pub mod inference;
pub mod labelling;

/// The generated wire types ([`crate::proto`]).
pub use crate::proto as pb;
pub use crate::proto::FILE_DESCRIPTOR_SET;
