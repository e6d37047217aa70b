//! The sampler's own cost per Langevin step per sample.
//!
//! `overhead/*` uses a field that only writes zeros, so the time is the sampler's (noise
//! draws, coefficients, the quaternion–translation update, bookkeeping). `mixture/*` uses the
//! closed-form two-mode [`DiffusedMixture`] for scale. Each iteration runs 100 noisy steps;
//! divide the median by `100 · n` for the per-step-per-sample figure.
//!
//! `cargo bench -p edf-sampler --bench sampler`

// `criterion_group!` expands to an undocumented public function.
#![allow(missing_docs)]

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use edf_lie::{Se3, Se3Kernel, So3, Twist};
use edf_sampler::closed_form::{Component, DiffusedMixture};
use edf_sampler::{FieldError, Piece, Sampler, SamplerConfig, ScoreField, StageSchedule};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const STEPS: usize = 100;

/// A score field that costs (almost) nothing: zero score.
struct ZeroField(Se3Kernel);

impl ScoreField for ZeroField {
    fn kernel(&self) -> Se3Kernel {
        self.0
    }
    fn score(&mut self, _poses: &[Se3], _t: f64, out: &mut [Twist]) -> Result<(), FieldError> {
        out.fill(Twist::zero());
        Ok(())
    }
}

fn sampler() -> Sampler {
    Sampler::new(SamplerConfig::new(vec![StageSchedule::new(
        "bench",
        vec![Piece::new(1.0, 0.01, STEPS, 0.02, 1.0)],
    )]))
    .expect("valid config")
}

fn bench(c: &mut Criterion) {
    let kernel = Se3Kernel::new(0.15, 2.5).expect("valid kernel");
    let sampler = sampler();
    let mut group = c.benchmark_group("sampler_100_steps");
    for n in [20usize, 1000] {
        group.throughput(Throughput::Elements((n * STEPS) as u64));
        group.bench_with_input(BenchmarkId::new("overhead", n), &n, |b, &n| {
            let mut field = ZeroField(kernel);
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            b.iter(|| {
                sampler
                    .sample(&mut [&mut field as &mut dyn ScoreField], n, &mut rng)
                    .expect("sampling")
            })
        });
        group.bench_with_input(BenchmarkId::new("mixture", n), &n, |b, &n| {
            let mut field = DiffusedMixture::new(
                kernel,
                vec![
                    Component::new(0.3, Se3::new(So3::identity(), Vector3::new(0.1, 0.0, 0.3))),
                    Component::new(
                        0.7,
                        Se3::new(
                            So3::exp(&Vector3::new(0.0, 0.0, 1.5)),
                            Vector3::new(-0.1, 0.0, 0.3),
                        ),
                    ),
                ],
            )
            .expect("valid mixture");
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            b.iter(|| {
                sampler
                    .sample(&mut [&mut field as &mut dyn ScoreField], n, &mut rng)
                    .expect("sampling")
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
