//! Equivariance of every tensor-product mode and of the linear map under random rotations
//! (and the inversion), through the public `assert_equivariant` helper; and the helper's own
//! ability to reject a non-equivariant map.

use edf_equivariant::Irreps;
use edf_equivariant::equivariance::{
    EquivarianceCheck, EquivarianceError, Slot, assert_equivariant, check_equivariant, gaussian,
};
use edf_equivariant::linear::Linear;
use edf_equivariant::sh::{ShNormalization, SphericalHarmonics};
use edf_equivariant::tp::{ConnectionMode, PathSpec, TensorProductPlan, TpNormalization, Weights};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn randn(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| gaussian(rng)).collect()
}

fn check_tp(plan: &TensorProductPlan, per_sample: bool, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = 4;
    let wn = plan.weight_numel();
    let w = randn(&mut rng, if per_sample { n * wn } else { wn });
    let x1 = randn(&mut rng, n * plan.irreps_in1().dim());
    let x2 = randn(&mut rng, n * plan.irreps_in2().dim());
    let dout = plan.irreps_out().dim();
    let report = assert_equivariant(
        |x: &[Vec<f64>]| {
            let mut out = vec![0.0; n * dout];
            let ws = if per_sample {
                Weights::PerSample(&w[..])
            } else {
                Weights::Shared(&w[..])
            };
            plan.forward(&x[0], &x[1], ws, &mut out).unwrap();
            vec![out]
        },
        &[
            (Slot::Features(plan.irreps_in1().clone()), x1),
            (Slot::Features(plan.irreps_in2().clone()), x2),
        ],
        &[Slot::Features(plan.irreps_out().clone())],
        &EquivarianceCheck {
            rotations: 4,
            ..Default::default()
        },
        &mut rng,
    );
    assert!(report.max_error < 1e-12, "{report:?}");
}

#[test]
fn every_tensor_product_mode_is_equivariant() {
    let in1: Irreps = "3x0e+2x1o+2x2e+1x3o+1x4e".parse().unwrap();
    let in2: Irreps = "1x0e+1x1o+1x2e".parse().unwrap();
    let out: Irreps = "2x0e+2x0o+2x1o+2x1e+2x2e+1x3o+1x4e".parse().unwrap();
    let norm = TpNormalization::default();
    let fc = TensorProductPlan::fully_connected(&in1, &in2, &out, norm);
    check_tp(&fc, false, 1);
    check_tp(&fc, true, 2);
    let dw = TensorProductPlan::depthwise(&in1, &in2, |ir| ir.l() <= 4, norm);
    check_tp(&dw, true, 3);
    let sorted = dw.permute_output(&dw.irreps_out().sort_even_first().p);
    check_tp(&sorted, false, 4);
    let specs = [
        PathSpec {
            has_weight: false,
            ..PathSpec::weighted(1, 1, 0, ConnectionMode::Uvu)
        },
        PathSpec::weighted(2, 2, 1, ConnectionMode::Uvu),
    ];
    let unweighted =
        TensorProductPlan::new(&in1, &in2, &"2x1e+2x2e".parse().unwrap(), &specs, norm).unwrap();
    check_tp(&unweighted, false, 5);
}

#[test]
fn linear_map_is_equivariant() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let lin = Linear::new(
        &"4x0e+3x1o+2x2e+2x0e".parse().unwrap(),
        &"3x0e+2x1o+2x2e".parse().unwrap(),
        true,
    );
    let n = 5;
    let (w, b) = (
        randn(&mut rng, lin.weight_numel()),
        randn(&mut rng, lin.bias_numel()),
    );
    let x = randn(&mut rng, n * lin.irreps_in().dim());
    let dout = lin.irreps_out().dim();
    assert_equivariant(
        |x: &[Vec<f64>]| {
            let mut out = vec![0.0; n * dout];
            lin.forward(&x[0], &w, &b, &mut out).unwrap();
            vec![out]
        },
        &[(Slot::Features(lin.irreps_in().clone()), x)],
        &[Slot::Features(lin.irreps_out().clone())],
        &EquivarianceCheck::default(),
        &mut rng,
    );
}

#[test]
fn harmonics_of_edge_vectors_are_equivariant_and_translation_invariant() {
    // Positions in, SH of the difference vector out, in f32 with the f32 default tolerance.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let sh = SphericalHarmonics::new(4, ShNormalization::Component, true);
    let pos: Vec<f32> = (0..12).map(|_| gaussian(&mut rng) as f32).collect();
    assert_equivariant(
        |x: &[Vec<f32>]| {
            let p = &x[0];
            let v: Vec<[f32; 3]> = (0..3)
                .map(|i| {
                    [
                        p[3 * i + 3] - p[3 * i],
                        p[3 * i + 4] - p[3 * i + 1],
                        p[3 * i + 5] - p[3 * i + 2],
                    ]
                })
                .collect();
            let mut out = vec![0.0; v.len() * sh.dim()];
            sh.eval_batch(&v, &mut out, Default::default()).unwrap();
            vec![out]
        },
        &[(Slot::Positions, pos)],
        &[Slot::Features(sh.irreps())],
        &EquivarianceCheck::default(),
        &mut rng,
    );
}

#[test]
fn helper_rejects_a_map_that_is_not_equivariant() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    // Declaring the SH l = 2 block as 1o+1x2e... wrong: treat a vector as three scalars.
    let x = randn(&mut rng, 6);
    let err = check_equivariant(
        |x: &[Vec<f64>]| vec![x[0].clone()],
        &[(Slot::Features("1x1o".parse().unwrap()), x.clone())],
        &[Slot::Features("3x0e".parse().unwrap())],
        &EquivarianceCheck::default(),
        &mut rng,
    )
    .unwrap_err();
    assert!(
        matches!(err, EquivarianceError::NotEquivariant { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("not equivariant"));
    // Wrong parity is caught by the inversion.
    let err = check_equivariant(
        |x: &[Vec<f64>]| vec![x[0].clone()],
        &[(Slot::Features("2x1o".parse().unwrap()), x.clone())],
        &[Slot::Features("2x1e".parse().unwrap())],
        &EquivarianceCheck::default(),
        &mut rng,
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            EquivarianceError::NotEquivariant {
                inversion: true,
                ..
            }
        ),
        "{err}"
    );
    let err = check_equivariant(
        |x: &[Vec<f64>]| vec![x[0].clone()],
        &[(Slot::Features("2x1o".parse().unwrap()), x[..5].to_vec())],
        &[Slot::Features("2x1o".parse().unwrap())],
        &EquivarianceCheck::default(),
        &mut rng,
    )
    .unwrap_err();
    assert!(
        matches!(err, EquivarianceError::BadLength { which: "input", .. }),
        "{err}"
    );
}
