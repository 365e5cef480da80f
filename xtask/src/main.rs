//! `cargo xtask`: the project's commands. Each subcommand is one file and stays thin: the logic
//! it runs lives in the library crates, where it is tested (matklad's xtask pattern).

mod check_parity;
mod ci;
mod dagger;
mod demo_episode;
mod eval_stage1;
mod eval_trials;
mod gen_broken_corpus;
mod gen_demos;
mod gpu_check;
mod hardware;
mod import_weights;
mod info;
mod lerobot_io;
mod mot_info;
mod record;
mod replay_check;
mod sensor_probe;
mod show_mask;
mod sim_check;
mod sim_snapshot;
mod train;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "cargo xtask", about = "TacWAM project commands")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Recompute the FastWAM parity case and compare every output (exit 1 above 1e-4).
    CheckParity(check_parity::Args),
    /// For a machine with a GPU: the parity fixture on the device, then a training step and an
    /// action chunk at the tiny, small and paper presets; one JSON line.
    GpuCheck(gpu_check::Args),
    /// Format check, clippy with warnings denied, and the full test suite (what CI runs).
    Ci(ci::Args),
    /// One round of DAgger on the simulator: a policy's trials taken over by the expert at a
    /// seeded frame, the expert's frames from the policy's states saved as new episodes.
    Dagger(dagger::Args),
    /// Write a procedurally generated demo episode to MCAP, read it back, print its index,
    /// synchronization report and statistics.
    DemoEpisode(demo_episode::Args),
    /// Record demonstrations to MCAP from the Piper + Xense rig (or `--sim`), with a terminal UI.
    Record(record::Args),
    /// Record expert demonstrations in the simulator (MCAP episodes + stats.json).
    GenDemos(gen_demos::Args),
    /// Regenerate the corpus of broken episodes under fixtures/broken-episodes/.
    GenBrokenCorpus(gen_broken_corpus::Args),
    /// Press one synthetic tactile pad at its centre and print the contact result as JSON.
    SensorProbe(sensor_probe::Args),
    /// Run a scripted controller (expert, observable or open-loop) on seeded trials; one JSON line per task.
    SimCheck(sim_check::Args),
    /// Render the overhead, wrist and tactile views of a cherry grasp to PNG (docs/images).
    SimSnapshot(sim_snapshot::Args),
    /// Print a mask variant's visibility matrix (rows = queries, 1 = may read).
    ShowMask(show_mask::Args),
    /// Train: Stage 1 (SAF) now; `--stage`, `--preset`, `--config FILE`, `--resume`, key=value overrides.
    Train(train::Args),
    /// Evaluate a Stage 1 checkpoint: per-head errors in physical units, z_tac contact separation.
    EvalStage1(eval_stage1::Args),
    /// Closed-loop trials of trained policies on the simulator: results, tables with Wilson
    /// intervals, force-rollout figures, per-trial MCAP records.
    EvalTrials(eval_trials::Args),
    /// Open-loop check of a policy on its training and held-out episodes: per-joint errors in
    /// physical units, beside the hold-position and mean-action references.
    ReplayCheck(replay_check::Args),
    /// Import published weights (Wan2.2-TI2V-5B DiT, FastWAM ActionDiT, Wan2.2 VAE) into an
    /// import folder that `train.init_from` starts Stage 2 from; `--dry-run` prints the mapping.
    ImportWeights(import_weights::Args),
    /// Read a LeRobot v3.0 dataset into MCAP episodes + stats.json (`--map` names the streams).
    ImportLerobot(lerobot_io::ImportArgs),
    /// Write MCAP episodes as a LeRobot v3.0 dataset that LeRobot's own loader reads.
    ExportLerobot(lerobot_io::ExportArgs),
    /// The generator presets' widths and parameter counts.
    MotInfo(mot_info::Args),
    /// Show the compute device a run would use, and check it with a small computation.
    Info(info::Args),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Ci(args) => ci::run(&args),
        Command::CheckParity(args) => check_parity::run(&args),
        Command::Dagger(args) => dagger::run(&args),
        Command::DemoEpisode(args) => demo_episode::run(&args),
        Command::GenBrokenCorpus(args) => gen_broken_corpus::run(&args),
        Command::GenDemos(args) => gen_demos::run(&args),
        Command::GpuCheck(args) => gpu_check::run(&args),
        Command::Info(args) => info::run(&args),
        Command::ImportWeights(args) => import_weights::run(&args),
        Command::ImportLerobot(args) => lerobot_io::import(&args),
        Command::ExportLerobot(args) => lerobot_io::export(&args),
        Command::MotInfo(args) => mot_info::run(&args),
        Command::Record(args) => record::run(&args),
        Command::Train(args) => train::run(&args),
        Command::EvalStage1(args) => eval_stage1::run(&args),
        Command::EvalTrials(args) => eval_trials::run(&args),
        Command::ReplayCheck(args) => replay_check::run(&args),
        Command::ShowMask(args) => show_mask::run(&args),
        Command::SensorProbe(args) => sensor_probe::run(&args),
        Command::SimSnapshot(args) => sim_snapshot::run(&args),
        Command::SimCheck(args) => sim_check::run(&args),
    }
}

/// The workspace root (xtask lives one level below it).
fn workspace_root() -> std::path::PathBuf {
    let here = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    here.parent().unwrap_or(here).to_path_buf()
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    /// clap's own consistency checks over every subcommand (duplicate flags, bad defaults), which
    /// otherwise only fire when that subcommand is run.
    #[test]
    fn the_command_line_is_well_formed() {
        super::Cli::command().debug_assert();
    }

    #[test]
    fn eval_trials_parses_its_defaults_and_the_sensor_flags() {
        use clap::Parser;
        for args in [
            &["xtask", "eval-trials"][..],
            &["xtask", "eval-trials", "--conditions", "demos", "--sensors", "paper", "--camera-px", "128"],
            &["xtask", "gen-demos", "--camera-px", "128"],
        ] {
            assert!(super::Cli::try_parse_from(args).is_ok(), "{args:?}");
        }
        assert!(super::Cli::try_parse_from(["xtask", "eval-trials", "--conditions", "train"]).is_err());
    }
}
