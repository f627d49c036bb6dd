//! Compiles the recording's protobuf schemas (`proto/`) with protox, a
//! protobuf compiler in Rust (no `protoc` needed), into
//!
//! - `$OUT_DIR/descriptors.bin`: the FileDescriptorSet of every file, without
//!   source info — the schema data of every protobuf channel of
//!   `recording.mcap`, as MCAP's protobuf profile asks;
//! - `$OUT_DIR/quad_ilc.rs`, `$OUT_DIR/foxglove.rs`: the message types (prost).

use std::path::PathBuf;

const FILES: [&str; 3] = [
    "quad_ilc/samples.proto",
    "foxglove/PoseInFrame.proto",
    "foxglove/PosesInFrame.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    let mut compiler = protox::Compiler::new(["proto"])?;
    compiler
        .include_imports(true)
        .include_source_info(true)
        .open_files(FILES)?;
    // The comments become the types' docs; the recording carries the set without them.
    let with_docs = compiler.file_descriptor_set();
    let mut bare = with_docs.clone();
    for file in &mut bare.file {
        file.source_code_info = None;
    }
    std::fs::write(
        out.join("descriptors.bin"),
        prost::Message::encode_to_vec(&bare),
    )?;
    prost_build::Config::new()
        .out_dir(&out)
        .compile_fds(with_docs)?;
    Ok(())
}
