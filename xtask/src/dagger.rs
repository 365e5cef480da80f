//! `cargo xtask dagger`: one round of DAgger (Ross, Gordon and Bagnell, 2011) on the simulator.
//! A trained policy runs trials in the deployment's own closed loop; at a seeded frame of each
//! the privileged expert takes over from the state the policy reached, and the frames from there
//! on, with the expert's actions, become a new episode (`sim::takeover`). With `--demos` the
//! output folder is the aggregated dataset DAgger trains on: the earlier episodes linked beside
//! the new ones.

use std::path::{Path, PathBuf};

use anyhow::Context;
use deploy::control::{LoopConfig, NoSink, Pacing, run_loop};
use rand::{Rng, SeedableRng};
use sim::expert::Policy;
use sim::takeover::{TakeoverEnd, TakeoverRobot};
use sim::tasks::{FailureReason, TaskKind};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// The policy: a Stage 2 checkpoint or run folder.
    #[arg(long)]
    pub(crate) checkpoint: PathBuf,
    /// Tasks, comma-separated (chip, cherry, wiping; twirling has no take-over).
    #[arg(long, default_value = DEFAULT_TASKS)]
    pub(crate) tasks: String,
    /// Trials per task.
    #[arg(long, default_value_t = 100)]
    pub(crate) episodes: u32,
    /// Base of the trials' seeds (`eval::conditions::trial_seed`: never a demonstration's seed;
    /// choose a base no evaluation uses, the evaluations here use 0, 1 and 2).
    #[arg(long, default_value_t = 1000)]
    pub(crate) seed: u64,
    /// Output folder: the new episodes (`<task>_dagger_<seed>.mcap`; an expert that broke or
    /// dropped the object from the policy's state leaves `*.mcap.failed`, out of training's
    /// `*.mcap`; one that ran out of the trial's time is kept).
    #[arg(long, default_value = "runs/dagger")]
    pub(crate) out: PathBuf,
    /// An episode folder to aggregate with: its `*.mcap` and `stats.json` are hard-linked (or
    /// copied) into `--out`, so `--out` is DAgger's dataset D ∪ D_i for `train --data`.
    #[arg(long)]
    pub(crate) demos: Option<PathBuf>,
    /// The labeller: `expert` (privileged) or `observable`.
    #[arg(long, default_value = "expert")]
    pub(crate) expert: Policy,
    /// Actions per chunk before the next inference (as `eval-trials`).
    #[arg(long, default_value_t = 10)]
    pub(crate) n_action_steps: usize,
    /// Temporal ensembling's K, or `off` (as `eval-trials`).
    #[arg(long, default_value = "0.01", value_parser = crate::eval_trials::ensemble_k)]
    pub(crate) temporal_ensemble: crate::eval_trials::EnsembleK,
    /// Chunks sampled and averaged per inference (as `eval-trials`).
    #[arg(long, default_value_t = 4)]
    pub(crate) samples: u32,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub(crate) threads: usize,
}

/// The tasks with a take-over.
pub(crate) const DEFAULT_TASKS: &str = "chip,cherry,wiping";

/// The frames a take-over is drawn from, per task: the grasping tasks' approach, descent and
/// closing (where the policy's placement decides the grasp), the wiping's whole stroke.
fn takeover_window(task: TaskKind) -> Option<std::ops::RangeInclusive<u32>> {
    match task {
        TaskKind::Chip | TaskKind::Cherry => Some(10..=150),
        TaskKind::Wiping => Some(10..=330),
        TaskKind::Twirling => None,
    }
}

/// Whether the expert's frames from a take-over are kept: a success, or a trial whose clock ran
/// out (a late take-over leaves the expert too few frames to finish, which makes its frames no
/// less the expert's; those late states, at the grasp, are the ones a policy gets wrong). A
/// mistake of the expert's own (a break, a drop) is kept aside.
fn kept(outcome: &Result<(), FailureReason>) -> bool {
    matches!(outcome, Ok(()) | Err(FailureReason::Timeout))
}

