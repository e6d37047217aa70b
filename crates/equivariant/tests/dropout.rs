//! Training-time dropout (`nn::dropout`): the identity outside a scope and inside `no_grad`,
//! masks deterministic by seed and draw order, the equivariant mask shared by the `2l + 1`
//! components (exact equivariance for a fixed mask, and a per-component mask as the control that
//! breaks it), unbiasedness over many masks, and gradients through the masks.

#![cfg(feature = "nn")]

mod common;

use common::{DEV, ir, randn, to_vec};
use std::panic::{AssertUnwindSafe, catch_unwind};

use candle_core::{DType, Tensor, Var};
use candle_nn::VarBuilder;
use edf_equivariant::equivariance::{EquivarianceCheck, Slot, check_equivariant};
use edf_equivariant::nn::dropout::{Dropout, active, alpha_dropout, proj_dropout, with_dropout};
use edf_equivariant::nn::kernels::EdgeIndex;
use edf_equivariant::nn::{
    EdgeGraph, EquiformerBlock, EquiformerBlockConfig, FeedForward, GaussianRadialBasis,
    GraphAttention, GraphAttentionConfig, RadialBasisConfig, SeededVarMap, edge_geometry, no_grad,
};
use edf_equivariant::pointcloud::radius_graph;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const RADIUS: f64 = 0.7;

fn block_cfg() -> EquiformerBlockConfig {
    EquiformerBlockConfig {
        irreps_src: ir("8x0e+4x1o+4x2e"),
        irreps_dst: Some(ir("8x0e+4x1o+4x2e")),
        irreps_edge: ir("1x0e+1x1o+1x2e"),
        irreps_emb: ir("8x0e+4x1o+4x2e"),
        irreps_out: ir("6x0e+2x1o+2x2e"),
        fc_neurons: vec![8, 16],
        num_heads: 2,
        mlp_mid_mul: 2,
    }
}

/// A block, its radial basis, random points with a fixed edge list and node features.
struct Setup {
    vars: SeededVarMap,
    rbf: GaussianRadialBasis,
    block: EquiformerBlock,
    ga: GraphAttention,
    ffn: FeedForward,
    index: EdgeIndex,
    pos: Vec<[f64; 3]>,
    x: Tensor,
    dtype: DType,
}

impl Setup {
    fn new(dtype: DType, n: usize) -> Self {
        let vars = SeededVarMap::new(11);
        let vb: VarBuilder<'static> = vars.var_builder(dtype, &DEV);
        let rbf = GaussianRadialBasis::new(
            RadialBasisConfig {
                num_basis: 8,
                cutoff: RADIUS,
                offset: None,
                upper_cutoff: true,
            },
            vb.pp("rbf"),
        )
        .unwrap();
        let cfg = block_cfg();
        let block = EquiformerBlock::new(&cfg, vb.pp("block")).unwrap();
        let ga = GraphAttention::new(
            &GraphAttentionConfig {
                irreps_in: cfg.irreps_emb.clone(),
                irreps_edge: cfg.irreps_edge.clone(),
                irreps_out: ir("4x0e+2x1o+2x2e"),
                irreps_mid: None,
                fc_neurons: vec![8, 16],
                num_heads: 4,
            },
            vb.pp("ga"),
        )
        .unwrap();
        let ffn = FeedForward::new(
            &cfg.irreps_emb,
            &ir("16x0e+8x1o+8x2e"),
            &cfg.irreps_out,
            vb.pp("ffn"),
        )
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let pos = common::unit_cube_points(&mut rng, n);
        let edges = radius_graph(&pos, RADIUS, Some(12)).unwrap();
        let index = EdgeIndex::new(&edges, n, n).unwrap();
        assert!(index.n_edges() > 2 * n, "{} edges", index.n_edges());
        let x = randn(&mut rng, (n, cfg.irreps_src.dim()), dtype);
        Self {
            vars,
            rbf,
            block,
            ga,
            ffn,
            index,
            pos,
            x,
            dtype,
        }
    }

