//! `losses`: flow matching and the paper's loss terms (paper, "Training and Inference" and its appendix), following
//! FastWAM's `WanContinuousFlowMatchScheduler` and `training_loss` (`yuantianyuan01/FastWAM`,
//! commit `45d8e14`), pinned by the parity fixture's golden values.
//!
//! Main design decision: the **scalar schedule math runs on the host in f64** (shift map,
//! timestep sampling from a seeded ChaCha RNG, scheduler weights, inference schedule), so it is
//! identical on every backend and reproducible from a seed; only the per-element work (noising,
//! targets, masked and weighted losses) is tensor code. Every loss returns its named terms so a
//! trainer logs exactly what it optimizes.
//!
//! ```
//! use losses::flow::{FlowMatching, TimestepSampler};
//! let fm = FlowMatching::default(); // shift 5, 1000 train timesteps
//! assert!((fm.phi(0.5) - 5.0 * 0.5 / (1.0 + 4.0 * 0.5)).abs() < 1e-12);
//! let schedule = fm.inference_schedule(20);
//! assert_eq!((schedule.sigmas.len(), schedule.timesteps[0]), (21, 1000.0));
//! let mut sampler = TimestepSampler::new(fm, 42);
//! let draw = sampler.sample(4);
//! assert!(draw.t.iter().all(|t| (0.0..=1000.0).contains(t)));
//! ```

pub mod contact;
pub mod flow;
pub mod objective;
