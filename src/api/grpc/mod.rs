//! gRPC adapters (tonic): each converts messages and calls the service functions of `api/`.

pub mod convert;
pub mod covariance;
pub mod evaluation;
pub mod filter;
pub mod labelling;

/// Code generated from `proto/scancov/v1/*.proto`.
pub mod pb {
    tonic::include_proto!("scancov.v1");
}

/// The encoded descriptor set, for gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/scancov_descriptor.bin"));