/// One trial's result.
struct Row {
    task: TaskKind,
    end: Option<TakeoverEnd>,
    frames: usize,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let tasks = crate::eval_trials::parse_tasks(&args.tasks)?;
    if let Some(t) = tasks.iter().find(|t| takeover_window(**t).is_none()) {
        anyhow::bail!("--tasks: {} has no take-over (its wrist runs on the trial's clock)", t.name());
    }
    anyhow::ensure!(
        args.expert != Policy::OpenLoop,
        "--expert open-loop: the open-loop baseline fails too often to label; expected expert or observable"
    );
    anyhow::ensure!(args.n_action_steps > 0, "--n-action-steps 0: expected at least 1");
    anyhow::ensure!(args.samples > 0, "--samples 0: expected at least 1");
    let spec = crate::eval_trials::policy_spec(&args.checkpoint)?;
    // The simulator set up as the policy's demonstrations were recorded.
    let (px, framing) = crate::eval_trials::recorded_setup(&[(args.checkpoint.clone(), spec)])?.unzip();
    let env = crate::sim_check::env_config("--sensors", "tiny", px, framing)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    if let Some(demos) = &args.demos {
        link_episodes(demos, &args.out)?;
    }
    let device = backend::cpu();
    let options = deploy::RuntimeOptions { samples: args.samples as usize, ..Default::default() };
    let jobs: Vec<(TaskKind, u32)> = tasks.iter().flat_map(|&t| (0..args.episodes).map(move |i| (t, i))).collect();
    let bar = progress::bar(true, jobs.len() as u64, "take-overs");
    let trial = |runtime: deploy::PolicyRuntime, task: TaskKind, i: u32| -> anyhow::Result<(Row, _)> {
        let seed = eval::conditions::trial_seed(args.seed, task, i);
        let window = takeover_window(task).context("a task with a window")?;
        let at = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xDA66E5).random_range(window);
        let mut robot = TakeoverRobot::new(task, seed, env, at, args.expert);
        let config = LoopConfig {
            n_action_steps: args.n_action_steps,
            strategy: args.temporal_ensemble.strategy(),
            pacing: Pacing::Virtual,
            seed,
            ..LoopConfig::default()
        };
        let (_, runtime) = run_loop(&mut robot, runtime, task.prompt(), &config, &mut NoSink)
            .with_context(|| format!("{} trial {i} (seed {seed})", task.name()))?;
        let (end, frames) = robot.into_parts();
        if let Some(TakeoverEnd::Taken { outcome, .. }) = &end {
            let path = args.out.join(format!("{}_dagger_{seed:020}.mcap", task.name()));
            sim::demos::write_episode(&path, sim::demos::episode_meta(task, seed), &env, &frames, *outcome)
                .with_context(|| format!("writing {}", path.display()))?;
            if !kept(outcome) {
                let aside = path.with_extension("mcap.failed");
                std::fs::rename(&path, &aside).with_context(|| format!("moving {} aside", path.display()))?;
            }
        }
        bar.inc(1);
        Ok((Row { task, end, frames: frames.len() }, runtime))
    };
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let threads = if args.threads == 0 { cores } else { args.threads }.min(jobs.len().max(1));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut rows: Vec<(usize, anyhow::Result<Row>)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = Vec::new();
                    let pool = match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
                        Ok(p) => p,
                        Err(e) => return vec![(0, Err(anyhow::Error::from(e)))],
                    };
                    let mut runtime = match deploy::PolicyRuntime::load(&args.checkpoint, &device, options.clone()) {
                        Ok(r) => Some(r),
                        Err(e) => return vec![(0, Err(e.into()))],
                    };
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let (Some(&(task, i)), Some(rt)) = (jobs.get(k), runtime.take()) else { break };
                        match pool.install(|| trial(rt, task, i)) {
                            Ok((row, rt)) => {
                                runtime = Some(rt);
                                done.push((k, Ok(row)));
                            }
                            Err(e) => {
                                done.push((k, Err(e)));
                                // Stop handing out work; the first error is reported below.
                                next.store(jobs.len(), std::sync::atomic::Ordering::Relaxed);
                            }
                        }
                    }
                    done
                })
            })
            .collect();
        workers.into_iter().flat_map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect()
    });
    bar.finish_and_clear();
    rows.sort_by_key(|(k, _)| *k);
    let rows = rows.into_iter().map(|(_, r)| r).collect::<anyhow::Result<Vec<_>>>()?;
    print_summary(&tasks, &rows);
    println!(
        "kept: the expert's successes and timeouts from the policy's states, as episodes in {} ({:.1?})",
        args.out.display(),
        started.elapsed()
    );
    Ok(())
}

