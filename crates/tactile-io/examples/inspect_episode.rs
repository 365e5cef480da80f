//! Prints what an episode holds, then validates every frame of it.
//!
//! `cargo run -p tactile-io --example inspect_episode -- runs/demo/demo_seed0.mcap`

use tactile_io::episode::{EpisodeIndex, EpisodeReader, SyncConfig};

fn main() {
    let Some(path) = std::env::args().nth(1) else {
        eprintln!("usage: inspect_episode <episode.mcap>");
        std::process::exit(2);
    };
    if let Err(e) = run(&path) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn run(path: &str) -> Result<(), tactile_io::episode::EpisodeError> {
    // The index comes from the summary and metadata alone: cheap even for long episodes.
    let index = EpisodeIndex::read(path)?;
    println!("{}: task `{}`, {} frames over {:.2} s", path, index.meta.task, index.n_frames, index.duration_s());
    println!("prompt: {}", index.meta.prompt);
    println!("outcome: {:?}", index.outcome);
    for s in &index.streams {
        println!("  {:24} {:22} {} messages", s.topic, s.schema, s.message_count);
    }
    // The full read checks checksums and every value, and synchronizes to 30 Hz.
    let reader = EpisodeReader::open(path)?;
    let mut frames = reader.frames(SyncConfig::default())?;
    for frame in frames.by_ref() {
        frame?;
    }
    let report = frames.report();
    println!("valid: {} of {} frame slots, {} gaps", report.n_frames, report.n_slots, report.gaps.len());
    for gap in report.gaps.iter().take(10) {
        let missing: Vec<_> = gap.missing.iter().map(|s| s.topic()).collect();
        println!("  gap at frame {}: no {}", gap.slot, missing.join(", "));
    }
    Ok(())
}
