//! `cargo xtask gen-broken-corpus`: writes `tactile_io::corpus` to fixtures/broken-episodes/.

use std::path::PathBuf;

use anyhow::Context;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Output folder (default: fixtures/broken-episodes in the workspace).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let out = args.out.clone().unwrap_or_else(|| crate::workspace_root().join("fixtures/broken-episodes"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut manifest = Vec::new();
    for case in tactile_io::corpus::broken_episodes() {
        let path = out.join(case.name);
        std::fs::write(&path, &case.bytes).with_context(|| format!("writing {}", path.display()))?;
        manifest.push(serde_json::json!({ "file": case.name, "expect": case.expect, "mentions": case.mentions }));
        println!("{:32} {:>7} bytes  -> {:?}", case.name, case.bytes.len(), case.expect);
    }
    let valid = out.join("valid_seed.mcap");
    std::fs::write(&valid, tactile_io::corpus::valid_episode())
        .with_context(|| format!("writing {}", valid.display()))?;
    let manifest_path = out.join("manifest.json");
    std::fs::write(&manifest_path, serde_json::to_string_pretty(&manifest)? + "\n")
        .with_context(|| format!("writing {}", manifest_path.display()))?;
    println!("wrote {} cases and valid_seed.mcap to {}", manifest.len(), out.display());
    Ok(())
}
