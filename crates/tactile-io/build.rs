//! Compiles `proto/tacwam/*.proto` with protox (a protobuf compiler in Rust, no `protoc`):
//! one `FileDescriptorSet` per message for the MCAP schemas (each schema embeds its own file
//! once), and the Rust types through prost-build.

use std::path::PathBuf;

use prost::Message;

const MESSAGES: [&str; 3] = ["TactileField", "JointState", "JointCommand"];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    let files: Vec<String> = MESSAGES.iter().map(|m| format!("tacwam/{m}.proto")).collect();
    for (m, file) in MESSAGES.iter().zip(&files) {
        let set = protox::Compiler::new(["proto"])?
            .include_imports(true)
            .include_source_info(false)
            .open_file(file)?
            .file_descriptor_set();
        std::fs::write(out.join(format!("{m}.fds")), set.encode_to_vec())?;
    }
    let all = protox::Compiler::new(["proto"])?.include_imports(true).open_files(&files)?.file_descriptor_set();
    prost_build::Config::new().compile_fds(all)?;
    Ok(())
}
