//! Criterion benches of the hot edf-lie operations (single thread).
//!
//! `cargo bench -p edf-lie --bench lie`

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use edf_lie::{Igso3, Se3, Se3Kernel, So3, Twist};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn rotations(n: usize, eps: f64) -> Vec<So3> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let s = Igso3::new(eps).unwrap().sampler();
    (0..n).map(|_| s.sample(&mut rng)).collect()
}

fn bench_igso3(c: &mut Criterion) {
    let n = 1000;
    let mut group = c.benchmark_group("igso3");
    group.throughput(Throughput::Elements(n as u64));
    for eps in [0.01, 0.5] {
        let d = Igso3::new(eps).unwrap();
        let rs = rotations(n, eps);
        group.bench_function(format!("score/eps={eps}"), |b| {
            b.iter(|| {
                let mut acc = Vector3::zeros();
                for r in &rs {
                    acc += d.score(black_box(r));
                }
                acc
            })
        });
        group.bench_function(format!("log_density/eps={eps}"), |b| {
            b.iter(|| {
                rs.iter()
                    .map(|r| d.log_density_at(black_box(r)))
                    .sum::<f64>()
            })
        });
        let s = d.sampler();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        group.bench_function(format!("sample/eps={eps}"), |b| {
            b.iter(|| {
                let mut acc = 0.0;
                for _ in 0..n {
                    acc += s.sample(&mut rng).angle();
                }
                acc
            })
        });
    }
    group.finish();
    c.bench_function("igso3/sampler_table", |b| {
        b.iter(|| Igso3::new(black_box(0.02)).unwrap().sampler())
    });
}

fn bench_se3(c: &mut Criterion) {
    let n = 1000;
    let rs = rotations(n, 0.5);
    let poses: Vec<Se3> = rs
        .iter()
        .enumerate()
        .map(|(i, r)| Se3::new(*r, Vector3::new(i as f64 * 1e-3, 0.1, -0.2)))
        .collect();
    let mut group = c.benchmark_group("se3");
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function("compose", |b| {
        b.iter(|| {
            let mut acc = Se3::identity();
            for g in &poses {
                acc = acc * *black_box(g);
            }
            acc
        })
    });
    group.bench_function("log", |b| {
        b.iter(|| {
            poses
                .iter()
                .map(|g| black_box(g).log().omega.x)
                .sum::<f64>()
        })
    });
    let xi = Twist::new(Vector3::new(0.1, 0.2, 0.3), Vector3::new(0.01, 0.02, 0.03));
    group.bench_function("exp", |b| {
        b.iter(|| {
            (0..n)
                .map(|_| Se3::exp(black_box(&xi)).to_vec7()[0])
                .sum::<f64>()
        })
    });
    let k = Se3Kernel::new(15.0, 2.5).unwrap().at(0.02).unwrap();
    let deltas: Vec<Se3> = {
        let s = k.sampler();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        (0..n).map(|_| s.sample(&mut rng)).collect()
    };
    let x = Vector3::new(0.0, 1.0, 10.0);
    group.bench_function("kernel_target_score", |b| {
        b.iter(|| {
            deltas
                .iter()
                .map(|d| k.target_score(black_box(d), &x).nu.x)
                .sum::<f64>()
        })
    });
    group.finish();
}

criterion_group!(benches, bench_igso3, bench_se3);
criterion_main!(benches);
