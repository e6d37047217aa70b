//! Spherical harmonics l ≤ 3 (component, normalized input) on 100 000 random vectors, the
//! workload of e3nn's `sh_lmax3_100k_fwd` / `sh_lmax3_100k_fwd_bwd` anchors
//! (`fixtures/oracle` companion `perf_anchors.md`), on a 2-thread rayon pool.
//!
//! Run: `cargo bench -p edf-equivariant --no-default-features --bench sh`.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use edf_equivariant::Parallelism;
use edf_equivariant::equivariance::gaussian;
use edf_equivariant::real::Real;
use edf_equivariant::sh::{ShNormalization, SphericalHarmonics};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

const N: usize = 100_000;

fn vectors<T: Real>() -> Vec<[T; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    (0..N)
        .map(|_| [0; 3].map(|_: i32| T::from_f64(gaussian(&mut rng))))
        .collect()
}

fn bench_dtype<T: Real>(c: &mut Criterion, name: &str) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("rayon pool");
    let sh = SphericalHarmonics::new(3, ShNormalization::Component, true);
    let v = vectors::<T>();
    let mut out = vec![T::ZERO; N * sh.dim()];
    let ones = vec![T::ONE; N * sh.dim()];
    let mut grad = vec![[T::ZERO; 3]; N];
    let mut g = c.benchmark_group(format!("sh_lmax3_100k_{name}"));
    g.sample_size(30);
    g.bench_function(BenchmarkId::new("fwd", "2 threads"), |b| {
        b.iter(|| {
            pool.install(|| {
                sh.eval_batch(black_box(&v), &mut out, Parallelism::Rayon)
                    .unwrap()
            })
        })
    });
    g.bench_function(BenchmarkId::new("fwd_alloc", "2 threads"), |b| {
        b.iter(|| {
            pool.install(|| {
                let mut fresh = vec![T::ZERO; N * sh.dim()];
                sh.eval_batch(black_box(&v), &mut fresh, Parallelism::Rayon)
                    .unwrap();
                fresh
            })
        })
    });
    g.bench_function(BenchmarkId::new("fwd", "1 thread"), |b| {
        b.iter(|| {
            sh.eval_batch(black_box(&v), &mut out, Parallelism::Sequential)
                .unwrap()
        })
    });
    g.bench_function(BenchmarkId::new("fwd_bwd", "2 threads"), |b| {
        b.iter(|| {
            pool.install(|| {
                sh.eval_batch(black_box(&v), &mut out, Parallelism::Rayon)
                    .unwrap();
                sh.backward_batch(&v, &ones, &mut grad, Parallelism::Rayon)
                    .unwrap();
            })
        })
    });
    // Load-independent companions: on-CPU time of the calling thread (Linux schedstat), one
    // thread, so a loaded shared machine does not inflate them.
    if thread_cpu_ns().is_some() {
        g.bench_function(BenchmarkId::new("fwd_cpu_time", "1 thread"), |b| {
            b.iter_custom(|iters| {
                on_cpu(iters, || {
                    sh.eval_batch(black_box(&v), &mut out, Parallelism::Sequential)
                        .unwrap()
                })
            })
        });
        g.bench_function(BenchmarkId::new("fwd_bwd_cpu_time", "1 thread"), |b| {
            b.iter_custom(|iters| {
                on_cpu(iters, || {
                    sh.eval_batch(black_box(&v), &mut out, Parallelism::Sequential)
                        .unwrap();
                    sh.backward_batch(&v, &ones, &mut grad, Parallelism::Sequential)
                        .unwrap();
                })
            })
        });
    }
    g.finish();
}

/// Nanoseconds this thread has spent on a CPU (`/proc/thread-self/schedstat`, Linux only).
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn on_cpu(iters: u64, mut f: impl FnMut()) -> std::time::Duration {
    let t0 = thread_cpu_ns().expect("schedstat");
    for _ in 0..iters {
        f();
    }
    std::time::Duration::from_nanos(thread_cpu_ns().expect("schedstat") - t0)
}

fn benches(c: &mut Criterion) {
    bench_dtype::<f32>(c, "f32");
    bench_dtype::<f64>(c, "f64");
}

criterion_group!(sh_benches, benches);
criterion_main!(sh_benches);
