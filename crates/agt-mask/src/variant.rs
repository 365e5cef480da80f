//! The named visibility variants and the video-internal modes, as per-segment-pair rules.

use std::fmt;
use std::str::FromStr;

use crate::layout::{Geometry, LayoutError, Segment, TokenLayout};
use crate::mask::{Reach, Visibility};

/// Which attention topology a model uses (paper appendix "Attention Mask Details"). Closed: configs and command lines name one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Variant {
    /// Anchor-Guided Tri-modal attention: actions read only the anchors `V0`, `T0` and actions.
    Agt,
    /// As `agt`, plus actions read the tactile futures `T1:H`.
    AttnAt,
    /// As `attn_at`, plus `V0 <-> T0`, `V1:F` reads `T0:H`, `T1:H` reads `V1:F`.
    AttnVt,
    /// FastWAM baseline, no tactile stream: `[V | A]`, actions read `V0` and actions.
    FastWam,
    /// VT-WAM baseline: the `attn_at` topology, trained without tactile history.
    VtWam,
    /// Vision-language-action baseline, no future streams: `[V0 | A]`.
    Vla,
}

/// How video tokens read each other (the video-internal part of every variant).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum VideoMode {
    /// FastWAM's mode: `V0` reads `V0` only; frames >= 1 read every video token, later frames included.
    #[default]
    FirstFrameCausal,
    /// `V0` reads `V0`; frame `f >= 1` reads frames `0..=f`.
    PerFrameCausal,
    /// Every video token reads every video token.
    Bidirectional,
}

impl Variant {
    /// Every variant.
    pub const ALL: [Variant; 6] =
        [Variant::Agt, Variant::AttnAt, Variant::AttnVt, Variant::FastWam, Variant::VtWam, Variant::Vla];

    /// The config / command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Agt => "agt",
            Variant::AttnAt => "attn_at",
            Variant::AttnVt => "attn_vt",
            Variant::FastWam => "fast_wam",
            Variant::VtWam => "vt_wam",
            Variant::Vla => "vla",
        }
    }

    /// Whether the sequence has a tactile stream.
    pub fn has_tactile(self) -> bool {
        !matches!(self, Variant::FastWam | Variant::Vla)
    }

    /// Whether the sequence has future (predicted) video tokens.
    pub fn has_video_future(self) -> bool {
        self != Variant::Vla
    }

    /// The layout this variant uses for a chunk geometry (absent streams are dropped).
    pub fn layout(self, g: Geometry) -> Result<TokenLayout, LayoutError> {
        for (what, n) in [
            ("video_frames", g.video_frames),
            ("tokens_per_frame", g.tokens_per_frame),
            ("action_horizon", g.action_horizon),
        ] {
            if n == 0 {
                return Err(LayoutError::Zero { what });
            }
        }
        if self.has_tactile() && g.tactile_horizon == 0 {
            return Err(LayoutError::Zero { what: "tactile_horizon" });
        }
        let future_frames = if self.has_video_future() { g.video_frames - 1 } else { 0 };
        let (t0, tf) = if self.has_tactile() { (1, g.tactile_horizon) } else { (0, 0) };
        TokenLayout::from_lengths(
            &[
                (Segment::V0, g.tokens_per_frame),
                (Segment::VFuture, future_frames * g.tokens_per_frame),
                (Segment::T0, t0),
                (Segment::TFuture, tf),
                (Segment::A, g.action_horizon),
            ],
            g.tokens_per_frame,
        )
    }

    /// Whether tokens of `query` may read tokens of `key` (video pairs follow `mode`).
    pub fn rule(self, query: Segment, key: Segment, mode: VideoMode) -> Reach {
        use Segment::*;
        let yes = |b: bool| if b { Reach::All } else { Reach::None };
        match (query, key) {
            // Video internal: the mode decides.
            (V0, V0) => Reach::All,
            (V0, VFuture) => yes(mode == VideoMode::Bidirectional),
            (VFuture, V0) => Reach::All,
            (VFuture, VFuture) => match mode {
                VideoMode::PerFrameCausal => Reach::FrameCausal,
                VideoMode::FirstFrameCausal | VideoMode::Bidirectional => Reach::All,
            },
            // Video never reads actions; it reads tactile only under attn_vt.
            (V0 | VFuture, A) => Reach::None,
            (V0, T0) => yes(self == Variant::AttnVt),
            (V0, TFuture) => Reach::None,
            (VFuture, T0 | TFuture) => yes(self == Variant::AttnVt),
            // Tactile anchor: itself, plus V0 under attn_vt.
            (T0, T0) => Reach::All,
            (T0, V0) => yes(self == Variant::AttnVt),
            (T0, VFuture | TFuture | A) => Reach::None,
            // Tactile futures: V0, T0, themselves; V1:F under attn_vt; never actions.
            (TFuture, V0 | T0 | TFuture) => Reach::All,
            (TFuture, VFuture) => yes(self == Variant::AttnVt),
            (TFuture, A) => Reach::None,
            // Actions: anchors and themselves; tactile futures when the variant relaxes AGT.
            (A, V0 | T0 | A) => Reach::All,
            (A, VFuture) => Reach::None,
            (A, TFuture) => yes(matches!(self, Variant::AttnAt | Variant::AttnVt | Variant::VtWam)),
        }
    }

    /// The dense visibility of `layout` under FastWAM's default video mode.
    pub fn visibility(self, layout: &TokenLayout) -> Visibility {
        self.visibility_with(layout, VideoMode::default())
    }

    /// The dense visibility of `layout` under `mode`.
    pub fn visibility_with(self, layout: &TokenLayout, mode: VideoMode) -> Visibility {
        Visibility::from_rules(layout, |q, k| self.rule(q, k, mode))
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown variant or mode name.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{given}`: expected one of {expected}")]
pub struct ParseError {
    what: &'static str,
    given: String,
    expected: String,
}

impl FromStr for Variant {
    type Err = ParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Variant::ALL.into_iter().find(|v| v.name() == s.trim()).ok_or_else(|| ParseError {
            what: "mask variant",
            given: s.into(),
            expected: Variant::ALL.map(|v| v.name()).join(", "),
        })
    }
}

impl VideoMode {
    /// Every mode.
    pub const ALL: [VideoMode; 3] = [VideoMode::FirstFrameCausal, VideoMode::PerFrameCausal, VideoMode::Bidirectional];

    /// The config / command-line name.
    pub fn name(self) -> &'static str {
        match self {
            VideoMode::FirstFrameCausal => "first_frame_causal",
            VideoMode::PerFrameCausal => "per_frame_causal",
            VideoMode::Bidirectional => "bidirectional",
        }
    }
}

impl fmt::Display for VideoMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for VideoMode {
    type Err = ParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        VideoMode::ALL.into_iter().find(|v| v.name() == s.trim()).ok_or_else(|| ParseError {
            what: "video mode",
            given: s.into(),
            expected: VideoMode::ALL.map(|v| v.name()).join(", "),
        })
    }
}
