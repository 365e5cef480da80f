//! `cargo xtask gen-demos`: expert demonstrations from the simulator, one MCAP episode each,
//! plus the dataset statistics file. Same seed, same files.

use std::path::PathBuf;

use anyhow::Context;
use sim::expert::Policy;
use sim::tasks::TaskKind;
use sim::trial::Tally;
use tactile_io::episode::SyncConfig;
use tactile_io::stats::DatasetStats;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Task name, or `all`.
    #[arg(long, default_value = "all")]
    pub(crate) task: String,
    /// Episodes per task.
    #[arg(long, default_value_t = 4)]
    pub(crate) episodes: u32,
    /// Output folder (episodes and stats.json).
    #[arg(long, default_value = "runs/demos")]
    pub(crate) out: PathBuf,
    /// Seed of the first episode of each task (episode i uses seed + i).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Sensor geometry: tiny (64 px cameras, 112 x 64 tactile) or paper (224 px, 224 x 128).
    #[arg(long, default_value = "tiny")]
    pub(crate) preset: String,
    /// Camera size in pixels, overriding the preset's (a multiple of 16, the appearance
    /// encoder's factor).
    #[arg(long)]
    pub(crate) camera_px: Option<u32>,
    /// Overhead camera placement: wide (the whole scene) or workspace (the objects' region);
    /// default: the sensor preset's.
    #[arg(long)]
    pub(crate) framing: Option<sim::rig::Framing>,
    /// DART-style perturbation of the executed actions (the recorded actions are the
    /// expert's): 0 = none, 1 = 0.01 rad on J1..J6 and 0.1 mm on the gripper (per-task share),
    /// correlated over 20 frames; see `sim::trial::ActionNoise`.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) noise: f64,
    /// Approach detour on J1..J3 of the grasping tasks, std in rad (0 = none; 0.06 is about
    /// 15 mm at the gripper per joint): the arm heads off the plan in mid-approach and is
    /// steered back before the grasp, while the recording keeps the plan; see
    /// `sim::trial::ActionNoise::with_detour`.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) detour: f64,
    /// The demonstrator: `expert` (privileged: it switches its closing on the hidden chip
    /// thickness and aims at the hidden twirling band's centre) or `observable` (the same
    /// motions with every switch on what the sensors show: see `sim::expert::Policy::Observable`),
    /// for every task, or per task as `task=demonstrator` pairs, comma-separated (the tasks not
    /// named get the expert): `chip=observable,cherry=observable`.
    #[arg(long, default_value = "expert")]
    pub(crate) demonstrator: Demonstrators,
    /// Episodes recorded at once (0 = one per core). The files do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub(crate) threads: usize,
}

/// The demonstrator of each task (`--demonstrator`), in `TaskKind::ALL` order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Demonstrators([Policy; TaskKind::ALL.len()]);

impl Demonstrators {
    /// `policy` for every task.
    pub(crate) fn all(policy: Policy) -> Self {
        Self([policy; TaskKind::ALL.len()])
    }

    /// The demonstrator of `task`.
    pub(crate) fn of(&self, task: TaskKind) -> Policy {
        self.0[Self::index(task)]
    }

    fn index(task: TaskKind) -> usize {
        TaskKind::ALL.iter().position(|&t| t == task).unwrap_or_else(|| unreachable!("every task is in ALL"))
    }
}

