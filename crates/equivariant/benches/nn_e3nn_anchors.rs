//! The workloads of `shared/oracle/perf_anchors.py` (e3nn 0.6 CPU anchors), on our fused kernels
//! and layers, in f32:
//!
//! * `sh_lmax3_100k_{fwd,fwd_bwd}`: harmonics l ≤ 3 of 100 000 vectors (normalized inside),
//! * `fctp_shared_20k_*` / `fctp_per_edge_w_20k_*`: the fully connected TP
//!   `32x0e+16x1o+8x2e ⊗ 1x0e+1x1o+1x2e → 32x0e+16x1o+8x2e` (3456 weights, 11 paths),
//! * `radius_graph_2000`: our spatial-hash radius graph (e3nn's anchor is a brute-force cdist),
//! * `conv_2000pts_{fwd,fwd_bwd}`: the NequIP-style conv layer of the script on 2000 points with
//!   exactly 32 000 edges (radius chosen by bisection for mean degree 16, as the script does).
//!
//! * `conv_2000pts_fwd_bwd_composed_lin`: the same conv with the output linear map composed from
//!   candle ops (`EquivariantLinear::forward_composed`), the pre-fusion path, side by side;
//! * `layers_16k_{linear,gate,norm}_{fused,composed}_fwd_bwd`: the fused layer kernels against
//!   their candle-op compositions on 16 000 rows of the `cpu` preset's `16x0e+8x1e+4x2e`.
//!
//! Run with `RAYON_NUM_THREADS=2 cargo bench -p edf-equivariant --bench nn_e3nn_anchors`.
//! After the timings it prints the peak heap use of one conv forward+backward (a counting
//! global allocator wraps mimalloc, set up as the `edf` binary sets it: freed memory is kept
//! instead of being returned to the OS after 10 ms, so repeated calls do not fault their
//! buffers back in; `MIMALLOC_PURGE_DELAY` overrides it, as for `edf`).

// `criterion_group!` generates an undocumented public function.
#![allow(missing_docs)]

use candle_core::{DType, Device, Tensor, Var};
use criterion::{Criterion, criterion_group, criterion_main};
use edf_equivariant::irreps::Irreps;
use edf_equivariant::nn::kernels::{EdgeIndex, edge_spherical_harmonics};
use edf_equivariant::nn::{
    DepthwiseTp, EquivariantLayerNorm, EquivariantLinear, FullyConnectedTp, Gate, SeededVarMap,
    TpWeights, edge_geometry,
};
use edf_equivariant::pointcloud::radius_graph;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::alloc::{GlobalAlloc, Layout};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

/// Counts live heap bytes and their peak, on top of mimalloc.
struct Counting;

