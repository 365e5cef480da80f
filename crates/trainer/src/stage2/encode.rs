//! Builds an episode's latent-cache shard with the frozen Stage 1 modules: per frame, the video
//! latent of the two camera views side by side (the video appearance encoder: 48 channels at 16x
//! with the default 4 x 4 pool),
//! `z_tac` from `E_SAF`, the normalized Stage 1 targets (for the decoded consistency term), the
//! normalized joints and actions, and the contact flag.

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use policy::features::camera_pair;
use saf::appearance::AppearanceEncoder;
use saf::network::SafEncoder;
use tactile_io::episode::{EpisodeReader, SyncConfig};
use tactile_io::payload::{ContactThreshold, N_JOINTS};
use tactile_io::stats::{DatasetStats, Quantity};

use super::cache::Shard;
use crate::stage1::data::{LoadOptions, TactileDataset};
use crate::{TrainError, host_values};

/// Frames encoded per forward call.
const CHUNK: usize = 64;

/// Encodes one episode into a shard: tensors `video` `[n, C, H/16, 2W/16]` (`C` the video
/// encoder's channels), `appearance` the tactile appearance branch's encoder, `z_tac` `[n, 128]`,
/// `force`/`flow` `[n, 2, 3, 35, 20]`, `wrench` `[n, 12]`, `joints`/`actions` `[n, 7]`
/// (normalized), `contact` `[n]` (0/1); metadata `task`, `prompt`, `frames`.
pub fn encode_episode(
    path: &Path,
    stats: &DatasetStats,
    encoder: &SafEncoder,
    appearance: &dyn AppearanceEncoder,
    video_encoder: &dyn AppearanceEncoder,
    contact: ContactThreshold,
    device: &Device,
) -> Result<Shard, TrainError> {
    let reader = EpisodeReader::open(path)?;
    let meta = reader.index().meta.clone();
    let (mut video, mut joints, mut actions) = (Vec::new(), Vec::new(), Vec::new());
    let mut image_size = None;
    let mut n = 0usize;
    let mut latent_dims = [0usize; 3];
    let mut pending: Vec<f32> = Vec::new();
    let mut flush = |pending: &mut Vec<f32>, size: [usize; 2], video: &mut Vec<f32>| -> Result<(), TrainError> {
        let k = pending.len() / (3 * size[0] * size[1]);
        if k == 0 {
            return Ok(());
        }
        let x = Tensor::<4>::from_data(TensorData::new(std::mem::take(pending), [k, 3, size[0], size[1]]), device);
        let z = video_encoder.encode(x);
        let [_, c, h, w] = z.dims();
        latent_dims = [c, h, w];
        video.extend(host_values(z, "the video latents")?);
        Ok(())
    };
    for frame in reader.frames(SyncConfig::default())? {
        let frame = frame?;
        let size = camera_pair(&frame.cameras.overhead, &frame.cameras.wrist, &mut pending)
            .map_err(crate::caused(format!("{} frame {}", path.display(), frame.index)))?;
        match image_size {
            None => image_size = Some(size),
            Some(s) if s != size => {
                return Err(TrainError::Data {
                    what: format!("{} frame {}", path.display(), frame.index),
                    detail: format!("camera images {size:?} differ from the episode's {s:?}"),
                });
            }
            _ => {}
        }
        let mut q = frame.joints.position().to_vec();
        stats.normalize(Quantity::Joints, &mut q)?;
        joints.extend(q);
        let mut a = frame.action.target().to_vec();
        stats.normalize(Quantity::Actions, &mut a)?;
        actions.extend(a);
        n += 1;
        if n.is_multiple_of(CHUNK) {
            flush(&mut pending, size, &mut video)?;
        }
    }
    let Some(size) = image_size else {
        return Err(TrainError::Data { what: path.display().to_string(), detail: "no frames".into() });
    };
    flush(&mut pending, size, &mut video)?;

    let tactile = TactileDataset::load(&[path.to_path_buf()], stats, LoadOptions { contact, stride: 1 }, |_, _| {})?;
    if tactile.len() != n {
        return Err(TrainError::Data {
            what: path.display().to_string(),
            detail: format!("{} tactile frames for {n} camera frames", tactile.len()),
        });
    }
    let mut z_tac = Vec::new();
    let all: Vec<usize> = (0..n).collect();
    for chunk in all.chunks(CHUNK) {
        let batch = tactile.batch(chunk, device);
        z_tac.extend(host_values(encoder.forward(appearance, batch.input), "the tactile latents")?);
    }
    let latent = z_tac.len() / n.max(1);
    let mut shard = Shard::default();
    let mut put = |name: &str, shape: Vec<usize>, v: Vec<f32>| {
        shard.tensors.insert(name.into(), (shape, v));
    };
    put("video", vec![n, latent_dims[0], latent_dims[1], latent_dims[2]], video);
    put("z_tac", vec![n, latent], z_tac);
    put("force", vec![n, 2, 3, 35, 20], (0..n).flat_map(|i| tactile.force(i).to_vec()).collect());
    put("flow", vec![n, 2, 3, 35, 20], (0..n).flat_map(|i| tactile.flow(i).to_vec()).collect());
    put("wrench", vec![n, 12], (0..n).flat_map(|i| tactile.wrench(i).to_vec()).collect());
    put("joints", vec![n, N_JOINTS], joints);
    put("actions", vec![n, N_JOINTS], actions);
    put("contact", vec![n], tactile.samples.iter().map(|s| if s.contact { 1.0 } else { 0.0 }).collect());
    shard.meta.insert("task".into(), meta.task);
    shard.meta.insert("prompt".into(), meta.prompt);
    shard.meta.insert("frames".into(), n.to_string());
    Ok(shard)
}

