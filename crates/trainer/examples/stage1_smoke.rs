//! Stage 1 in a few seconds: record four short procedural episodes, train the SAF encoder and
//! decoder with the `smoke` preset, evaluate the checkpoint.
//!
//! `cargo run --release -p trainer --example stage1_smoke`

use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeWriter, WriterConfig};
use tactile_io::payload::EpisodeOutcome;
use trainer::stage1::{RunOptions, Stage1Config, evaluate, train};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let tmp = tempfile::tempdir()?;
    let data = tmp.path().join("episodes");
    std::fs::create_dir_all(&data)?;
    for (i, task) in ["press", "press", "slide", "slide"].iter().enumerate() {
        let demo = DemoConfig { n_frames: 30, seed: i as u64, ..DemoConfig::tiny() };
        let mut meta = demo.meta();
        meta.task = task.to_string();
        let mut w = EpisodeWriter::create(data.join(format!("{task}_{i}.mcap")), meta, &WriterConfig::default())?;
        for frame in demo.frames() {
            w.write_frame(&frame)?;
        }
        w.finish(&EpisodeOutcome { success: Some(true), failure_reason: None })?;
    }

    let mut cfg = Stage1Config::smoke();
    cfg.data.dir = data.display().to_string();
    cfg.data.held_out_fraction = 0.5;
    cfg.train.max_steps = 20;
    cfg.train.epochs = 10;
    cfg.output.dir = tmp.path().join("run").display().to_string();
    let report = train(&cfg, &RunOptions::quiet_cpu())?;
    println!(
        "{} steps, held-out loss {:.4} -> {:.4}, checkpoint {}",
        report.steps,
        report.initial.total,
        report.last.total,
        report.checkpoint.display()
    );
    let eval = evaluate(&report.checkpoint, None, &backend::cpu())?;
    for h in &eval.heads {
        println!("{:14} MAE {:.3e} {}", h.head, h.mae, h.unit);
    }
    Ok(())
}
