//! Generates the prost types from the .proto files with a vendored protoc, so nobody installs one.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    std::env::set_var("PROTOC", protoc);
    let files = [
        "proto/rally/game/v1/game.proto",
        "proto/rally/bus/v1/bus.proto",
    ];
    for file in files {
        println!("cargo:rerun-if-changed={file}");
    }
    prost_build::Config::new().compile_protos(&files, &["proto"])?;
    Ok(())
}
