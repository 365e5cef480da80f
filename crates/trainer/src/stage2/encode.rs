//! Builds an episode's latent-cache shard with the frozen Stage 1 modules: the video latents of
//! the two camera views side by side (per frame with the pixel unshuffle: 48 channels at 16x with
//! the default 4 x 4 pool; per chunk start with the causal Wan2.2 VAE, which maps each chunk's
//! 33 frames to its 9 latents), `z_tac` from `E_SAF`, the normalized Stage 1 targets (for the
//! decoded consistency term), the normalized joints and actions, and the contact flag.

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use policy::chunk::ChunkGeometry;
use policy::features::camera_pair;
use saf::appearance::{AppearanceEncoder, VideoEncoder};
use saf::network::SafEncoder;
use tactile_io::episode::{EpisodeReader, SyncConfig};
use tactile_io::payload::{ContactThreshold, N_JOINTS};
use tactile_io::stats::{DatasetStats, Quantity};

use super::cache::Shard;
use crate::stage1::data::{LoadOptions, TactileDataset};
use crate::{TrainError, host_values};

/// Frames encoded per forward call.
const CHUNK: usize = 64;

/// Clips encoded per forward call of a causal video encoder.
const CLIPS: usize = 4;

/// The chunk starts a dataset forms ([`ChunkGeometry::starts_with_dense`]): where a causal
/// video encoder's clips begin.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClipStarts {
    /// The chunk.
    pub geometry: ChunkGeometry,
    /// A chunk starts every `stride` frames (`data.chunk_stride`).
    pub stride: usize,
    /// And at each of the first `dense` frames (`data.dense_start_frames`).
    pub dense: usize,
}

impl ClipStarts {
    /// The starts of an `n`-frame episode, ascending.
    pub fn starts(&self, n: usize) -> Vec<usize> {
        self.geometry.starts_with_dense(n, self.stride, self.dense)
    }
}

/// The camera pair's encoder and, for a causal one, the clips it encodes.
#[derive(Clone, Copy, Debug)]
pub struct VideoSource<'a> {
    /// The encoder.
    pub encoder: &'a VideoEncoder,
    /// `Some` for a causal encoder: one clip per chunk start, tensors `video_clips` and
    /// `video_starts` instead of the per-frame `video`.
    pub clips: Option<ClipStarts>,
}

/// Encodes one episode into a shard: tensors `video` `[n, C, H/16, 2W/16]` (`C` the video
/// encoder's channels) or, for a causal encoder, `video_clips` `[s, C, F, H/16, 2W/16]` of the
/// `s` chunk starts `video_starts` `[s]` (`F` the chunk's video frames), `appearance` the
/// tactile appearance branch's encoder, `z_tac` `[n, 128]`,
/// `force`/`flow` `[n, 2, 3, 35, 20]`, `wrench` `[n, 12]`, `joints`/`actions` `[n, 7]`
/// (normalized), `contact` `[n]` (0/1); metadata `task`, `prompt`, `frames`.
pub fn encode_episode(
    path: &Path,
    stats: &DatasetStats,
    encoder: &SafEncoder,
    appearance: &dyn AppearanceEncoder,
    video_source: VideoSource<'_>,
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
        let z = video_source.encoder.encode(x);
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
        // A causal encoder needs every frame of the episode (its clips overlap).
        if n.is_multiple_of(CHUNK) && video_source.clips.is_none() {
            flush(&mut pending, size, &mut video)?;
        }
    }
    let Some(size) = image_size else {
        return Err(TrainError::Data { what: path.display().to_string(), detail: "no frames".into() });
    };
    let clips = match video_source.clips {
        None => {
            flush(&mut pending, size, &mut video)?;
            None
        }
        Some(plan) => Some(encode_clips(video_source.encoder, &plan, &pending, n, size, device, path)?),
    };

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
    match clips {
        None => put("video", vec![n, latent_dims[0], latent_dims[1], latent_dims[2]], video),
        Some(EncodedClips { starts, shape, values }) => {
            put("video_starts", vec![starts.len()], starts.iter().map(|&t| t as f32).collect());
            put("video_clips", shape, values);
        }
    }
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

