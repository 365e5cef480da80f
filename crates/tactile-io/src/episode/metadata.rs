//! The `tacwam.episode` MCAP metadata record: episode facts as string key/value pairs.

use std::collections::BTreeMap;

use crate::payload::{EpisodeMeta, EpisodeOutcome};
use crate::schema::{EPISODE_METADATA, FORMAT_VERSION};

/// What the metadata record holds besides [`EpisodeMeta`].
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct StoredMeta {
    pub(crate) meta: EpisodeMeta,
    pub(crate) outcome: EpisodeOutcome,
    pub(crate) format_version: u32,
    pub(crate) start_ns: u64,
    pub(crate) n_frames: u64,
    pub(crate) clock: crate::episode::Clock,
}

pub(crate) fn to_record(
    meta: &EpisodeMeta,
    outcome: &EpisodeOutcome,
    start_ns: u64,
    n_frames: u64,
    clock: crate::episode::Clock,
) -> mcap::records::Metadata {
    let mut m = BTreeMap::new();
    m.insert("clock".into(), clock.name().into());
    m.insert("format_version".into(), FORMAT_VERSION.to_string());
    m.insert("task".into(), meta.task.clone());
    m.insert("prompt".into(), meta.prompt.clone());
    m.insert("seed".into(), meta.seed.to_string());
    m.insert("robot".into(), meta.robot.clone());
    m.insert("sensor_left".into(), meta.sensors[0].clone());
    m.insert("sensor_right".into(), meta.sensors[1].clone());
    // Rust's shortest round-trip formatting: parses back to the same f64.
    m.insert("fps".into(), format!("{:?}", meta.fps));
    m.insert("start_time_ns".into(), start_ns.to_string());
    m.insert("n_frames".into(), n_frames.to_string());
    m.insert(
        "success".into(),
        match outcome.success {
            Some(true) => "true",
            Some(false) => "false",
            None => "unknown",
        }
        .into(),
    );
    m.insert("failure_reason".into(), outcome.failure_reason.clone().unwrap_or_default());
    mcap::records::Metadata { name: EPISODE_METADATA.into(), metadata: m }
}

pub(crate) fn from_record(record: &mcap::records::Metadata) -> Result<StoredMeta, String> {
    let m = &record.metadata;
    let get = |k: &str| m.get(k).ok_or_else(|| format!("key `{k}` is missing"));
    let num = |k: &str| -> Result<u64, String> {
        get(k)?.parse::<u64>().map_err(|e| format!("key `{k}`: `{}` is not an unsigned integer ({e})", m[k]))
    };
    let format_version = num("format_version")? as u32;
    if format_version != FORMAT_VERSION {
        return Err(format!("format_version {format_version} is not supported (this reader knows {FORMAT_VERSION})"));
    }
    let fps: f64 = get("fps")?.parse().map_err(|e| format!("key `fps`: {e}"))?;
    let meta = EpisodeMeta {
        task: get("task")?.clone(),
        prompt: get("prompt")?.clone(),
        seed: num("seed")?,
        robot: get("robot")?.clone(),
        sensors: [get("sensor_left")?.clone(), get("sensor_right")?.clone()],
        fps,
    };
    meta.validate().map_err(|e| e.to_string())?;
    let success = match get("success")?.as_str() {
        "true" => Some(true),
        "false" => Some(false),
        "unknown" => None,
        other => return Err(format!("key `success`: `{other}` is not true, false or unknown")),
    };
    let reason = get("failure_reason")?;
    let outcome = EpisodeOutcome { success, failure_reason: (!reason.is_empty()).then(|| reason.clone()) };
    // Files written before the key existed are episode-relative.
    let clock = match m.get("clock").map(String::as_str) {
        None | Some("episode") => crate::episode::Clock::Episode,
        Some("unix") => crate::episode::Clock::Unix,
        Some(other) => return Err(format!("key `clock`: `{other}` is neither `episode` nor `unix`")),
    };
    Ok(StoredMeta { meta, outcome, format_version, start_ns: num("start_time_ns")?, n_frames: num("n_frames")?, clock })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_reports_bad_keys() {
        let meta = EpisodeMeta {
            task: "wipe".into(),
            prompt: "wipe the board".into(),
            seed: u64::MAX,
            robot: "sim-piper".into(),
            sensors: ["L1".into(), "R1".into()],
            fps: 30.0,
        };
        let outcome = EpisodeOutcome { success: Some(false), failure_reason: Some("lost contact".into()) };
        let rec = to_record(&meta, &outcome, 7, 300, crate::episode::Clock::Unix);
        let back = from_record(&rec).unwrap();
        assert_eq!((back.meta, back.outcome, back.start_ns, back.n_frames), (meta, outcome, 7, 300));
        assert_eq!(back.clock, crate::episode::Clock::Unix);

        let mut bad = rec.clone();
        bad.metadata.insert("seed".into(), "-1".into());
        assert!(from_record(&bad).unwrap_err().contains("`seed`"));
        let mut bad = rec;
        bad.metadata.remove("task");
        assert!(from_record(&bad).unwrap_err().contains("`task`"));
    }
}
