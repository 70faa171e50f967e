//! Compiles proto/wavebreak/v1/*.proto with protox (pure Rust, so no protoc is needed) and
//! generates the prost messages and tonic client/server; also writes the encoded descriptor set
//! that gRPC reflection serves.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protos = ["wavebreak/v1/learner.proto"];
    for p in &protos {
        println!("cargo:rerun-if-changed={p}");
    }
    let mut compiler = protox::Compiler::new(["."])?;
    compiler.include_source_info(true).include_imports(true);
    compiler.open_files(protos)?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out_dir.join("wavebreak_descriptor.bin"),
        compiler.encode_file_descriptor_set(),
    )?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .bytes(".wavebreak.v1.PolicyUpdate.weights")
        .compile_fds(compiler.file_descriptor_set())?;
    Ok(())
}