static MI: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay` in mimalloc's `mi_option_e` (v2 and v3), as in `edf`'s main.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Keeps freed memory (what `edf` does at start-up) unless `MIMALLOC_PURGE_DELAY` is set.
fn configure_allocator() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            // SAFETY: sets a plain integer option of the allocator, safe at any time.
            unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
        }
    });
}

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: defers to mimalloc; only adds relaxed counters.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        // SAFETY: same contract as `GlobalAlloc::alloc`.
        let p = unsafe { MI.alloc(l) };
        if !p.is_null() {
            let now = LIVE.fetch_add(l.size(), Ordering::Relaxed) + l.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    // `alloc_zeroed` and `realloc` go to mimalloc's own (which can skip zeroing fresh pages
    // and grow in place); the trait's defaults would memset and copy.
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        // SAFETY: same contract as `GlobalAlloc::alloc_zeroed`.
        let p = unsafe { MI.alloc_zeroed(l) };
        if !p.is_null() {
            let now = LIVE.fetch_add(l.size(), Ordering::Relaxed) + l.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: same contract as `GlobalAlloc::realloc`.
        let q = unsafe { MI.realloc(p, l, new_size) };
        if !q.is_null() {
            LIVE.fetch_sub(l.size(), Ordering::Relaxed);
            let now = LIVE.fetch_add(new_size, Ordering::Relaxed) + new_size;
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        q
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as `GlobalAlloc::dealloc`.
        unsafe { MI.dealloc(p, l) };
        LIVE.fetch_sub(l.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const DEV: Device = Device::Cpu;
const NODE: &str = "32x0e+16x1o+8x2e";
const SH: &str = "1x0e+1x1o+1x2e";

fn randn(rng: &mut impl Rng, shape: (usize, usize)) -> Tensor {
    // Uniform with unit variance is enough for timing.
    let v: Vec<f32> = (0..shape.0 * shape.1)
        .map(|_| (rng.random::<f32>() * 2.0 - 1.0) * 3f32.sqrt())
        .collect();
    Tensor::from_vec(v, shape, &DEV).unwrap()
}

fn bench_sh(c: &mut Criterion) {
    configure_allocator();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let x = randn(&mut rng, (100_000, 3));
    c.bench_function("sh_lmax3_100k_fwd", |b| {
        b.iter(|| edge_spherical_harmonics(&x, 3).unwrap())
    });
    let v = Var::from_tensor(&x).unwrap();
    c.bench_function("sh_lmax3_100k_fwd_bwd", |b| {
        b.iter(|| {
            edge_spherical_harmonics(&v, 3)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap()
        })
    });
}

fn bench_fctp(c: &mut Criterion) {
    configure_allocator();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let n = 20_000;
    let node: Irreps = NODE.parse().unwrap();
    let sh: Irreps = SH.parse().unwrap();
    let x1 = randn(&mut rng, (n, node.dim()));
    let x2 = edge_spherical_harmonics(&randn(&mut rng, (n, 3)), 2).unwrap();
    let idx = EdgeIndex::identity(n);
    let vm = SeededVarMap::new(0);
    let vb = vm.var_builder(DType::F32, &DEV);
    let tp = FullyConnectedTp::new(&node, &sh, &node, TpWeights::Shared, vb.pp("s")).unwrap();
    assert_eq!(tp.weight_numel(), 3456);
    c.bench_function("fctp_shared_20k_fwd", |b| {
        b.iter(|| tp.forward(&x1, &x2, None, &idx).unwrap())
    });
    let v1 = Var::from_tensor(&x1).unwrap();
    let v2 = Var::from_tensor(&x2).unwrap();
    c.bench_function("fctp_shared_20k_fwd_bwd", |b| {
        b.iter(|| {
            tp.forward(&v1, &v2, None, &idx)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap()
        })
    });
    let tpe = FullyConnectedTp::new(&node, &sh, &node, TpWeights::PerEdge, vb.pp("e")).unwrap();
    let w = randn(&mut rng, (n, tpe.weight_numel()));
    c.bench_function("fctp_per_edge_w_20k_fwd", |b| {
        b.iter(|| tpe.forward(&x1, &x2, Some(&w), &idx).unwrap())
    });
    let vw = Var::from_tensor(&w).unwrap();
    c.bench_function("fctp_per_edge_w_20k_fwd_bwd", |b| {
        b.iter(|| {
            tpe.forward(&v1, &v2, Some(&vw), &idx)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap()
        })
    });
}

/// Radius giving exactly `target · n` directed edges (bisection, as `pick_radius`).
fn pick_radius(pos: &[[f64; 3]], target: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        let e = radius_graph(pos, mid, None).unwrap().len() as f64;
        if e / (pos.len() as f64) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

/// e3nn's `soft_one_hot_linspace(x, 0, r, n, 'smooth_finite', cutoff=True)`.
fn smooth_finite(len: &Tensor, r: f64, n: usize) -> Tensor {
    let step = r / (n + 1) as f64;
    let centres: Vec<f32> = (1..=n).map(|i| (i as f64 * step) as f32).collect();
    let centres = Tensor::from_vec(centres, (1, n), &DEV).unwrap();
    let diff = (len.unsqueeze(1).unwrap().broadcast_sub(&centres).unwrap() / step).unwrap();
    let sus = |x: &Tensor| -> Tensor {
        // soft_unit_step(x) = exp(−1/x) for x > 0, else 0.
        let xp = (x.relu().unwrap() + 1e-30).unwrap();
        xp.recip().unwrap().neg().unwrap().exp().unwrap()
    };
    let a = sus(&(diff.clone() + 1.0).unwrap());
    let b = sus(&diff.affine(-1.0, 1.0).unwrap());
    ((a * b).unwrap() * (1.14136 * std::f64::consts::E.powi(2))).unwrap()
}

struct Conv {
    w1: Tensor,
    w2: Tensor,
    tp: DepthwiseTp,
    lin: EquivariantLinear,
    c_silu: f64,
}

impl Conv {
    fn forward(&self, h: &Tensor, pos: &Tensor, idx: &EdgeIndex, r: f64) -> Tensor {
        self.forward_with(h, pos, idx, r, false)
    }

    fn forward_with(
        &self,
        h: &Tensor,
        pos: &Tensor,
        idx: &EdgeIndex,
        r: f64,
        composed_lin: bool,
    ) -> Tensor {
        let (len, sh) = edge_geometry(pos, pos, idx, 2).unwrap();
        let emb = (smooth_finite(&len, r, 10) * 10f64.sqrt()).unwrap();
        // FullyConnectedNet([10, 32, 192], silu): no biases, 1/√fan_in, normalized SiLU.
        let hid = (emb.matmul(&self.w1).unwrap() / 10f64.sqrt()).unwrap();
        let hid = (candle_nn::ops::silu(&hid).unwrap() * self.c_silu).unwrap();
        let w = (hid.matmul(&self.w2).unwrap() / 32f64.sqrt()).unwrap();
        let agg = self.tp.forward(h, &sh, Some(&w), idx).unwrap();
        let agg = (agg / 4.0).unwrap();
        if composed_lin {
            self.lin.forward_composed(&agg).unwrap()
        } else {
            self.lin.forward(&agg).unwrap()
        }
    }
}

fn conv_setup() -> (Conv, Tensor, Tensor, EdgeIndex, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let pos: Vec<[f64; 3]> = (0..2000)
        .map(|_| [rng.random(), rng.random(), rng.random()])
        .collect();
    let r = pick_radius(&pos, 16.0);
    let edges = radius_graph(&pos, r, None).unwrap();
    assert_eq!(edges.len(), 32_000);
    let idx = EdgeIndex::new(&edges, 2000, 2000).unwrap();
    let node: Irreps = NODE.parse().unwrap();
    let sh: Irreps = SH.parse().unwrap();
    let vm = SeededVarMap::new(3);
    let vb = vm.var_builder(DType::F32, &DEV);
    let tp = DepthwiseTp::new(&node, &sh, &node, TpWeights::PerEdge, vb.pp("tp")).unwrap();
    assert_eq!(tp.weight_numel(), 192);
    let lin = EquivariantLinear::new(tp.irreps_out(), &node, false, vb.pp("lin")).unwrap();
    let w1 = Var::from_tensor(&randn(&mut rng, (10, 32)))
        .unwrap()
        .as_tensor()
        .clone();
    let w2 = Var::from_tensor(&randn(&mut rng, (32, 192)))
        .unwrap()
        .as_tensor()
        .clone();
    let n_params = w1.elem_count() + w2.elem_count() + lin.weight_numel();
    assert_eq!(n_params, 9920, "same parameter count as the script's Conv");
    let conv = Conv {
        w1,
        w2,
        tp,
        lin,
        c_silu: edf_equivariant::nn::activation::second_moment_normalizer(|x| {
            x / (1.0 + (-x).exp())
        }),
    };
    let flat: Vec<f32> = pos.iter().flatten().map(|&v| v as f32).collect();
    let pos_t = Tensor::from_vec(flat, (2000, 3), &DEV).unwrap();
    let h = randn(&mut rng, (2000, node.dim()));
    (conv, h, pos_t, idx, r)
}

fn bench_conv(c: &mut Criterion) {
    configure_allocator();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let pos: Vec<[f64; 3]> = (0..2000)
        .map(|_| [rng.random(), rng.random(), rng.random()])
        .collect();
    let r = pick_radius(&pos, 16.0);
    c.bench_function("radius_graph_2000", |b| {
        b.iter(|| radius_graph(&pos, r, None).unwrap())
    });
    let (conv, h, pos_t, idx, r) = conv_setup();
    c.bench_function("conv_2000pts_fwd", |b| {
        b.iter(|| conv.forward(&h, &pos_t, &idx, r))
    });
    let hv = Var::from_tensor(&h).unwrap();
    let fb = || {
        conv.forward(&hv, &pos_t, &idx, r)
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap()
    };
    c.bench_function("conv_2000pts_fwd_bwd", |b| b.iter(fb));
    c.bench_function("conv_2000pts_fwd_bwd_composed_lin", |b| {
        b.iter(|| {
            conv.forward_with(&hv, &pos_t, &idx, r, true)
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap()
        })
    });
    // Peak heap of one forward+backward, above what was live before it.
    let base = LIVE.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let g = fb();
    let peak = PEAK.load(Ordering::Relaxed) - base;
    drop(g);
    println!(
        "conv_2000pts_fwd_bwd peak heap above baseline: {:.1} MB",
        peak as f64 / 1e6
    );
}

/// Forward + backward of `f` on a leaf `x`, the loss `Σ y²`.
fn fwd_bwd(x: &Var, f: impl Fn(&Tensor) -> Tensor) {
    f(x.as_tensor())
        .sqr()
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
}

fn bench_layers(c: &mut Criterion) {
    configure_allocator();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let n = 16_000;
    let feat: Irreps = "16x0e+8x1e+4x2e".parse().unwrap();
    let vm = SeededVarMap::new(5);
    let vb = vm.var_builder(DType::F32, &DEV);
    let gate = Gate::new(
        &"16x0e".parse().unwrap(),
        &"12x0e".parse().unwrap(),
        &"8x1e+4x2e".parse().unwrap(),
    )
    .unwrap();
    let lin = EquivariantLinear::new(&feat, &gate.irreps_in(), true, vb.pp("lin")).unwrap();
    let norm = EquivariantLayerNorm::new(&feat, vb.pp("norm")).unwrap();
    let x = Var::from_tensor(&randn(&mut rng, (n, feat.dim()))).unwrap();
    let xg = Var::from_tensor(&randn(&mut rng, (n, gate.irreps_in().dim()))).unwrap();
    c.bench_function("layers_16k_linear_fused_fwd_bwd", |b| {
        b.iter(|| fwd_bwd(&x, |t| lin.forward(t).unwrap()))
    });
    c.bench_function("layers_16k_linear_composed_fwd_bwd", |b| {
        b.iter(|| fwd_bwd(&x, |t| lin.forward_composed(t).unwrap()))
    });
    c.bench_function("layers_16k_gate_fused_fwd_bwd", |b| {
        b.iter(|| fwd_bwd(&xg, |t| gate.forward(t).unwrap()))
    });
    c.bench_function("layers_16k_gate_composed_fwd_bwd", |b| {
        b.iter(|| fwd_bwd(&xg, |t| gate.forward_composed(t).unwrap()))
    });
    c.bench_function("layers_16k_norm_fused_fwd_bwd", |b| {
        b.iter(|| fwd_bwd(&x, |t| norm.forward(t).unwrap()))
    });
    c.bench_function("layers_16k_norm_composed_fwd_bwd", |b| {
        b.iter(|| fwd_bwd(&x, |t| norm.forward_composed(t).unwrap()))
    });
}

criterion_group! {
    name = anchors;
    config = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    targets = bench_sh, bench_fctp, bench_conv, bench_layers
}
criterion_main!(anchors);
