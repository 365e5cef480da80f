//! `agt-mask`: the attention topology of TacWAM's joint token sequence
//! `[V0 | V1:F | T0 | T1:H | A]` (paper Table "AGT matrix" and appendix "Attention Mask Details").
//!
//! Main design decision: visibility is stated **once, per segment pair**, in "query may read
//! key" terms ([`Variant::rule`]); the dense matrix, the block description the model uses to
//! skip blocked segment pairs, and the per-stream slices of the deploy fast path are all derived
//! from those rules, and a single function ([`attention_mask`]) converts "may read" into burn's
//! "`true` = blocked" convention. Nothing else in the workspace inverts a mask.
//!
//! ```
//! use agt_mask::{Geometry, Variant};
//! let layout = Variant::Agt.layout(Geometry { video_frames: 2, tokens_per_frame: 1, tactile_horizon: 1, action_horizon: 1 }).unwrap();
//! let m = Variant::Agt.visibility(&layout);
//! // tokens: V0 V1 T0 T1 A1
//! assert_eq!(m.to_string(), "10000\n11000\n00100\n10110\n10101\n");
//! ```

mod layout;
mod mask;
mod variant;

pub use layout::{Geometry, LayoutError, Segment, SegmentSpan, Stream, TokenLayout};
pub use mask::{BlockRule, Reach, StreamRows, Visibility, attention_mask};
pub use variant::{ParseError, Variant, VideoMode};
