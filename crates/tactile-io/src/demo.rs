//! A deterministic, procedurally generated episode for exercising the data path end to end
//! (format round trips, benchmarks, the README's first command).
//!
//! It is **not** a simulation: the signals are smooth closed-form functions of time (a joint
//! trajectory, a pressure blob that comes and goes on the pads, gradient camera images), so that
//! every stream carries plausible, varied values. Physically grounded data comes from the `sim`
//! crate.

use crate::payload::{
    Action, CameraFrame, EpisodeMeta, Frame, GRID_COLS, GRID_LEN, GRID_ROWS, JointState, NodeField, RgbImage,
    SensorReading, TactileFrame, Timestamp, Wrench,
};

/// Sizes and seed of a demo episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DemoConfig {
    /// Frames to generate.
    pub n_frames: u32,
    /// Camera image width and height (per view).
    pub camera_wh: (u32, u32),
    /// Tactile image width and height.
    pub tactile_wh: (u32, u32),
    /// Varies the signals.
    pub seed: u64,
    /// Time of frame 0, ns.
    pub start_ns: u64,
}

impl DemoConfig {
    /// The `tiny` preset's geometry (64 x 64 cameras, 64 x 112 tactile images), 300 frames.
    pub fn tiny() -> Self {
        Self { n_frames: 300, camera_wh: (64, 64), tactile_wh: (64, 112), seed: 0, start_ns: 1_000_000_000 }
    }

    /// The `paper` preset's geometry (224 x 224 cameras, 128 x 224 tactile images), 300 frames.
    pub fn paper() -> Self {
        Self { camera_wh: (224, 224), tactile_wh: (128, 224), ..Self::tiny() }
    }

    /// Metadata for a demo episode.
    pub fn meta(&self) -> EpisodeMeta {
        EpisodeMeta {
            task: "format_demo".into(),
            prompt: "demonstrate the episode format".into(),
            seed: self.seed,
            robot: "none (procedural demo)".into(),
            sensors: ["demo-left".into(), "demo-right".into()],
            fps: 30.0,
        }
    }

    /// Slot time of frame `k` at 30 Hz (the reader's grid).
    pub fn time_of(&self, k: u32) -> Timestamp {
        Timestamp(self.start_ns + (f64::from(k) * 1e9 / 30.0).round() as u64)
    }

    /// Frame `k`.
    pub fn frame(&self, k: u32) -> Frame {
        let t = f64::from(k) / 30.0;
        let phase = self.seed as f64 * 0.37;
        let joints = |t: f64| -> [f32; 7] {
            let mut q = [0.0f32; 7];
            for (j, v) in q.iter_mut().enumerate().take(6) {
                *v = (0.4 * (0.5 * t + j as f64 + phase).sin()) as f32;
            }
            q[6] = (0.035 + 0.03 * (0.8 * t + phase).cos()) as f32;
            q
        };
        // Contact intensity: 0 while the gripper is open, rising as it closes.
        let press = ((0.8 * t + phase).cos().max(0.0) * 2.0) as f32;
        let reading = |side: f32| {
            let (r0, c0) = (17.0 + 6.0 * (0.3 * t).sin() as f32 * side, 9.5 + 3.0 * (0.2 * t).cos() as f32);
            let mut force = vec![0.0f32; GRID_LEN];
            let mut flow = vec![0.0f32; GRID_LEN];
            let (mut fx, mut fy, mut fz) = (0.0f32, 0.0f32, 0.0f32);
            for r in 0..GRID_ROWS {
                for c in 0..GRID_COLS {
                    let d2 = (r as f32 - r0).powi(2) + (c as f32 - c0).powi(2);
                    let p = press * (-d2 / 18.0).exp() * 0.05;
                    let i = (r * GRID_COLS + c) * 3;
                    force[i] = 0.1 * p * side;
                    force[i + 1] = 0.05 * p;
                    force[i + 2] = p;
                    flow[i] = 0.2 * p * side;
                    flow[i + 1] = 0.1 * p;
                    flow[i + 2] = -0.5 * p;
                    fx += force[i];
                    fy += force[i + 1];
                    fz += force[i + 2];
                }
            }
            let (w, h) = self.tactile_wh;
            let image = gradient_image(w, h, [200, 180, 190], (press * 40.0) as u8, k as usize);
            SensorReading {
                image,
                force: NodeField::new("force field", force).unwrap_or_else(|_| NodeField::zeros()),
                flow: NodeField::new("flow field", flow).unwrap_or_else(|_| NodeField::zeros()),
                wrench: Wrench::new([fx, fy, fz, 0.001 * fy, -0.001 * fx, 0.0]).unwrap_or_default(),
            }
        };
        let (cw, ch) = self.camera_wh;
        Frame {
            index: k,
            time: self.time_of(k),
            cameras: CameraFrame {
                overhead: gradient_image(cw, ch, [90, 120, 160], 0, k as usize),
                wrist: gradient_image(cw, ch, [140, 110, 80], 30, 2 * k as usize),
            },
            // Both images are generated with the same size, so pairing cannot fail.
            tactile: TactileFrame::new(reading(1.0), reading(-1.0)).unwrap_or_else(|e| unreachable!("{e}")),
            joints: JointState::new(&joints(t)).unwrap_or_else(|e| unreachable!("{e}")),
            action: Action::new(&joints(t + 1.0 / 30.0)).unwrap_or_else(|e| unreachable!("{e}")),
        }
    }

    /// All frames.
    pub fn frames(&self) -> impl Iterator<Item = Frame> + '_ {
        (0..self.n_frames).map(|k| self.frame(k))
    }
}

/// A smooth gradient with a moving bright band and a little deterministic texture.
fn gradient_image(w: u32, h: u32, base: [u8; 3], boost: u8, shift: usize) -> RgbImage {
    let (w, h) = (w.max(1), h.max(1));
    let mut data = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h as usize {
        for x in 0..w as usize {
            let band = if (x + shift) % w as usize <= (w as usize / 8) { boost } else { 0 };
            let tex = ((x * 7 + y * 13 + shift) % 11) as u8;
            for (c, b) in base.iter().enumerate() {
                let grad = ((y * 40) / h as usize + c * 3) as u8;
                data.push(b.saturating_add(grad).saturating_add(band).saturating_add(tex));
            }
        }
    }
    RgbImage::new(w, h, data).unwrap_or_else(|e| unreachable!("{e}"))
}
