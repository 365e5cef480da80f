//! Learning sanity: the whole pipeline fits one short demonstration. One expert twirling
//! episode is recorded, Stage 1 and Stage 2 train on it alone, and the policy must reproduce the
//! episode's actions open loop (the replay check) and succeed closed loop at the episode's own
//! seed. A pipeline that cannot do this (a train/deploy mismatch, targets that do not decode,
//! an input the network cannot see) cannot learn from more data either.
//!
//! Bounds, from the task: the arm holds still and the gripper keeps the pen's grip force in a
//! band about 0.3 mm of squeeze wide, so J1..J5 within 0.5 degree and the gripper within
//! 0.3 mm; the wrist J6 sweeps +-34 degrees, where the bound is a fifth of what predicting the
//! episode's mean wrist angle scores.

use std::path::Path;

use deploy::{LoopConfig, PolicyRuntime, RuntimeOptions};
use eval::conditions::ConditionSet;
use eval::run::{EvalConfig, Method, MethodSource, RecordMode, run_trials};
use sim::env::EnvConfig;
use sim::expert::Policy;
use sim::tasks::TaskKind;
use tactile_io::episode::SyncConfig;
use tactile_io::stats::DatasetStats;
use trainer::stage1::{RunOptions, Stage1Config};
use trainer::stage2::Stage2Config;

#[test]
fn one_twirling_demonstration_is_reproduced_open_loop_and_succeeds_closed_loop() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("demos");
    std::fs::create_dir_all(&data).unwrap();
    let env = EnvConfig::tiny();
    let episode = data.join("twirling_0000.mcap");
    let expert = sim::demos::record_demo(TaskKind::Twirling, Policy::Expert, 0, env, &episode).unwrap();
    assert!(expert.outcome.is_ok(), "the expert twirls at seed 0");
    let stats = DatasetStats::compute(std::slice::from_ref(&episode), SyncConfig::default(), 5.0).unwrap();
    stats.save(DatasetStats::path_for(&data)).unwrap();

    let mut s1 = Stage1Config::smoke();
    s1.data.dir = data.display().to_string();
    s1.data.held_out_fraction = 0.0;
    s1.output.dir = tmp.path().join("stage1").display().to_string();
    trainer::stage1::train(&s1, &RunOptions::quiet_cpu()).unwrap();

    let mut c = Stage2Config::cpu();
    c.data.dir = s1.data.dir.clone();
    c.data.stage1 = s1.output.dir.clone();
    c.data.cache_dir = tmp.path().join("cache").display().to_string();
    c.data.held_out_fraction = 0.0;
    c.data.chunk_stride = 1;
    c.data.eval_samples = 4;
    c.model.proprio_lags = vec![3];
    c.train.epochs = 1000;
    c.train.max_steps = OVERFIT_STEPS;
    c.train.eval_every = OVERFIT_STEPS;
    c.train.checkpoint_every = OVERFIT_STEPS;
    c.output_dir = tmp.path().join("runs/{variant}").display().to_string();
    let report = trainer::stage2::train(&c, &RunOptions::quiet_cpu()).unwrap();

    let device = backend::cpu();
    let mut rt = PolicyRuntime::load(&report.checkpoint, &device, RuntimeOptions::default()).unwrap();
    let mean = eval::replay::mean_action(rt.stats()).unwrap();
    let r = eval::replay::replay_episode(&mut rt, mean, &episode, "train", 8).unwrap();
    let (p, mean) = (r.policy.max, r.mean.max);
    for (j, e) in p.iter().take(5).enumerate() {
        assert!(*e < 0.5, "J{} {e:.2} deg (replay {r:?})", j + 1);
    }
    assert!(p[5] < mean[5] / 5.0, "J6 {:.2} deg against the mean action's {:.2}", p[5], mean[5]);
    assert!(p[6] < 0.3, "gripper {:.3} mm", p[6]);

    let out = tmp.path().join("eval");
    std::fs::create_dir_all(&out).unwrap();
    let cfg = EvalConfig {
        methods: vec![Method { name: "tacwam".into(), source: MethodSource::Checkpoint(report.checkpoint.clone()) }],
        tasks: vec![TaskKind::Twirling],
        trials: 1,
        seed: 0,
        conditions: ConditionSet::Demonstrations,
        out_dir: out,
        record: RecordMode::None,
        threads: 1,
        loop_config: LoopConfig { n_action_steps: 8, ..LoopConfig::default() },
        runtime: Default::default(),
        env,
    };
    let rows = run_trials(&cfg, &device, &|_, _, _| {}).unwrap();
    assert_eq!(rows[0].seed, 0, "the demonstration's own seed");
    assert!(rows[0].success, "closed loop at the demonstration's seed: {:?}", rows[0]);
    assert!(Path::new(&report.checkpoint).exists());
}

/// Optimizer steps of the overfitting run.
/// (`docs/policies.md`, "Fitting one demonstration": 400 steps leave the wrist no better than
/// the mean action, 1500 bring it within 4 degrees.)
const OVERFIT_STEPS: u64 = 1500;