/// The clips of every chunk start of an `n`-frame episode whose camera pairs `frames` holds
/// (`[n, 3, H, W]` in `[0, 1]`).
fn encode_clips(
    encoder: &VideoEncoder,
    plan: &ClipStarts,
    frames: &[f32],
    n: usize,
    [h, w]: [usize; 2],
    device: &Device,
    path: &Path,
) -> Result<EncodedClips, TrainError> {
    let plane = 3 * h * w;
    let starts = plan.starts(n);
    let mut values = Vec::new();
    let mut dims = [0usize; 5];
    for group in starts.chunks(CLIPS) {
        let mut pixels = Vec::new();
        let mut t = 0;
        for &t0 in group {
            let clip = plan.geometry.clip(t0, n);
            t = clip.len();
            // `[3, T, H, W]` per clip: colour planes outermost.
            for c in 0..3 {
                for &f in &clip {
                    let base = f * plane + c * h * w;
                    pixels.extend_from_slice(&frames[base..base + h * w]);
                }
            }
        }
        let x = Tensor::<5>::from_data(TensorData::new(pixels, [group.len(), 3, t, h, w]), device);
        let z = encoder.encode_clip(x).map_err(|e| TrainError::Data {
            what: format!("{} video clips from frame {}", path.display(), group[0]),
            detail: e.to_string(),
        })?;
        dims = z.dims();
        values.extend(host_values(z, "the video latents")?);
    }
    if dims[2] != plan.geometry.video_frames {
        return Err(TrainError::Data {
            what: path.display().to_string(),
            detail: format!(
                "the video encoder gives {} latents for a {}-frame clip; the chunk has {} video frames",
                dims[2],
                (plan.geometry.video_frames - 1) * plan.geometry.video_stride + 1,
                plan.geometry.video_frames
            ),
        });
    }
    let shape = vec![starts.len(), dims[1], dims[2], dims[3], dims[4]];
    Ok(EncodedClips { starts, shape, values })
}

/// An episode's video clips: the chunk starts, the latents' shape `[s, C, F, h, w]`, the values.
struct EncodedClips {
    starts: Vec<usize>,
    shape: Vec<usize>,
    values: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use saf::appearance::PixelUnshuffleEncoder;
    use tactile_io::demo::DemoConfig;
    use tactile_io::episode::{EpisodeWriter, WriterConfig};
    use tactile_io::payload::EpisodeOutcome;

    /// A procedural `n`-frame episode in `dir` and its statistics.
    fn demo_episode(dir: &Path, n: u32) -> (std::path::PathBuf, DatasetStats) {
        let demo = DemoConfig { n_frames: n, ..DemoConfig::tiny() };
        let path = dir.join("d.mcap");
        let mut w = EpisodeWriter::create(&path, demo.meta(), &WriterConfig::default()).unwrap();
        for f in demo.frames() {
            w.write_frame(&f).unwrap();
        }
        w.finish(&EpisodeOutcome { success: None, failure_reason: None }).unwrap();
        let stats = DatasetStats::compute(&[&path], SyncConfig::default(), 5.0).unwrap();
        (path, stats)
    }

    #[test]
    fn an_episode_becomes_aligned_per_frame_tensors() {
        let tmp = tempfile::tempdir().unwrap();
        let (path, stats) = demo_episode(tmp.path(), 70);
        let device = backend::cpu();
        let enc = saf::network::SafConfig::paper().init_encoder(&device);
        let pooled = VideoEncoder::Pooled(saf::appearance::PooledUnshuffle::DEFAULT);
        let video = VideoSource { encoder: &pooled, clips: None };
        let s =
            encode_episode(&path, &stats, &enc, &PixelUnshuffleEncoder, video, ContactThreshold::default(), &device)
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

    #[test]
    fn a_causal_encoder_gives_one_clip_per_chunk_start_whose_first_latent_is_its_start_frame() {
        let tmp = tempfile::tempdir().unwrap();
        let (path, stats) = demo_episode(tmp.path(), 40);
        let device = backend::cpu();
        let enc = saf::network::SafConfig::paper().init_encoder(&device);
        let weights = std::fs::read(
            std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../../fixtures/wan-vae-encoder/weights.safetensors"),
        )
        .unwrap();
        let vae = VideoEncoder::build("wan_vae", 4, Some(&weights), "fixture", &device).unwrap();
        let plan = ClipStarts { geometry: ChunkGeometry::paper(), stride: 16, dense: 2 };
        let video = VideoSource { encoder: &vae, clips: Some(plan) };
        let s =
            encode_episode(&path, &stats, &enc, &PixelUnshuffleEncoder, video, ContactThreshold::default(), &device)
                .unwrap();
        assert!(s.get("video").is_err(), "no per-frame latents");
        assert_eq!(s.get("video_starts").unwrap().1, [0.0, 1.0, 16.0, 32.0]);
        assert_eq!(s.get("video_clips").unwrap().0, [4, 48, 9, 4, 8], "4 starts, 9 latents of 48 x 4 x 8 each");
        // The first latent of the clip at frame 16 is that frame's camera pair alone: what the
        // runtime encodes as its anchor.
        let reader = EpisodeReader::open(&path).unwrap();
        let frame = reader.frames(SyncConfig::default()).unwrap().nth(16).unwrap().unwrap();
        let mut pixels = Vec::new();
        let [h, w] = camera_pair(&frame.cameras.overhead, &frame.cameras.wrist, &mut pixels).unwrap();
        let alone = host_values(
            AppearanceEncoder::encode(&vae, Tensor::<4>::from_data(TensorData::new(pixels, [1, 3, h, w]), &device)),
            "anchor",
        )
        .unwrap();
        let clips = &s.get("video_clips").unwrap().1;
        let per_clip = 48 * 9 * 32;
        let first: Vec<f32> =
            (0..48).flat_map(|c| clips[2 * per_clip + c * 9 * 32..2 * per_clip + c * 9 * 32 + 32].to_vec()).collect();
        let diff = alone.iter().zip(&first).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(diff < 1e-5, "{diff}");
    }
}
