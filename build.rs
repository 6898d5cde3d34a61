//! Compiles proto/ with protox (no `protoc` needed) and writes the descriptor set for reflection;
//! watches migrations/, which `sqlx::migrate!` embeds, so a new migration file rebuilds the crate.

use std::path::PathBuf;

use prost::Message;

const PROTOS: &[&str] = &[
    "proto/scancov/v1/types.proto",
    "proto/scancov/v1/labelling.proto",
    "proto/scancov/v1/covariance.proto",
    "proto/scancov/v1/filter.proto",
    "proto/scancov/v1/evaluation.proto",
    "proto/inference/grpc_service.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    println!("cargo:rerun-if-changed=migrations");
    let fds = protox::compile(PROTOS, ["proto"])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("scancov_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure().compile_fds(fds)?;
    Ok(())
}
