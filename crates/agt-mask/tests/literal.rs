//! Literal matrices for a small layout, for every variant and video mode.
//!
//! Layout (F = 3 frames of 1 token, H = 2 tactile futures, 2 actions):
//! `0:V0 1:V1 2:V2 3:T0 4:T1 5:T2 6:A1 7:A2`.

use agt_mask::{Geometry, Segment, Stream, Variant, VideoMode};

const G: Geometry = Geometry { video_frames: 3, tokens_per_frame: 1, tactile_horizon: 2, action_horizon: 2 };

fn matrix(variant: Variant, mode: VideoMode) -> String {
    let layout = variant.layout(G).unwrap();
    variant.visibility_with(&layout, mode).to_string()
}

fn lines(rows: &[&str]) -> String {
    rows.iter().map(|r| format!("{r}\n")).collect()
}

#[test]
fn agt() {
    let want = lines(&[
        "10000000", // V0: itself
        "11100000", // V1: all video
        "11100000", // V2
        "00010000", // T0: itself
        "10011100", // T1: V0, T0, tactile futures
        "10011100", // T2
        "10010011", // A1: V0, T0, actions
        "10010011", // A2
    ]);
    assert_eq!(matrix(Variant::Agt, VideoMode::FirstFrameCausal), want);
}

#[test]
fn attn_at_and_vt_wam() {
    let want = lines(&[
        "10000000", "11100000", "11100000", "00010000", "10011100", "10011100", "10011111", // A also reads T1:H
        "10011111",
    ]);
    assert_eq!(matrix(Variant::AttnAt, VideoMode::FirstFrameCausal), want);
    assert_eq!(matrix(Variant::VtWam, VideoMode::FirstFrameCausal), want);
}

#[test]
fn attn_vt() {
    let want = lines(&[
        "10010000", // V0 reads T0
        "11111100", // V1:F reads T0:H
        "11111100", "10010000", // T0 reads V0
        "11111100", // T1:H reads V1:F
        "11111100", "10011111", "10011111",
    ]);
    assert_eq!(matrix(Variant::AttnVt, VideoMode::FirstFrameCausal), want);
}

#[test]
fn fast_wam_and_vla_drop_their_missing_segments() {
    // fast_wam: V0 V1 V2 A1 A2
    let want = lines(&["10000", "11100", "11100", "10011", "10011"]);
    assert_eq!(matrix(Variant::FastWam, VideoMode::FirstFrameCausal), want);
    // vla: V0 A1 A2
    assert_eq!(matrix(Variant::Vla, VideoMode::FirstFrameCausal), lines(&["100", "111", "111"]));
}

#[test]
fn video_modes() {
    let per_frame = matrix(Variant::Agt, VideoMode::PerFrameCausal);
    assert_eq!(per_frame.lines().take(3).collect::<Vec<_>>(), ["10000000", "11000000", "11100000"]);
    let bi = matrix(Variant::Agt, VideoMode::Bidirectional);
    assert_eq!(bi.lines().take(3).collect::<Vec<_>>(), ["11100000", "11100000", "11100000"]);
    // Non-video rows do not depend on the mode.
    assert_eq!(per_frame.lines().skip(3).collect::<Vec<_>>(), bi.lines().skip(3).collect::<Vec<_>>());
}

#[test]
fn per_frame_causal_keeps_frames_whole() {
    // Two tokens per frame: tokens of one frame read each other.
    let g = Geometry { video_frames: 3, tokens_per_frame: 2, tactile_horizon: 1, action_horizon: 1 };
    let layout = Variant::FastWam.layout(g).unwrap();
    let m = Variant::FastWam.visibility_with(&layout, VideoMode::PerFrameCausal).to_string();
    let want = lines(&["1100000", "1100000", "1111000", "1111000", "1111110", "1111110", "1100001"]);
    assert_eq!(m, want);
}

#[test]
fn fastwam_fixture_mask_is_reproduced() {
    // The parity fixture's joint mask: 3 frames x 8 tokens, 8 actions, first_frame_causal.
    let g = Geometry { video_frames: 3, tokens_per_frame: 8, tactile_horizon: 1, action_horizon: 8 };
    let layout = Variant::FastWam.layout(g).unwrap();
    let m = Variant::FastWam.visibility(&layout);
    assert_eq!(m.len(), 32);
    for i in 0..32 {
        for j in 0..32 {
            let want = match (i, j) {
                (0..=7, 0..=7) => true,
                (0..=7, _) => false,
                (8..=23, 0..=23) => true,
                (8..=23, _) => false,
                (_, 0..=7) | (_, 24..) => true,
                _ => false,
            };
            assert_eq!(m.may_read(i, j), want, "({i}, {j})");
        }
    }
}

#[test]
fn blocks_and_stream_rows() {
    let layout = Variant::Agt.layout(G).unwrap();
    let m = Variant::Agt.visibility(&layout);
    assert_eq!(m.blocks().len(), 25);
    assert_eq!(m.reach(Segment::A, Segment::TFuture), Some(agt_mask::Reach::None));
    let a = m.stream_rows(Stream::Action).unwrap();
    assert_eq!(a.rows, 6..8);
    assert_eq!(a.keys, vec![0..1, 3..4, 6..8]); // V0, T0, A
    assert_eq!(m.submatrix(a.rows.clone(), &a.keys), vec![true; 8]);
    let t = m.stream_rows(Stream::Tactile).unwrap();
    assert_eq!((t.rows, t.keys), (3..6, vec![0..1, 3..6]));
    assert!(Variant::FastWam.visibility(&Variant::FastWam.layout(G).unwrap()).stream_rows(Stream::Tactile).is_none());
    // Per segment: T0 reads only itself, the tactile futures also read V0.
    assert_eq!(m.segment_keys(Segment::T0), vec![3..4]);
    assert_eq!(m.segment_keys(Segment::TFuture), vec![0..1, 3..6]);
    assert_eq!(m.segment_keys(Segment::V0), vec![0..1]);
}

#[test]
fn names_parse_and_print() {
    for v in Variant::ALL {
        assert_eq!(v.to_string().parse::<Variant>().unwrap(), v);
    }
    for m in VideoMode::ALL {
        assert_eq!(m.to_string().parse::<VideoMode>().unwrap(), m);
    }
    let err = "agt2".parse::<Variant>().unwrap_err().to_string();
    assert!(err.contains("`agt2`") && err.contains("attn_vt"), "{err}");
    assert!(Variant::Agt.layout(Geometry { tactile_horizon: 0, ..G }).is_err());
    assert!(Variant::FastWam.layout(Geometry { tactile_horizon: 0, ..G }).is_ok());
}

#[test]
fn burn_mask_is_the_inverse() {
    let layout = Variant::Agt.layout(G).unwrap();
    let m = Variant::Agt.visibility(&layout);
    let device = burn::tensor::Device::flex();
    let t = agt_mask::attention_mask(m.as_slice(), m.len(), m.len(), &device);
    assert_eq!(t.dims(), [1, 1, 8, 8]);
    let blocked: Vec<bool> = t.into_data().try_to_vec::<bool>().unwrap();
    assert!(blocked.iter().zip(m.as_slice()).all(|(b, r)| *b != *r));
}
