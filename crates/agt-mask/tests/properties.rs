//! Invariants of every mask, on random layouts.

use agt_mask::{Geometry, Segment, Variant, VideoMode};
use proptest::prelude::*;

fn geometry() -> impl Strategy<Value = Geometry> {
    (1usize..5, 1usize..4, 1usize..6, 1usize..6).prop_map(|(f, p, h, a)| Geometry {
        video_frames: f,
        tokens_per_frame: p,
        tactile_horizon: h,
        action_horizon: a,
    })
}

fn mode() -> impl Strategy<Value = VideoMode> {
    prop::sample::select(VideoMode::ALL.to_vec())
}

proptest! {
    #[test]
    fn invariants(g in geometry(), mode in mode()) {
        for v in Variant::ALL {
            let layout = v.layout(g).unwrap();
            let m = v.visibility_with(&layout, mode);
            let seg = |i| layout.segment_of(i).unwrap();
            for i in 0..m.len() {
                prop_assert!(m.may_read(i, i), "{v}: token {i} cannot read itself");
                for j in 0..m.len() {
                    let (q, k) = (seg(i), seg(j));
                    if !m.may_read(i, j) { continue; }
                    // Tactile futures never read actions, in any variant.
                    prop_assert!(!(q == Segment::TFuture && k == Segment::A), "{v}: T1:H reads A");
                    // Nothing but actions reads actions.
                    prop_assert!(k != Segment::A || q == Segment::A, "{v}: {q:?} reads A");
                    if matches!(v, Variant::Agt) {
                        // Under AGT, actions never read future video or future tactile.
                        prop_assert!(!(q == Segment::A && matches!(k, Segment::VFuture | Segment::TFuture)));
                    }
                    if matches!(v, Variant::Agt | Variant::AttnAt) {
                        // Video never reads tactile or action.
                        prop_assert!(!(matches!(q, Segment::V0 | Segment::VFuture) && matches!(k, Segment::T0 | Segment::TFuture | Segment::A)));
                    }
                    if mode != VideoMode::Bidirectional {
                        // Anchors never read futures.
                        prop_assert!(!(q == Segment::V0 && k == Segment::VFuture));
                    }
                }
            }
        }
    }
}