#[cfg(test)]
mod tests {
    use super::*;
    use saf::appearance::PixelUnshuffleEncoder;
    use tactile_io::demo::DemoConfig;
    use tactile_io::episode::{EpisodeWriter, WriterConfig};
    use tactile_io::payload::EpisodeOutcome;

    #[test]
    fn an_episode_becomes_aligned_per_frame_tensors() {
        let tmp = tempfile::tempdir().unwrap();
        let demo = DemoConfig { n_frames: 70, ..DemoConfig::tiny() };
        let path = tmp.path().join("d.mcap");
        let mut w = EpisodeWriter::create(&path, demo.meta(), &WriterConfig::default()).unwrap();
        for f in demo.frames() {
            w.write_frame(&f).unwrap();
        }
        w.finish(&EpisodeOutcome { success: None, failure_reason: None }).unwrap();
        let stats = DatasetStats::compute(&[&path], SyncConfig::default(), 5.0).unwrap();
        let device = backend::cpu();
        let enc = saf::network::SafConfig::paper().init_encoder(&device);
        let s = encode_episode(
            &path,
            &stats,
            &enc,
            &PixelUnshuffleEncoder,
            &PixelUnshuffleEncoder,
            ContactThreshold::default(),
            &device,
        )
        .unwrap();
        assert_eq!(s.get("video").unwrap().0, [70, 48, 4, 8], "64 x 64 views side by side -> 48 x 4 x 8");
        assert_eq!(s.get("z_tac").unwrap().0, [70, 128]);
        assert_eq!(s.get("force").unwrap().0, [70, 2, 3, 35, 20]);
        assert_eq!(s.get("actions").unwrap().0, [70, 7]);
        assert_eq!(s.get("contact").unwrap().1.len(), 70);
        assert_eq!(s.meta["frames"], "70");
        // Frames past the first chunk of 64 are encoded too, and differ from the first ones.
        let v = &s.get("video").unwrap().1;
        let per = 48 * 4 * 8;
        assert_ne!(&v[..per], &v[69 * per..]);
        // z_tac of a frame equals encoding that frame alone (chunking changes nothing).
        let tactile = TactileDataset::load(
            std::slice::from_ref(&path),
            &stats,
            LoadOptions { contact: ContactThreshold::default(), stride: 1 },
            |_, _| {},
        )
        .unwrap();
        let alone =
            host_values(enc.forward(&PixelUnshuffleEncoder, tactile.batch(&[66], &device).input), "z_tac").unwrap();
        let z = &s.get("z_tac").unwrap().1[66 * 128..67 * 128];
        let diff = alone.iter().zip(z).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(diff < 1e-5, "{diff}");
    }
}
