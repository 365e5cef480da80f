//! Visibility in "may read" terms: dense matrix, block description, per-stream rows, and the one
//! conversion to burn's attention-mask convention.

use std::fmt;
use std::ops::Range;

use burn::tensor::{Bool, Device, Tensor, TensorData};

use crate::layout::{Segment, Stream, TokenLayout};

/// How much of a key segment a query segment may read.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Reach {
    /// Nothing: the model skips this segment pair entirely.
    None,
    /// Every key token.
    All,
    /// Key tokens of frames at or before the query token's frame (video only).
    FrameCausal,
}

/// One segment pair of the block description.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BlockRule {
    /// Query segment.
    pub query: Segment,
    /// Key segment.
    pub key: Segment,
    /// What the query may read of the key.
    pub reach: Reach,
}

/// Which rows a stream's queries occupy and which key ranges they read at all (the deploy fast
/// path computes only these rows, against only these keys).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StreamRows {
    /// The stream.
    pub stream: Stream,
    /// Its query rows.
    pub rows: Range<usize>,
    /// Key ranges some of its rows may read, in sequence order.
    pub keys: Vec<Range<usize>>,
}

/// A dense "query may read key" matrix over a layout, with its block description.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Visibility {
    n: usize,
    may_read: Vec<bool>,
    blocks: Vec<BlockRule>,
    layout: TokenLayout,
}

impl Visibility {
    /// Builds the matrix from a per-segment-pair rule.
    pub fn from_rules(layout: &TokenLayout, rule: impl Fn(Segment, Segment) -> Reach) -> Self {
        let n = layout.len();
        let mut may_read = vec![false; n * n];
        let mut blocks = Vec::new();
        for q in layout.spans() {
            for k in layout.spans() {
                let reach = rule(q.segment, k.segment);
                blocks.push(BlockRule { query: q.segment, key: k.segment, reach });
                for i in q.range.clone() {
                    for j in k.range.clone() {
                        may_read[i * n + j] = match reach {
                            Reach::None => false,
                            Reach::All => true,
                            Reach::FrameCausal => layout.frame_of(j) <= layout.frame_of(i),
                        };
                    }
                }
            }
        }
        Self { n, may_read, blocks, layout: layout.clone() }
    }

    /// Sequence length.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Never true: a layout holds at least one token.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The layout.
    pub fn layout(&self) -> &TokenLayout {
        &self.layout
    }

    /// Whether query token `i` may read key token `j`.
    pub fn may_read(&self, i: usize, j: usize) -> bool {
        i < self.n && j < self.n && self.may_read[i * self.n + j]
    }

    /// Row-major `n x n` "may read" values.
    pub fn as_slice(&self) -> &[bool] {
        &self.may_read
    }

    /// Every segment pair with its reach (the model skips pairs whose reach is `None`).
    pub fn blocks(&self) -> &[BlockRule] {
        &self.blocks
    }

    /// The reach of one segment pair, if both are present.
    pub fn reach(&self, query: Segment, key: Segment) -> Option<Reach> {
        self.blocks.iter().find(|b| b.query == query && b.key == key).map(|b| b.reach)
    }

    /// A stream's query rows and the key ranges they read (merged where adjacent).
    pub fn stream_rows(&self, stream: Stream) -> Option<StreamRows> {
        let rows = self.layout.stream_range(stream)?;
        let keys = self.key_ranges(|query| query.stream() == stream);
        Some(StreamRows { stream, rows, keys })
    }

    /// Key ranges (contiguous runs merged) that tokens of `segment` may read at all; blocked
    /// key segments are left out.
    pub fn segment_keys(&self, segment: Segment) -> Vec<Range<usize>> {
        self.key_ranges(|query| query == segment)
    }

    /// Key segments that any query segment accepted by `queries` reads, as merged ranges.
    fn key_ranges(&self, queries: impl Fn(Segment) -> bool) -> Vec<Range<usize>> {
        let mut keys: Vec<Range<usize>> = Vec::new();
        for k in self.layout.spans() {
            let read = self.blocks.iter().any(|b| queries(b.query) && b.key == k.segment && b.reach != Reach::None);
            if read {
                match keys.last_mut() {
                    Some(last) if last.end == k.range.start => last.end = k.range.end,
                    _ => keys.push(k.range.clone()),
                }
            }
        }
        keys
    }

    /// The sub-matrix of `rows` x `cols` (e.g. the action rows against cached keys).
    pub fn submatrix(&self, rows: Range<usize>, cols: &[Range<usize>]) -> Vec<bool> {
        let mut out = Vec::new();
        for i in rows {
            for c in cols {
                out.extend(c.clone().map(|j| self.may_read(i, j)));
            }
        }
        out
    }
}

impl fmt::Display for Visibility {
    /// One line per query token of `0`/`1` characters, `1` = may read.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for row in self.may_read.chunks(self.n.max(1)) {
            let line: String = row.iter().map(|&b| if b { '1' } else { '0' }).collect();
            writeln!(f, "{line}")?;
        }
        Ok(())
    }
}

/// Converts "may read" values (`rows x cols`, row-major) into burn's attention mask, where
/// `true` = blocked, shaped `[1, 1, rows, cols]` to broadcast over batch and heads. The only
/// place in the workspace where visibility is inverted.
///
/// # Panics
/// If `may_read.len() != rows * cols` (a bug in the caller, not external data).
pub fn attention_mask(may_read: &[bool], rows: usize, cols: usize, device: &Device) -> Tensor<4, Bool> {
    assert_eq!(may_read.len(), rows * cols, "mask values do not match {rows} x {cols}");
    let blocked: Vec<bool> = may_read.iter().map(|&m| !m).collect();
    Tensor::<4, Bool>::from_data(TensorData::new(blocked, [1, 1, rows, cols]), device)
}
