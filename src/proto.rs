//! The wire types generated from `proto/scancov/v1/*.proto` and `proto/inference/` ([`oip`]) (prost messages, tonic clients and
//! servers) and their encoded descriptor set (for gRPC reflection). The gRPC transport
//! (`api::grpc`) renders service results into them; clients (`scancov loadtest`, tests) call the
//! server with them. The use cases in `service/` never see them.

// A PredictStream result holds a whole PredictResponse beside a small error; boxing generated
// oneof variants is not prost's choice to make here.
#![allow(clippy::large_enum_variant)]

tonic::include_proto!("scancov.v1");

/// The Open Inference Protocol's `inference` package (`proto/inference/grpc_service.proto`).
pub mod oip {
    tonic::include_proto!("inference");
}

/// The encoded descriptor set, for gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/scancov_descriptor.bin"));
