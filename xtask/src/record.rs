//! `cargo xtask record`: record demonstrations to MCAP, from the real rig (two V4L2 cameras, two
//! Xense sensors through their sidecars, a Piper leader/follower pair on SocketCAN) or from the
//! simulator with its expert as the operator (`--sim`). A terminal UI shows the live stream
//! rates and dropped samples; keys start, stop, mark and discard episodes. The logic lives in
//! `tactile_io::recorder` (and `sim::teleop`).

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use tactile_io::payload::{EpisodeMeta, EpisodeOutcome};
use tactile_io::recorder::{RecordingRig, Session};
use tactile_io::tasks::TaskKind;

use crate::hardware::OperatorKey;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Task name (chip, cherry, wiping, twirling; any name on hardware).
    #[arg(long)]
    task: String,
    /// Episodes to keep.
    #[arg(long, default_value_t = 10)]
    episodes: u32,
    /// Output folder.
    #[arg(long, default_value = "runs/recorded")]
    out: PathBuf,
    /// Record from the simulator (the expert operates).
    #[arg(long)]
    sim: bool,
    /// No terminal UI: start each episode at once and keep it when it ends (simulator only).
    #[arg(long)]
    auto: bool,
    /// First simulator seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Prompt stored with the episodes (default: the task's).
    #[arg(long)]
    prompt: Option<String>,
    /// The real rig's devices.
    #[command(flatten)]
    hardware: crate::hardware::HardwareArgs,
}

fn hardware_rig(args: &Args) -> anyhow::Result<Box<dyn RecordingRig>> {
    let hw = &args.hardware;
    let hub = hw.sensor_hub()?;
    let listener = tactile_io::piper::BusListener::spawn(hw.bus()?);
    let meta = EpisodeMeta {
        task: args.task.clone(),
        prompt: args.prompt.clone().unwrap_or_else(|| {
            args.task.parse::<TaskKind>().map_or_else(|_| args.task.clone(), |t| t.prompt().to_string())
        }),
        seed: 0,
        robot: "agilex-piper".into(),
        sensors: hw.sensor_names()?,
        fps: 30.0,
    };
    Ok(Box::new(tactile_io::recorder::HardwareRig::with_hub(hub, listener, meta)))
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut rig: Box<dyn RecordingRig> = if args.sim {
        let task: TaskKind = args.task.parse().map_err(|e| anyhow::anyhow!("--task: {e}"))?;
        Box::new(sim::teleop::ExpertRig::new(task, args.seed, sim::env::EnvConfig::tiny()))
    } else {
        anyhow::ensure!(!args.auto, "--auto needs --sim: on hardware the operator starts and judges each episode");
        hardware_rig(args)?
    };
    let mut session = Session::new(&args.out);
    let mut index = 0u32;
    let started = Instant::now();
    if args.auto {
        tactile_io::recorder::record_ticks(rig.as_mut(), &mut session, |s, rig| {
            if !s.recording() {
                if let Some(p) = s.saved.last() {
                    println!("saved {} ({} kept)", p.display(), s.saved.len());
                }
                if s.saved.len() as u32 >= args.episodes {
                    return Ok(false);
                }
                let meta = rig.begin(index)?;
                index += 1;
                s.start(meta)?;
            }
            Ok(true)
        })?;
        println!(
            "{} episodes in {:.1} s into {}",
            session.saved.len(),
            started.elapsed().as_secs_f64(),
            args.out.display()
        );
        return Ok(());
    }
    println!("recording {} from {} into {}", args.task, rig.name(), args.out.display());
    println!(
        "keys: space start / stop (unjudged), s stop as success, f stop as failure, d discard, z re-zero the tactile sensors (pads free, between episodes), q quit\r"
    );
    let _raw = crate::hardware::RawMode::on()?;
    let period = Duration::from_secs_f64(1.0 / 30.0);
    let mut next = Instant::now();
    let mut out = std::io::stdout();
    loop {
        let stop = |s: &mut Session, success: Option<bool>| -> anyhow::Result<()> {
            let outcome = EpisodeOutcome { success, failure_reason: None };
            if let Some(p) = s.stop(&outcome)? {
                write!(out.lock(), "\r\x1b[2Ksaved {}\r\n", p.display())?;
            }
            Ok(())
        };
        match OperatorKey::next(Duration::ZERO)? {
            Some(OperatorKey::Toggle) if !session.recording() => {
                let meta = rig.begin(index)?;
                index += 1;
                session.start(meta)?;
            }
            Some(OperatorKey::Toggle) => stop(&mut session, None)?,
            Some(OperatorKey::Success) => stop(&mut session, Some(true))?,
            Some(OperatorKey::Failure) => stop(&mut session, Some(false))?,
            Some(OperatorKey::Discard) => session.discard()?,
            // A zero step inside an episode would be recorded as a force change.
            Some(OperatorKey::Rezero) if session.recording() => {
                write!(out.lock(), "\r\x1b[2Kre-zero: stop the episode first (the pads must be free)\r\n")?
            }
            Some(OperatorKey::Rezero) => {
                let what =
                    if rig.rezero() { "re-zero requested: keep the pads free" } else { "nothing to re-zero here" };
                write!(out.lock(), "\r\x1b[2K{what}\r\n")?
            }
            Some(OperatorKey::Quit | OperatorKey::Interrupt) => {
                session.discard()?;
                break;
            }
            None => {}
        }
        // Hardware streams run while idle (live rates); the simulated world waits for a start.
        if session.recording() || !args.sim {
            let sample = rig.next()?;
            session.push(&sample)?;
        }
        if let Some(outcome) = rig.finished()
            && session.recording()
        {
            let kept = session.stop(&outcome)?;
            if let Some(p) = kept {
                write!(out, "\r\x1b[2Ksaved {} (success: {:?})\r\n", p.display(), outcome.success)?;
            }
        }
        if session.saved.len() as u32 >= args.episodes {
            break;
        }
        let state = if session.recording() { "REC " } else { "idle" };
        write!(
            out,
            "\r\x1b[2K[{state}] episode {}/{} | kept {} discarded {} | {}",
            index,
            args.episodes,
            session.saved.len(),
            session.discarded,
            session.status_line(30.0)
        )?;
        out.flush()?;
        next += period;
        if let Some(w) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(w);
        }
    }
    drop(_raw);
    println!("\n{} episodes kept, {} discarded, in {}", session.saved.len(), session.discarded, args.out.display());
    Ok(())
}
