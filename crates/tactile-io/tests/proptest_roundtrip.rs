//! Property: any valid payload values (subnormals, -0.0, extremes included) survive a write and
//! read bit for bit, and the sample stream preserves per-stream order.

use std::io::Cursor;

use proptest::prelude::*;
use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeReader, EpisodeWriter, Sample, WriterConfig};
use tactile_io::payload::{EpisodeOutcome, GRID_LEN, NodeField, SensorReading, Side, Wrench};
use tactile_io::schema::Stream;

fn finite_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        any::<f32>().prop_filter("finite", |v| v.is_finite()),
        Just(-0.0f32),
        Just(f32::MIN_POSITIVE / 4.0),
        Just(f32::MAX),
        Just(f32::MIN),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn tactile_values_round_trip_bitwise(
        vals in proptest::collection::vec(finite_f32(), 64),
        wrench in proptest::array::uniform6(finite_f32()),
        n_frames in 1u32..5,
    ) {
        let demo = DemoConfig { n_frames, camera_wh: (4, 4), tactile_wh: (4, 6), ..DemoConfig::tiny() };
        let mut w = EpisodeWriter::new(Cursor::new(Vec::new()), "p.mcap", demo.meta(), &WriterConfig::default()).unwrap();
        let mut expected = Vec::new();
        for f in demo.frames() {
            let field: Vec<f32> = (0..GRID_LEN).map(|i| vals[(i + f.index as usize) % vals.len()]).collect();
            let reading = SensorReading {
                image: f.tactile.sensor(Side::Left).image.clone(),
                force: NodeField::new("force", field.clone()).unwrap(),
                flow: NodeField::new("flow", field.iter().rev().copied().collect()).unwrap(),
                wrench: Wrench::new(wrench).unwrap(),
            };
            w.write_tactile(Side::Left, f.time, &reading).unwrap();
            expected.push(reading);
        }
        let bytes = w.finish(&EpisodeOutcome::default()).unwrap().into_inner();
        let reader = EpisodeReader::from_bytes("p.mcap", bytes).unwrap();
        let mut got = Vec::new();
        let mut image = None;
        for s in reader.samples() {
            match s.unwrap() {
                (Stream::TactileImage(Side::Left), _, Sample::Image(i)) => image = Some(i),
                (Stream::TactileField(Side::Left), _, Sample::Field { force, flow, wrench }) => {
                    got.push(SensorReading { image: image.take().unwrap(), force, flow, wrench })
                }
                other => panic!("unexpected sample {:?}", other.0),
            }
        }
        prop_assert_eq!(got.len(), expected.len());
        for (a, b) in got.iter().zip(&expected) {
            let bits = |r: &SensorReading| -> Vec<u32> {
                r.force.as_slice().iter().chain(r.flow.as_slice()).chain(&r.wrench.values()).map(|v| v.to_bits()).collect()
            };
            prop_assert_eq!(bits(a), bits(b));
            prop_assert_eq!(&a.image, &b.image);
        }
    }
}
