//! A small evaluation end to end: an untrained policy and the scripted expert on the same
//! conditions, results that parse back, tables with intervals, records and a force rollout.

use deploy::LoopConfig;
use eval::rollout::force_rollout;
use eval::run::{EvalConfig, Method, MethodSource, RecordMode, run_trials};
use mot_generator::config::MotConfig;
use policy::Stage2Variant;
use sim::env::EnvConfig;
use sim::tasks::TaskKind;

#[test]
fn results_tables_records_and_rollouts_of_a_small_run() {
    let device = backend::cpu();
    let dir = tempfile::tempdir().unwrap();
    let mut mot = MotConfig::tiny();
    mot.layers = 1;
    let ckpt = deploy::testing::write_untrained_policy(
        &dir.path().join("policy"),
        Stage2Variant::Tacwam,
        mot,
        "tiny",
        &checkpoint::doc_stats(),
        &device,
    )
    .unwrap();
    let out = dir.path().join("eval");
    std::fs::create_dir_all(&out).unwrap();
    let tasks = vec![TaskKind::Twirling];
    let cfg = EvalConfig {
        methods: vec![
            Method { name: "tacwam".into(), source: MethodSource::Checkpoint(ckpt.clone()) },
            Method { name: "expert".into(), source: MethodSource::Scripted(sim::expert::Policy::Expert) },
        ],
        tasks: tasks.clone(),
        trials: 2,
        seed: 5,
        conditions: Default::default(),
        out_dir: out.clone(),
        record: RecordMode::All,
        threads: 2,
        loop_config: LoopConfig { max_ticks: 120, ..LoopConfig::default() },
        runtime: Default::default(),
        env: EnvConfig::tiny(),
    };
    let rows = run_trials(&cfg, &device, &|_, _, _| {}).unwrap();
    assert_eq!(rows.len(), 4);
    // Same conditions for both methods, in (method, task, trial) order.
    assert_eq!((rows[0].seed, rows[1].seed), (rows[2].seed, rows[3].seed));
    assert_ne!(rows[0].seed, rows[1].seed);
    assert!(rows[2].success && rows[3].success, "the expert twirls: {:?}", &rows[2..]);
    assert!(rows[0].ticks <= 120 && rows[0].latency.calls >= 1);
    let record = out.join(rows[0].record.as_ref().unwrap());
    let frames = tactile_io::episode::EpisodeReader::open(&record)
        .unwrap()
        .frames(tactile_io::episode::SyncConfig::default())
        .unwrap()
        .count();
    assert_eq!(frames as u64, rows[0].ticks);

    eval::report::write_results(&out, &rows, &tasks, "test run").unwrap();
    let back: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(back.len(), 4);
    assert_eq!(back[2]["method"], "expert");
    assert_eq!(back[2]["success"], true);
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 5);
    let header: Vec<&str> = lines[0].split(',').collect();
    assert!(lines[1..].iter().all(|l| l.split(',').count() == header.len()));
    let tables = std::fs::read_to_string(out.join("tables.md")).unwrap();
    assert!(tables.contains("| TacWAM |"), "{tables}");
    assert!(tables.contains("| scripted expert (privileged) | 100.0% [34.2, 100.0] |"), "{tables}");

    let rollout =
        force_rollout(TaskKind::Twirling, rows[0].seed, EnvConfig::tiny(), &[("tacwam".into(), ckpt)], 32, &device)
            .unwrap();
    assert_eq!(rollout.curves.len(), 1);
    let c = &rollout.curves[0];
    assert_eq!(c.predicted_n.len(), rollout.measured_n.len());
    assert!(c.predicted_n[0].is_none() && c.predicted_n[1].is_some(), "predictions start after the first chunk");
    assert!(c.mae_n.is_finite());
    rollout.save_figure(&out).unwrap();
    assert!(out.join("force_rollout_twirling.png").is_file() && out.join("force_rollout_twirling.svg").is_file());
}