/// The take-overs per task (taken, kept, refused, ended first, kept frames) and the expert's
/// failures from the policy's states.
fn print_summary(tasks: &[TaskKind], rows: &[Row]) {
    println!(
        "{:9} {:>6} {:>6} {:>8} {:>7} {:>7} {:>8}",
        "task", "trials", "taken", "kept", "refused", "ended", "frames"
    );
    for &task in tasks {
        let of: Vec<&Row> = rows.iter().filter(|r| r.task == task).collect();
        let taken = of.iter().filter(|r| matches!(r.end, Some(TakeoverEnd::Taken { .. }))).count();
        let kept: Vec<&&Row> =
            of.iter().filter(|r| matches!(&r.end, Some(TakeoverEnd::Taken { outcome, .. }) if kept(outcome))).collect();
        let refused = of.iter().filter(|r| matches!(r.end, Some(TakeoverEnd::Refused(_)))).count();
        let ended = of.iter().filter(|r| matches!(r.end, Some(TakeoverEnd::EndedFirst(_)))).count();
        let frames: usize = kept.iter().map(|r| r.frames).sum();
        println!(
            "{:9} {:>6} {:>6} {:>8} {:>7} {:>7} {:>8}",
            task.name(),
            of.len(),
            taken,
            kept.len(),
            refused,
            ended,
            frames
        );
    }
    let mut reasons = std::collections::BTreeMap::<String, usize>::new();
    for r in rows {
        if let Some(TakeoverEnd::Taken { outcome: Err(why), .. }) = &r.end {
            let fate = if kept(&Err(*why)) { "kept" } else { "aside" };
            *reasons.entry(format!("{} {} ({fate})", r.task.name(), why.name())).or_default() += 1;
        }
    }
    if !reasons.is_empty() {
        let list: Vec<String> = reasons.iter().map(|(k, n)| format!("{k} {n}")).collect();
        println!("the expert's failures from the policy's state (aside: *.mcap.failed): {}", list.join(", "));
    }
}

/// Hard-links (or, across file systems, copies) every `*.mcap` and the `stats.json` of `from`
/// into `to`; a name already there is left as it is.
fn link_episodes(from: &Path, to: &Path) -> anyhow::Result<()> {
    let entries = std::fs::read_dir(from).with_context(|| format!("--demos {}: listing", from.display()))?;
    let mut n = 0;
    for e in entries {
        let path = e.with_context(|| format!("--demos {}: listing", from.display()))?.path();
        let Some(name) = path.file_name().map(|n| n.to_string_lossy().into_owned()) else { continue };
        if !(name.ends_with(".mcap") || name == "stats.json") {
            continue;
        }
        let dest = to.join(&name);
        if dest.exists() {
            continue;
        }
        if std::fs::hard_link(&path, &dest).is_err() {
            std::fs::copy(&path, &dest).with_context(|| format!("copying {} to {}", path.display(), dest.display()))?;
        }
        n += 1;
    }
    anyhow::ensure!(n > 0 || to.join("stats.json").exists(), "--demos {}: no episodes", from.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An untrained policy's chip trials become take-over episodes in the output folder, beside
    /// the linked demonstrations; each starts where the expert took over (not at frame 0) and
    /// carries the expert's actions; a task without a take-over is refused by name.
    #[test]
    fn takeovers_are_written_beside_the_linked_demonstrations() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let mut mot = mot_generator::config::MotConfig::tiny();
        mot.layers = 1;
        let checkpoint = deploy::testing::write_untrained_policy(
            &tmp.path().join("policy"),
            policy::Stage2Variant::Tacwam,
            mot,
            "tiny",
            &checkpoint::doc_stats(),
            &backend::cpu(),
        )
        .expect("policy");
        let demos = tmp.path().join("demos");
        std::fs::create_dir_all(&demos).expect("folder");
        std::fs::write(demos.join("chip_00000.mcap"), b"stand-in").expect("file");
        std::fs::write(demos.join("stats.json"), b"{}").expect("file");
        let out = tmp.path().join("out");
        let mut args = Args {
            checkpoint,
            tasks: "chip".into(),
            episodes: 2,
            seed: 7,
            out: out.clone(),
            demos: Some(demos),
            expert: Policy::Expert,
            n_action_steps: 10,
            temporal_ensemble: crate::eval_trials::EnsembleK(Some(0.01)),
            samples: 1,
            threads: 2,
        };
        run(&args).expect("dagger");
        let names: Vec<String> = std::fs::read_dir(&out)
            .expect("out")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into())
            .collect();
        assert!(
            names.contains(&"chip_00000.mcap".to_string()) && names.contains(&"stats.json".to_string()),
            "{names:?}"
        );
        let episodes: Vec<&String> = names.iter().filter(|n| n.starts_with("chip_dagger_")).collect();
        assert_eq!(episodes.len(), 2, "both trials taken over: {names:?}");
        for name in episodes {
            let reader = tactile_io::episode::EpisodeReader::open(out.join(name)).expect("episode");
            assert_eq!(reader.index().meta.task, "chip");
            let first = reader.frames(Default::default()).expect("frames").next().expect("a frame").expect("readable");
            assert!(first.time.secs() >= 10.0 / 30.0 - 1e-6, "{name}: starts at the take-over, t = {:?}", first.time);
        }
        args.tasks = "twirling".into();
        let e = run(&args).expect_err("no take-over").to_string();
        assert!(e.contains("twirling"), "{e}");
        args.tasks = "chip".into();
        args.expert = Policy::OpenLoop;
        let e = run(&args).expect_err("no labeller").to_string();
        assert!(e.contains("--expert open-loop"), "{e}");
    }
}
