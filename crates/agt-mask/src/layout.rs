//! Token layouts: which segments the joint sequence holds, in the paper's order, and how long each is.

use std::fmt;
use std::ops::Range;

/// A contiguous run of tokens with one visibility role.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Segment {
    /// All tokens of the first (anchor, clean) video latent frame.
    V0,
    /// Tokens of the predicted video frames 1..F.
    VFuture,
    /// The clean current tactile latent (one token).
    T0,
    /// Predicted tactile latents 1..H.
    TFuture,
    /// Action tokens 1..H.
    A,
}

impl Segment {
    /// All segments in sequence order.
    pub const ALL: [Segment; 5] = [Segment::V0, Segment::VFuture, Segment::T0, Segment::TFuture, Segment::A];

    /// The expert (stream) whose tokens these are.
    pub fn stream(self) -> Stream {
        match self {
            Segment::V0 | Segment::VFuture => Stream::Video,
            Segment::T0 | Segment::TFuture => Stream::Tactile,
            Segment::A => Stream::Action,
        }
    }

    /// The paper's name (`V0`, `V1:F`, `T0`, `T1:H`, `A`).
    pub fn name(self) -> &'static str {
        match self {
            Segment::V0 => "V0",
            Segment::VFuture => "V1:F",
            Segment::T0 => "T0",
            Segment::TFuture => "T1:H",
            Segment::A => "A",
        }
    }
}

/// The three experts of the Mixture-of-Transformers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    /// Video expert.
    Video,
    /// Tactile expert.
    Tactile,
    /// Action expert.
    Action,
}

/// Chunk geometry a layout is built from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Geometry {
    /// Latent video frames including the anchor frame 0 (the paper's: 9).
    pub video_frames: usize,
    /// Tokens per latent frame (`tiny`: 8, `paper`: 98).
    pub tokens_per_frame: usize,
    /// Future tactile latents H (the paper's: 32; the sequence holds 1 + H tactile tokens).
    pub tactile_horizon: usize,
    /// Action tokens (the paper's: 32).
    pub action_horizon: usize,
}

impl Geometry {
    /// The `tiny` preset's: 9 frames x 8 tokens, 32 tactile futures, 32 actions.
    pub fn tiny() -> Self {
        Self { video_frames: 9, tokens_per_frame: 8, tactile_horizon: 32, action_horizon: 32 }
    }

    /// The paper's: 9 frames x 98 tokens (882), 32 tactile futures, 32 actions.
    pub fn paper() -> Self {
        Self { video_frames: 9, tokens_per_frame: 98, tactile_horizon: 32, action_horizon: 32 }
    }
}

/// Why a layout cannot be built.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LayoutError {
    /// A count that must be positive is zero.
    #[error("{what} must be at least 1")]
    Zero {
        /// The count.
        what: &'static str,
    },
}

/// One segment's place in the sequence.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SegmentSpan {
    /// Which segment.
    pub segment: Segment,
    /// Token indices it occupies.
    pub range: Range<usize>,
}

/// The segments of a joint sequence, in order, with their token ranges.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TokenLayout {
    spans: Vec<SegmentSpan>,
    tokens_per_frame: usize,
}

impl TokenLayout {
    /// A layout from segment lengths in sequence order; zero-length segments are dropped.
    /// `tokens_per_frame` splits the video segments into frames (for per-frame video modes).
    pub fn from_lengths(lengths: &[(Segment, usize)], tokens_per_frame: usize) -> Result<Self, LayoutError> {
        if tokens_per_frame == 0 {
            return Err(LayoutError::Zero { what: "tokens_per_frame" });
        }
        let mut spans = Vec::new();
        let mut start = 0;
        for segment in Segment::ALL {
            let len = lengths.iter().filter(|(s, _)| *s == segment).map(|(_, n)| n).sum::<usize>();
            if len > 0 {
                spans.push(SegmentSpan { segment, range: start..start + len });
                start += len;
            }
        }
        if spans.is_empty() {
            return Err(LayoutError::Zero { what: "the sequence length" });
        }
        Ok(Self { spans, tokens_per_frame })
    }

    /// The present segments, in order.
    pub fn spans(&self) -> &[SegmentSpan] {
        &self.spans
    }

    /// The token range of `segment`, if present.
    pub fn range(&self, segment: Segment) -> Option<Range<usize>> {
        self.spans.iter().find(|s| s.segment == segment).map(|s| s.range.clone())
    }

    /// Whether `segment` is present.
    pub fn has(&self, segment: Segment) -> bool {
        self.range(segment).is_some()
    }

    /// Total tokens.
    pub fn len(&self) -> usize {
        self.spans.last().map_or(0, |s| s.range.end)
    }

    /// Never true: a layout holds at least one token.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Tokens per video frame.
    pub fn tokens_per_frame(&self) -> usize {
        self.tokens_per_frame
    }

    /// The segment of token `i`.
    pub fn segment_of(&self, i: usize) -> Option<Segment> {
        self.spans.iter().find(|s| s.range.contains(&i)).map(|s| s.segment)
    }

    /// The video frame index of token `i` (0 for V0), if it is a video token.
    pub fn frame_of(&self, i: usize) -> Option<usize> {
        let v0 = self.range(Segment::V0).map_or(0, |r| r.start);
        match self.segment_of(i)?.stream() {
            Stream::Video => Some((i - v0) / self.tokens_per_frame),
            _ => None,
        }
    }

    /// The token range a stream (expert) occupies: its segments are contiguous.
    pub fn stream_range(&self, stream: Stream) -> Option<Range<usize>> {
        let mut it = self.spans.iter().filter(|s| s.segment.stream() == stream);
        let first = it.next()?;
        let end = it.next_back().map_or(first.range.end, |s| s.range.end);
        Some(first.range.start..end)
    }
}

impl fmt::Display for TokenLayout {
    /// `V0=8 V1:F=64 T0=1 T1:H=32 A=32 (137 tokens)`
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for s in &self.spans {
            write!(f, "{}={} ", s.segment.name(), s.range.len())?;
        }
        write!(f, "({} tokens)", self.len())
    }
}
