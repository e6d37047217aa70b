//! Property tests: arbitrary finite floats survive a dataset file bit for bit.

mod common;

use std::io::Cursor;
use std::path::Path;

use edf_data::{
    Dataset, DemoMeta, DemoStep, Demonstration, PointCloud, WriteOptions, decode_dataset,
    encode_dataset,
};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use proptest::prelude::*;

fn finite_f32() -> impl Strategy<Value = f32> {
    any::<u32>()
        .prop_map(f32::from_bits)
        .prop_filter("finite", |v| v.is_finite())
}

fn unit_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        Just(0.0f32),
        Just(-0.0f32),
        Just(1.0f32),
        (0u32..=0x3F80_0000).prop_map(f32::from_bits),
    ]
}

fn finite_f64() -> impl Strategy<Value = f64> {
    any::<u64>()
        .prop_map(f64::from_bits)
        .prop_filter("finite", |v| v.is_finite())
}

fn cloud() -> impl Strategy<Value = PointCloud> {
    prop::collection::vec(
        (
            (finite_f32(), finite_f32(), finite_f32()),
            (unit_f32(), unit_f32(), unit_f32()),
        ),
        1..40,
    )
    .prop_map(|pts| {
        let (p, c): (Vec<_>, Vec<_>) = pts
            .into_iter()
            .map(|((x, y, z), (r, g, b))| (Point3::new(x, y, z), [r, g, b]))
            .unzip();
        PointCloud::try_new(p, c, None).unwrap()
    })
}

fn pose() -> impl Strategy<Value = Isometry3<f64>> {
    (
        (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
        (finite_f64(), finite_f64(), finite_f64()),
    )
        .prop_filter_map(
            "non-degenerate quaternion",
            |((w, x, y, z), (tx, ty, tz))| {
                let q = Quaternion::new(w, x, y, z);
                (q.norm() > 1e-3).then(|| {
                    Isometry3::from_parts(
                        Translation3::new(tx, ty, tz),
                        UnitQuaternion::from_quaternion(q),
                    )
                })
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_values_round_trip(
        scene in cloud(),
        grasp in cloud(),
        poses in prop::collection::vec(pose(), 1..4),
        seed in any::<u64>(),
    ) {
        let step = DemoStep::try_new(scene, grasp, poses).unwrap();
        let meta = DemoMeta { seed, ..DemoMeta::default() };
        let d = Dataset {
            demos: vec![Demonstration { meta, pick: step.clone(), place: step }],
            ..Dataset::default()
        };
        let mut buf = Cursor::new(Vec::new());
        encode_dataset(&mut buf, &d, &WriteOptions::default()).unwrap();
        let back = decode_dataset(buf.get_ref(), Path::new("prop.mcap")).unwrap();
        prop_assert_eq!(common::bits(&back), common::bits(&d));
        prop_assert_eq!(back, d);
    }
}
