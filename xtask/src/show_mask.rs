//! `cargo xtask show-mask`: prints a variant's visibility matrix as rows of 0/1 (1 = may read).

use agt_mask::{Geometry, Variant, VideoMode};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Mask variant: agt, attn_at, attn_vt, fast_wam, vt_wam, vla.
    #[arg(long, default_value = "agt")]
    variant: Variant,
    /// Latent video frames including the anchor frame 0.
    #[arg(long, default_value_t = 9)]
    video_frames: usize,
    /// Tokens per latent video frame.
    #[arg(long, default_value_t = 8)]
    tokens_per_frame: usize,
    /// Chunk horizon H: tactile futures and action tokens.
    #[arg(long, default_value_t = 32)]
    horizon: usize,
    /// Video-internal mode: first_frame_causal, per_frame_causal, bidirectional.
    #[arg(long, default_value = "first_frame_causal")]
    video_mode: VideoMode,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let geometry = Geometry {
        video_frames: args.video_frames,
        tokens_per_frame: args.tokens_per_frame,
        tactile_horizon: args.horizon,
        action_horizon: args.horizon,
    };
    let layout = args.variant.layout(geometry)?;
    let mask = args.variant.visibility_with(&layout, args.video_mode);
    println!("{} {}: {layout}", args.variant, args.video_mode);
    print!("{mask}");
    Ok(())
}
