//! `cargo xtask demo-episode`: the data path end to end, on a procedurally generated episode.

use std::path::PathBuf;

use anyhow::Context;
use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeIndex, EpisodeReader, EpisodeWriter, SyncConfig, WriterConfig};
use tactile_io::payload::{ContactThreshold, EpisodeOutcome};
use tactile_io::stats::{DatasetStats, StatsAccumulator};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Output folder (the episode and its stats.json go here).
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Frames to generate (30 Hz).
    #[arg(long, default_value_t = 300)]
    frames: u32,
    /// Image geometry preset: tiny or paper.
    #[arg(long, default_value = "tiny")]
    preset: String,
    /// Varies the generated signals.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let geometry = match args.preset.as_str() {
        "tiny" => DemoConfig::tiny(),
        "paper" => DemoConfig::paper(),
        other => anyhow::bail!("--preset `{other}`: expected tiny or paper"),
    };
    let demo = DemoConfig { n_frames: args.frames, seed: args.seed, ..geometry };
    let path = args.out.join(format!("demo_seed{}.mcap", args.seed));

    let started = std::time::Instant::now();
    let mut writer = EpisodeWriter::create(&path, demo.meta(), &WriterConfig::default())?;
    for frame in demo.frames() {
        writer.write_frame(&frame)?;
    }
    writer.finish(&EpisodeOutcome { success: None, failure_reason: None })?;
    let write_time = started.elapsed();

    let index = EpisodeIndex::read(&path)?;
    println!("wrote {} in {write_time:.2?}", path.display());
    println!(
        "index: task `{}`, prompt \"{}\", {} frames, {:.2} s, {:.1} MiB",
        index.meta.task,
        index.meta.prompt,
        index.n_frames,
        index.duration_s(),
        index.file_bytes as f64 / (1 << 20) as f64
    );
    for s in &index.streams {
        println!("  {:24} {:22} {:5} messages", s.topic, s.schema, s.message_count);
    }

    let started = std::time::Instant::now();
    let reader = EpisodeReader::open(&path)?;
    let mut frames = reader.frames(SyncConfig::default())?;
    let mut stats = StatsAccumulator::default();
    let mut n_contact = 0;
    for frame in frames.by_ref() {
        let frame = frame?;
        n_contact += usize::from(frame.tactile.contact(ContactThreshold::default()));
        stats.add_frame(&frame);
    }
    let report = frames.report().clone();
    println!(
        "read back {} of {} frame slots in {:.2?} ({} gaps), {} frames in contact (|F| > 0.5 N)",
        report.n_frames,
        report.n_slots,
        started.elapsed(),
        report.gaps.len(),
        n_contact
    );
    let stats = stats.finish(DatasetStats::DEFAULT_CLIP_SIGMA)?;
    let stats_path = DatasetStats::path_for(&args.out);
    stats.save(&stats_path).with_context(|| format!("saving {}", stats_path.display()))?;
    println!("force mean {:?} std {:?}", stats.force.mean, stats.force.std);
    println!("wrote {}", stats_path.display());
    println!("open {} in Foxglove to see the cameras, tactile images and plots", path.display());
    Ok(())
}