impl std::str::FromStr for Demonstrators {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let demonstrator = |name: &str| -> Result<Policy, String> {
            match name.trim().parse::<Policy>().map_err(|e| e.to_string())? {
                Policy::OpenLoop => Err(format!(
                    "`{name}`: the open-loop baseline fails too often to demonstrate; expected expert or observable"
                )),
                p => Ok(p),
            }
        };
        if !s.contains('=') {
            return Ok(Self::all(demonstrator(s)?));
        }
        let mut out = Self::all(Policy::Expert);
        for pair in s.split(',') {
            let (task, policy) = pair
                .split_once('=')
                .ok_or_else(|| format!("`{pair}`: expected task=demonstrator (chip=observable)"))?;
            let task: TaskKind = task.trim().parse().map_err(|e| format!("`{pair}`: {e}"))?;
            out.0[Self::index(task)] = demonstrator(policy).map_err(|e| format!("`{pair}`: {e}"))?;
        }
        Ok(out)
    }
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let config = crate::sim_check::env_config("--preset", &args.preset, args.camera_px, args.framing)?;
    anyhow::ensure!(
        args.noise.is_finite() && args.noise >= 0.0,
        "--noise {}: expected a non-negative scale (0 = none, 1 = the reference perturbation)",
        args.noise
    );
    anyhow::ensure!(
        args.detour.is_finite() && args.detour >= 0.0,
        "--detour {}: expected a non-negative std in rad (0 = none)",
        args.detour
    );

    let tasks = crate::sim_check::tasks(&args.task)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let total = tasks.len() as u64 * u64::from(args.episodes);
    let bar = progress::bar(true, total, "episodes");
    let started = std::time::Instant::now();
    // Episodes are independent (each is fixed by its task and seed), so they are recorded on all
    // cores; results are gathered in (task, seed) order, so the files and stats do not depend on
    // the thread count.
    let jobs: Vec<(usize, u32)> = (0..tasks.len()).flat_map(|t| (0..args.episodes).map(move |i| (t, i))).collect();
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let threads = if args.threads == 0 { cores } else { args.threads }.min(jobs.len().max(1));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let record = |(t, i): (usize, u32)| -> anyhow::Result<(std::path::PathBuf, sim::trial::TrialResult)> {
        let task = tasks[t];
        let seed = args.seed + u64::from(i);
        let path = args.out.join(format!("{}_{seed:05}.mcap", task.name()));
        let noise = sim::trial::ActionNoise::scaled(args.noise).with_detour(args.detour);
        let r = sim::demos::record_demo_perturbed(task, args.demonstrator.of(task), seed, config, noise, &path)
            .with_context(|| format!("recording {} seed {seed}", task.name()))?;
        if r.outcome.is_err() {
            // A failed trial is not a demonstration: keep it aside, out of training's *.mcap.
            let aside = path.with_extension("mcap.failed");
            std::fs::rename(&path, &aside).with_context(|| format!("moving {} aside", path.display()))?;
        }
        bar.inc(1);
        Ok((path, r))
    };
    let mut results: Vec<(usize, anyhow::Result<_>)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&job) = jobs.get(k) else { break };
                        let r = record(job);
                        let failed = r.is_err();
                        done.push((k, r));
                        if failed {
                            // Stop handing out work; the first error is reported below.
                            next.store(jobs.len(), std::sync::atomic::Ordering::Relaxed);
                        }
                    }
                    done
                })
            })
            .collect();
        workers.into_iter().flat_map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect()
    });
    results.sort_by_key(|(k, _)| *k);
    let mut tallies = vec![Tally::default(); tasks.len()];
    let mut paths = Vec::new();
    for (k, r) in results {
        let (path, r) = r?;
        tallies[jobs[k].0].add(&r);
        if r.outcome.is_ok() {
            paths.push(path);
        }
    }
    bar.finish_and_clear();
    for (task, tally) in tasks.iter().zip(&tallies) {
        let failed = tally.trials - tally.successes;
        println!(
            "{:9} {}/{} expert successes{}",
            task.name(),
            tally.successes,
            tally.trials,
            if failed > 0 { format!(" ({failed} failed trials kept aside as *.mcap.failed)") } else { String::new() }
        );
    }
    let stats = DatasetStats::compute(&paths, SyncConfig::default(), DatasetStats::DEFAULT_CLIP_SIGMA)?;
    let stats_path = DatasetStats::path_for(&args.out);
    stats.save(&stats_path)?;
    println!(
        "wrote {} episodes ({} frames) and {} in {:.1?}",
        paths.len(),
        stats.n_frames,
        stats_path.display(),
        started.elapsed()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(out: PathBuf, threads: usize) -> Args {
        Args {
            task: "chip".into(),
            episodes: 3,
            out,
            seed: 7,
            preset: "tiny".into(),
            camera_px: None,
            framing: Some(sim::rig::Framing::Workspace),
            noise: 1.0,
            detour: 0.0,
            demonstrator: Demonstrators::all(Policy::Expert),
            threads,
        }
    }

    /// Recording on several threads writes byte for byte the files and statistics that one
    /// thread writes.
    #[test]
    fn demonstrators_are_one_for_all_or_named_per_task() {
        let all: Demonstrators = "observable".parse().unwrap();
        assert!(TaskKind::ALL.iter().all(|&t| all.of(t) == Policy::Observable));
        let some: Demonstrators = "chip=observable, cherry=observable".parse().unwrap();
        assert_eq!(some.of(TaskKind::Chip), Policy::Observable);
        assert_eq!(some.of(TaskKind::Cherry), Policy::Observable);
        assert_eq!(some.of(TaskKind::Wiping), Policy::Expert);
        assert_eq!(some.of(TaskKind::Twirling), Policy::Expert);
        for bad in ["open-loop", "chip=open-loop", "chip", "plate=observable", "chip=oracle", "chip=observable,"] {
            let e = bad.parse::<Demonstrators>().unwrap_err();
            assert!(!e.is_empty(), "{bad}");
        }
        assert!("chip=open-loop".parse::<Demonstrators>().unwrap_err().contains("chip=open-loop"));
    }

    #[test]
    fn episodes_do_not_depend_on_the_thread_count() {
        let root = std::env::temp_dir().join(format!("tacwam-gen-demos-{}", std::process::id()));
        let (one, two) = (root.join("one"), root.join("two"));
        run(&args(one.clone(), 1)).unwrap();
        run(&args(two.clone(), 2)).unwrap();
        let mut names: Vec<_> = std::fs::read_dir(&one).unwrap().map(|e| e.unwrap().file_name()).collect();
        names.sort();
        assert_eq!(names.len(), 4, "3 episodes (or failures kept aside) and stats.json: {names:?}");
        for name in &names {
            let (a, b) = (std::fs::read(one.join(name)).unwrap(), std::fs::read(two.join(name)).unwrap());
            assert!(a == b, "{name:?} differs between 1 and 2 threads");
        }
        std::fs::remove_dir_all(&root).unwrap();
    }
}
