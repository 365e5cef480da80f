//! The LeRobot fixture end to end through the commands a user types: `import-lerobot` into a
//! fresh folder, then `train --data runs/demos-lerobot --preset smoke` (both stages), then
//! `export-lerobot` of the imported episodes. Needs ffmpeg (CI installs it; without it and
//! without `TACWAM_REQUIRE_FFMPEG` the test says it skipped).

use std::path::Path;
use std::process::Command;

fn run(dir: &Path, args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_xtask")).args(args).current_dir(dir).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "xtask {args:?}: {text}");
    text
}

#[test]
fn the_lerobot_fixture_imports_trains_and_exports() {
    if !lerobot::video::available() {
        assert!(
            std::env::var_os("TACWAM_REQUIRE_FFMPEG").is_none(),
            "TACWAM_REQUIRE_FFMPEG is set but ffmpeg is missing"
        );
        eprintln!("SKIPPED: no ffmpeg / ffprobe here (apt-get install ffmpeg)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/lerobot-v3/dataset");
    let text = run(tmp.path(), &["import-lerobot", "--root", fixture.to_str().unwrap()]);
    assert!(text.contains("imported 2 episodes, 65 frames"), "{text}");
    assert!(text.contains("synthesized: right force: zeros"), "{text}");
    let text = run(
        tmp.path(),
        &["train", "--data", "runs/demos-lerobot", "--preset", "smoke", "stage1.train.threads=1", "train.threads=1"],
    );
    assert!(text.contains("stage 1: 4 steps"), "{text}");
    assert!(text.contains("stage 2 (tacwam): 4 steps"), "{text}");
    for run in ["runs/stage1", "runs/stage2/tacwam"] {
        let ck = checkpoint::resolve(&tmp.path().join(run)).unwrap().unwrap_or_else(|| panic!("{run}: {text}"));
        checkpoint::Checkpoint::open(&ck).unwrap();
    }
    let text = run(tmp.path(), &["export-lerobot", "--data", "runs/demos-lerobot", "--out", "exported"]);
    assert!(text.contains("exported 2 episodes, 65 frames"), "{text}");
    assert!(tmp.path().join("exported/meta/info.json").is_file());
}
