//! `cargo xtask import-weights`: published checkpoints (a Wan2.2-TI2V-5B DiT, a FastWAM
//! ActionDiT backbone or FastWAM run, a Wan2.2 VAE) into an import folder that
//! `train.init_from` starts Stage 2 from. The mapping and its checks live in `pretrained`.

use std::path::PathBuf;

use pretrained::folder::OutDtype;
use pretrained::plan::{ImportPlan, Sources};
use trainer::stage2::Stage2Config;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Wan2.2-TI2V-5B DiT: its folder (the `diffusion_pytorch_model*.safetensors` shards with
    /// their index json and config.json), the index json, or one safetensors file.
    #[arg(long)]
    dit: Option<PathBuf>,
    /// The action (and tactile) expert's weights: FastWAM's ActionDiT backbone `.pt`
    /// (`scripts/preprocess_action_dit_backbone.py`), an ActionDiT state dict, or a FastWAM run
    /// (`step_*.pt`, or safetensors under `mixtures.*`).
    #[arg(long)]
    action: Option<PathBuf>,
    /// Wan2.2 VAE: `Wan2.2_VAE.pth` or a safetensors conversion (the encoder half is kept).
    #[arg(long)]
    vae: Option<PathBuf>,
    /// The Stage 2 preset whose generator the weights go into (paper: the paper's 5B video
    /// expert and 1024-wide action and tactile experts; cpu, sim, smoke: the `tiny` generator).
    #[arg(long, default_value = "paper")]
    preset: String,
    /// Stage 2 variant (variants without touch have no tactile expert).
    #[arg(long, default_value = "tacwam")]
    variant: String,
    /// The import folder to write (never replaced).
    #[arg(long, default_value = "runs/import")]
    out: PathBuf,
    /// Element type of the written tensors: f32, or bf16 (half the size).
    #[arg(long, default_value = "f32")]
    dtype: String,
    /// Print the mapping, parameter counts and problems; write nothing.
    #[arg(long)]
    dry_run: bool,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let dtype: OutDtype = args.dtype.parse().map_err(|e: String| anyhow::anyhow!("--dtype: {e}"))?;
    let mut stage2 = Stage2Config::preset(&args.preset)
        .ok_or_else(|| anyhow::anyhow!("--preset {:?}: expected paper, cpu, sim or smoke", args.preset))?;
    stage2.variant = args.variant.clone();
    let config = stage2.generator_config()?;
    let sources = Sources { dit: args.dit.clone(), action: args.action.clone(), vae: args.vae.clone() };
    let plan = ImportPlan::new(&sources, &args.preset, config)?;
    print!("{}", plan.summary());
    if args.dry_run {
        plan.check()?;
        println!("dry run: nothing written");
        return Ok(());
    }
    let report = plan.write(&args.out, dtype)?;
    println!(
        "wrote {}: {} generator tensors ({} parameters, {:?}), {} parameters left to the run's initialization{}",
        args.out.display(),
        report.generator_tensors,
        report.generator_parameters,
        dtype,
        report.fresh_parameters,
        report.vae.map_or(String::new(), |(dim, n, p)| format!(
            ", Wan2.2 VAE encoder at width {dim} ({n} tensors, {p} parameters)"
        )),
    );
    println!(
        "train from it: cargo xtask train --stage 2 --preset {} train.init_from={}",
        args.preset,
        args.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use mot_generator::model::MotModel;

    #[test]
    fn a_dry_run_writes_nothing_and_a_run_writes_the_folder_training_reads() {
        let tmp = tempfile::tempdir().unwrap();
        let mut smoke = Stage2Config::smoke();
        smoke.variant = "tacwam".into();
        let cfg = smoke.generator_config().unwrap();
        let run = tmp.path().join("fastwam.safetensors");
        let device = burn::tensor::Device::flex();
        mot_generator::weights::save_reference(&MotModel::new(cfg.without_tactile(), &device), &run).unwrap();
        let out = tmp.path().join("import");
        let mut args = Args {
            dit: None,
            action: Some(run),
            vae: Some(crate::workspace_root().join("fixtures/wan-vae-encoder/weights.safetensors")),
            preset: "smoke".into(),
            variant: "tacwam".into(),
            out: out.clone(),
            dtype: "bf16".into(),
            dry_run: true,
        };
        super::run(&args).unwrap();
        assert!(!out.exists(), "a dry run writes nothing");
        args.dry_run = false;
        super::run(&args).unwrap();
        let g = pretrained::folder::ImportedGenerator::open(&out).unwrap();
        assert!(g.differences(&cfg).is_empty());
        assert!(pretrained::folder::imported_vae(&out, &device).unwrap().is_some());
        let e = super::run(&args).unwrap_err().to_string();
        assert!(e.contains("exists"), "{e}");
        args.preset = "huge".into();
        assert!(super::run(&args).unwrap_err().to_string().contains("--preset"));
    }
}