    /// The edge inputs of the fixed edge list at positions `pos` (so that a rotated input keeps
    /// the edge order, and with it the attention masks).
    fn graph(&self, pos: &[[f64; 3]]) -> EdgeGraph {
        let flat: Vec<f64> = pos.iter().flatten().copied().collect();
        let p = Tensor::from_vec(flat, (pos.len(), 3), &DEV)
            .unwrap()
            .to_dtype(self.dtype)
            .unwrap();
        let (len, sh) = edge_geometry(&p, &p, &self.index, 2).unwrap();
        EdgeGraph {
            index: self.index.clone(),
            attr: sh,
            scalars: self.rbf.forward(&len).unwrap(),
            logit_bias: None,
            post_weight: None,
        }
    }

    fn block_at(&self, x: &Tensor, pos: &[[f64; 3]]) -> Tensor {
        self.block.forward(x, Some(x), &self.graph(pos)).unwrap()
    }

    fn block_out(&self) -> Vec<f64> {
        to_vec(&self.block_at(&self.x, &self.pos))
    }

    fn ga_out(&self, g: &EdgeGraph) -> Vec<f64> {
        let gather = EdgeIndex::from_parts(
            g.index.src().to_vec(),
            (0..g.index.n_edges() as u32).collect(),
            self.pos.len(),
            g.index.n_edges(),
        )
        .unwrap();
        to_vec(&self.ga.forward(&self.x, &gather, g).unwrap())
    }
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn rates_are_validated() {
    assert!(Dropout::new(0.0, 0.0).is_ok());
    assert!(Dropout::new(0.1, 0.999).is_ok());
    for (a, p) in [
        (1.0, 0.0),
        (0.0, 1.0),
        (-0.1, 0.0),
        (0.0, f64::NAN),
        (2.0, 0.5),
    ] {
        let err = Dropout::new(a, p).unwrap_err().to_string();
        assert!(err.contains("not in [0, 1)"), "{err}");
    }
    let bad = Dropout {
        alpha: 0.5,
        proj: 1.5,
    };
    assert!(bad.validate().unwrap_err().to_string().contains("proj"));
    let panicked = catch_unwind(|| with_dropout(bad, 0, || ())).unwrap_err();
    let msg = panicked.downcast_ref::<String>().unwrap();
    assert!(
        msg.contains("with_dropout") && msg.contains("proj rate 1.5"),
        "{msg}"
    );
    assert_eq!(active(), None);
}

#[test]
fn identity_outside_the_scope_and_inside_no_grad() {
    let s = Setup::new(DType::F32, 12);
    let plain = s.block_out();
    // Active dropout changes the output (so the comparisons below can fail).
    let dropped = with_dropout(Dropout::REFERENCE, 1, || {
        assert_eq!(active(), Some(Dropout::REFERENCE));
        s.block_out()
    });
    assert_ne!(bits(&dropped), bits(&plain));
    // Zero rates, and after the scope: bit-identical to no scope at all.
    let zero = Dropout::new(0.0, 0.0).unwrap();
    assert_eq!(bits(&with_dropout(zero, 1, || s.block_out())), bits(&plain));
    assert_eq!(active(), None);
    assert_eq!(bits(&s.block_out()), bits(&plain));
    // Inside no_grad, whichever scope is inside the other: the no_grad output.
    let inference = no_grad(|| s.block_out());
    let inner = with_dropout(Dropout::REFERENCE, 1, || {
        no_grad(|| {
            assert_eq!(active(), None);
            s.block_out()
        })
    });
    let outer = no_grad(|| with_dropout(Dropout::REFERENCE, 1, || s.block_out()));
    assert_eq!(bits(&inner), bits(&inference));
    assert_eq!(bits(&outer), bits(&inference));
    // A panic inside the scope restores the previous state.
    let r = catch_unwind(AssertUnwindSafe(|| {
        with_dropout(Dropout::REFERENCE, 1, || {
            s.block_out();
            panic!("inside the scope");
        })
    }));
    assert!(r.is_err());
    assert_eq!(active(), None);
    assert_eq!(bits(&s.block_out()), bits(&plain));
    // On its own thread a scope is invisible to other threads.
    with_dropout(Dropout::REFERENCE, 1, || {
        std::thread::scope(|t| {
            t.spawn(|| assert_eq!(bits(&s.block_out()), bits(&plain)));
        });
    });
}

#[test]
fn masks_are_deterministic_by_seed_and_draw_order() {
    let s = Setup::new(DType::F32, 12);
    let cfg = Dropout::REFERENCE;
    let a = with_dropout(cfg, 5, || s.block_out());
    let b = with_dropout(cfg, 5, || s.block_out());
    let c = with_dropout(cfg, 6, || s.block_out());
    assert_eq!(bits(&a), bits(&b));
    assert_ne!(bits(&a), bits(&c));
    // Successive calls in one scope draw fresh masks, in program order.
    let (first, second) = with_dropout(cfg, 5, || (s.block_out(), s.block_out()));
    assert_eq!(bits(&first), bits(&a));
    assert_ne!(bits(&second), bits(&first));
    // A nested scope replaces the outer one; the outer generator resumes where it stopped.
    let nested = with_dropout(cfg, 5, || {
        let _ = s.block_out();
        let inner = with_dropout(Dropout::new(0.5, 0.5).unwrap(), 9, || s.block_out());
        let inner_again = with_dropout(Dropout::new(0.5, 0.5).unwrap(), 9, || s.block_out());
        assert_eq!(bits(&inner), bits(&inner_again));
        assert_ne!(bits(&inner), bits(&first));
        s.block_out()
    });
    assert_eq!(bits(&nested), bits(&second));
    // Each rate alone changes the output; the alpha mask is drawn first.
    let alpha_only = with_dropout(Dropout::new(0.3, 0.0).unwrap(), 5, || s.block_out());
    let proj_only = with_dropout(Dropout::new(0.0, 0.3).unwrap(), 5, || s.block_out());
    let plain = s.block_out();
    assert_ne!(bits(&alpha_only), bits(&plain));
    assert_ne!(bits(&proj_only), bits(&plain));
    assert_ne!(bits(&alpha_only), bits(&proj_only));
}

#[test]
fn masks_have_the_rate_and_the_scale() {
    let n = 200_000;
    let ones = Tensor::ones((n / 4, 4), DType::F32, &DEV).unwrap();
    let a = to_vec(&with_dropout(Dropout::new(0.1, 0.0).unwrap(), 3, || {
        alpha_dropout(&ones).unwrap()
    }));
    let keep = (1.0f32 / 0.9) as f64;
    assert!(a.iter().all(|&v| v == 0.0 || v == keep));
    let dropped = a.iter().filter(|&&v| v == 0.0).count() as f64 / n as f64;
    // Binomial standard deviation sqrt(0.09 / n) ≈ 6.7e-4.
    assert!((dropped - 0.1).abs() < 5e-3, "{dropped}");
    // Equivariant dropout: one draw per copy, the same value on its 2l + 1 components.
    let irreps = ir("3x0e+2x1o+2x2e");
    let rows = 20_000;
    let x = Tensor::ones((rows, irreps.dim()), DType::F64, &DEV).unwrap();
    let p = to_vec(&with_dropout(Dropout::new(0.0, 0.25).unwrap(), 4, || {
        proj_dropout(&x, &irreps).unwrap()
    }));
    let mut copies = Vec::new();
    for row in p.chunks(irreps.dim()) {
        let mut off = 0;
        for b in irreps.iter() {
            for _ in 0..b.mul {
                let c = &row[off..off + b.ir.dim()];
                assert!(c.iter().all(|&v| v == c[0]), "{c:?}");
                copies.push(c[0]);
                off += b.ir.dim();
            }
        }
    }
    assert_eq!(copies.len(), rows * irreps.num_irreps());
    assert!(copies.iter().all(|&v| v == 0.0 || v == 1.0 / 0.75));
    let dropped = copies.iter().filter(|&&v| v == 0.0).count() as f64 / copies.len() as f64;
    assert!((dropped - 0.25).abs() < 5e-3, "{dropped}");
    // Shape errors are reported, also outside a scope.
    let e = proj_dropout(&Tensor::ones((2, 5), DType::F32, &DEV).unwrap(), &irreps);
    assert!(e.unwrap_err().to_string().contains("proj_dropout"));
}

#[test]
fn equivariant_for_a_fixed_mask() {
    let s = Setup::new(DType::F64, 12);
    let n = s.pos.len();
    let irreps_in = block_cfg().irreps_src;
    let irreps_out = block_cfg().irreps_out;
    let dim = irreps_in.dim();
    let x = to_vec(&s.x);
    let pos: Vec<f64> = s.pos.iter().flatten().copied().collect();
    let check = EquivarianceCheck::default(); // f64: 1e-9
    let run = |seed: &dyn Fn() -> Option<u64>, per_component: bool| {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        check_equivariant(
            |inputs: &[Vec<f64>]| {
                let xt = Tensor::from_slice(&inputs[0], (n, dim), &DEV).unwrap();
                let p: Vec<[f64; 3]> = inputs[1].chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
                let f = || {
                    let y = s.block_at(&xt, &p);
                    // The control: an ordinary per-entry mask on the output.
                    if per_component {
                        alpha_dropout(&y).unwrap()
                    } else {
                        y
                    }
                };
                let y = match seed() {
                    Some(sd) => with_dropout(Dropout::new(0.3, 0.3).unwrap(), sd, f),
                    None => f(),
                };
                vec![to_vec(&y)]
            },
            &[
                (Slot::Features(irreps_in.clone()), x.clone()),
                (Slot::Positions, pos.clone()),
            ],
            &[Slot::Features(irreps_out.clone())],
            &check,
            &mut rng,
        )
    };
    // No dropout and a fixed mask: exactly equivariant (to f64 rounding).
    let report = run(&|| None, false).unwrap();
    assert!(
        report.transforms >= 6 && report.max_error < 1e-10,
        "{report:?}"
    );
    let report = run(&|| Some(21), false).unwrap();
    assert!(report.max_error < 1e-10, "{report:?}");
    // Controls: a per-component mask, or a different mask per call, breaks equivariance.
    assert!(run(&|| Some(21), true).is_err());
    let counter = std::cell::Cell::new(0u64);
    let fresh = || {
        counter.set(counter.get() + 1);
        Some(counter.get())
    };
    assert!(run(&fresh, false).is_err());
}

/// Per-entry mean and standard deviation of `k` samples.
fn moments(samples: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
    let k = samples.len() as f64;
    let d = samples[0].len();
    let mean: Vec<f64> = (0..d)
        .map(|i| samples.iter().map(|s| s[i]).sum::<f64>() / k)
        .collect();
    let sd = (0..d)
        .map(|i| {
            (samples
                .iter()
                .map(|s| (s[i] - mean[i]).powi(2))
                .sum::<f64>()
                / (k - 1.0))
                .sqrt()
        })
        .collect();
    (mean, sd)
}

/// `mean` within 6 standard errors of `want` everywhere (a per-entry false alarm rate of 2e-9,
/// while a missing `1/(1 − p)` scale is a bias of about 16 standard errors here), and the masks
/// did vary.
fn assert_unbiased(mean: &[f64], sd: &[f64], k: usize, want: &[f64], what: &str) {
    assert!(
        sd.iter().any(|&s| s > 1e-3),
        "{what}: the masks never varied"
    );
    for i in 0..want.len() {
        let tol = 6.0 * sd[i] / (k as f64).sqrt() + 1e-12;
        assert!(
            (mean[i] - want[i]).abs() <= tol,
            "{what} {i}: mean {} vs {} (tolerance {tol:e})",
            mean[i],
            want[i]
        );
    }
}

#[test]
fn the_mean_over_masks_is_the_inference_output() {
    let s = Setup::new(DType::F64, 10);
    let k = 3000;
    let cfg = Dropout::REFERENCE;
    // Attention: linear in the alpha mask and times the projection mask, so unbiased.
    let g = s.graph(&s.pos);
    let want = s.ga_out(&g);
    let samples: Vec<Vec<f64>> = (0..k as u64)
        .map(|seed| with_dropout(cfg, seed, || s.ga_out(&g)))
        .collect();
    let (mean, sd) = moments(&samples);
    assert_unbiased(&mean, &sd, k, &want, "attention");
    // With an edge post weight and a logit bias too.
    let e = g.index.n_edges();
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let g2 = EdgeGraph {
        logit_bias: Some(randn(&mut rng, (e, 1), DType::F64).squeeze(1).unwrap()),
        post_weight: Some(
            randn(&mut rng, (e, 1), DType::F64)
                .abs()
                .unwrap()
                .squeeze(1)
                .unwrap(),
        ),
        ..g.clone()
    };
    let want = s.ga_out(&g2);
    let samples: Vec<Vec<f64>> = (0..k as u64)
        .map(|seed| with_dropout(cfg, seed, || s.ga_out(&g2)))
        .collect();
    let (mean, sd) = moments(&samples);
    assert_unbiased(&mean, &sd, k, &want, "attention with edge weights");
    // Feed-forward network: the mask multiplies its output.
    let want = to_vec(&s.ffn.forward(&s.x).unwrap());
    let samples: Vec<Vec<f64>> = (0..k as u64)
        .map(|seed| with_dropout(cfg, seed, || to_vec(&s.ffn.forward(&s.x).unwrap())))
        .collect();
    let (mean, sd) = moments(&samples);
    assert_unbiased(&mean, &sd, k, &want, "feed-forward");
}

#[test]
fn gradients_flow_through_the_masks() {
    // The mask is the derivative of alpha dropout.
    let a = Var::from_tensor(&Tensor::ones(1000, DType::F64, &DEV).unwrap()).unwrap();
    let (y, grads) = with_dropout(Dropout::new(0.4, 0.0).unwrap(), 8, || {
        let y = alpha_dropout(&a).unwrap();
        let grads = y.sum_all().unwrap().backward().unwrap();
        (y, grads)
    });
    assert_eq!(to_vec(grads.get(&a).unwrap()), to_vec(&y));
    assert!(to_vec(&y).contains(&0.0));

    // A whole block: backward inside the scope matches central differences of the same masks.
    let s = Setup::new(DType::F64, 9);
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let cot = randn(&mut rng, (9, block_cfg().irreps_out.dim()), DType::F64);
    let cfg = Dropout::new(0.3, 0.3).unwrap();
    let seed = 16;
    let loss = |x: &Tensor| -> f64 {
        with_dropout(cfg, seed, || {
            (s.block_at(x, &s.pos) * &cot)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f64>()
                .unwrap()
        })
    };
    let v = Var::from_tensor(&s.x).unwrap();
    let grads = with_dropout(cfg, seed, || {
        (s.block_at(&v, &s.pos) * &cot)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap()
    });
    let gx = to_vec(grads.get(&v).unwrap());
    let plain = (s.block_at(&v, &s.pos) * &cot)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    assert_ne!(bits(&gx), bits(&to_vec(plain.get(&v).unwrap())));
    let xv = to_vec(&s.x);
    for idx in (0..xv.len()).step_by(5) {
        let mut p = xv.clone();
        p[idx] += 1e-6;
        let lp = loss(&Tensor::from_vec(p.clone(), s.x.shape(), &DEV).unwrap());
        p[idx] -= 2e-6;
        let lm = loss(&Tensor::from_vec(p, s.x.shape(), &DEV).unwrap());
        let fd = (lp - lm) / 2e-6;
        assert!(
            (fd - gx[idx]).abs() < 1e-5 * (1.0 + fd.abs()),
            "{idx}: {fd} vs {}",
            gx[idx]
        );
    }
    // The block's parameters receive gradients through the masked paths.
    let data = s.vars.varmap.data().lock().unwrap();
    let block: Vec<_> = data
        .iter()
        .filter(|(k, _)| k.starts_with("block."))
        .collect();
    let with_grad = block.iter().filter(|(_, v)| grads.get(v).is_some()).count();
    assert!(
        with_grad as f64 > 0.9 * block.len() as f64,
        "{with_grad}/{}",
        block.len()
    );
}
