//! `saf`: the SAF tactile encoder `E_SAF` and reconstructor `R_tac` (paper: "SAF Tactile Encoder
//! and Decoder").
//!
//! Contents: the appearance-encoder trait with the parameter-free
//! [`appearance::PixelUnshuffleEncoder`] default, bilinear resizing as fixed interpolation
//! matrices ([`resize`]), the networks `E_SAF` and `R_tac` ([`network`]), and the encoder half
//! of the Wan2.2 video VAE ([`wan_vae`], whole-sequence and streaming, checked against the
//! Wan2.2 code's outputs in `fixtures/wan-vae-encoder`). Stage 1 training lives in `trainer`.
//!
//! Main design decision: every resize is a pair of constant matrices (`Y = R_h X R_w^T`), with
//! PyTorch's `align_corners = False` bilinear weights, so SAF trains on every backend: burn
//! 0.22.1 implements bilinear backward only on flex, but matmul backward everywhere.
//!
//! ```
//! use burn::tensor::{Device, Tensor};
//! use saf::resize::BilinearResize;
//! let device = Device::flex();
//! let up = BilinearResize::new([7, 5], [35, 20], &device);
//! let x = Tensor::<4>::ones([1, 64, 7, 5], &device);
//! assert_eq!(up.forward(x).dims(), [1, 64, 35, 20]);
//! ```
//!
//! May depend on: `burn`, `safetensors` (reading reference-named weights from bytes). Must not depend on: `tactile-io`, `sim`, `trainer`, `deploy` (model
//! crates do no I/O).

pub mod appearance;
pub mod network;
pub mod resize;
pub mod wan_vae;
