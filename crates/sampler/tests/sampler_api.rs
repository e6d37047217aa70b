//! Configuration, the update rule, determinism, trajectories, the cascade and ranking.

mod common;

use common::{kernel_m, pose};
use edf_lie::{Se3, Se3Kernel, Twist};
use edf_sampler::closed_form::{Component, DiffusedMixture};
use edf_sampler::{
    ConfigError, EnergyField, FieldError, InitialPoses, Piece, RankConfig, RankError, SampleError,
    Sampler, SamplerConfig, SchedulePreset, ScoreField, StageSchedule, StepCoefficients,
    TranslationPrior, first_order_update, rank_by_energy, rank_energies,
};
use nalgebra::{Vector3, Vector6};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn one_stage(pieces: Vec<Piece>) -> SamplerConfig {
    SamplerConfig::new(vec![StageSchedule::new("only", pieces)])
}

/// A field returning one constant score and logging every call.
struct ConstField {
    kernel: Se3Kernel,
    score: Twist,
    calls: Vec<(f64, Vec<Se3>)>,
}

impl ConstField {
    fn new(kernel: Se3Kernel, score: Twist) -> Self {
        Self {
            kernel,
            score,
            calls: Vec::new(),
        }
    }
}

impl ScoreField for ConstField {
    fn kernel(&self) -> Se3Kernel {
        self.kernel
    }
    fn score(&mut self, poses: &[Se3], t: f64, out: &mut [Twist]) -> Result<(), FieldError> {
        self.calls.push((t, poses.to_vec()));
        out.fill(self.score);
        Ok(())
    }
}

// ---------------------------------------------------------------- presets and configuration

#[test]
fn presets_match_the_reference_step_counts_and_validate() {
    let expected = [
        (SchedulePreset::RealServer, 900, 0.3),
        (SchedulePreset::RealMugNotebook, 650, 0.3),
        (SchedulePreset::RealBowlNotebook, 750, 0.3),
        (SchedulePreset::RealBottleNotebook, 500, 0.3),
        (SchedulePreset::Simulation, 1000, 0.8),
    ];
    assert_eq!(expected.len(), SchedulePreset::ALL.len());
    for (preset, steps, z) in expected {
        let cfg = SamplerConfig::preset(preset);
        cfg.validate().expect("presets validate");
        assert_eq!(cfg.total_steps(), steps, "{preset:?}");
        assert_eq!(cfg.stages.len(), 2);
        assert_eq!((cfg.k1, cfg.k2), (0.5, 1.0));
        assert_eq!(
            cfg.initial,
            InitialPoses::Fixed {
                pose: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, z]
            }
        );
        // The real-robot schedules end with a noise-free refinement; simulation does not.
        let last = *cfg.stages[1].pieces.last().unwrap();
        let refines = last.temperature == 0.0 && last.t_max == last.t_min;
        assert_eq!(refines, preset != SchedulePreset::Simulation, "{preset:?}");
    }
    let server = SamplerConfig::preset(SchedulePreset::RealServer);
    assert_eq!(
        server.stages[1].pieces[2],
        Piece::refinement(0.012, 100, 0.01)
    );
    assert_eq!(
        server.stages[0].pieces[0],
        Piece::new(1.0, 0.15, 200, 0.04, 1.0)
    );
}

#[test]
fn configs_round_trip_through_json() {
    for preset in SchedulePreset::ALL {
        let mut cfg = SamplerConfig::preset(preset);
        cfg.record_every = Some(5);
        let json = serde_json::to_string(&cfg).unwrap();
        let back: SamplerConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, cfg);
    }
    let mut cfg = SamplerConfig::preset(SchedulePreset::Simulation);
    cfg.initial = InitialPoses::Prior {
        centre: [0.0, 0.1, 0.5],
        translation: TranslationPrior::Gaussian {
            std: [0.1, 0.1, 0.05],
        },
    };
    let json = serde_json::to_string_pretty(&cfg).unwrap();
    assert!(json.contains("\"kind\": \"prior\"") && json.contains("\"kind\": \"gaussian\""));
    assert_eq!(serde_json::from_str::<SamplerConfig>(&json).unwrap(), cfg);
    let preset: SchedulePreset = serde_json::from_str("\"real_server\"").unwrap();
    assert_eq!(preset, SchedulePreset::RealServer);
}

fn field_of(err: ConfigError) -> String {
    match err {
        ConfigError::InvalidValue { field, .. }
        | ConfigError::InvalidCount { field, .. }
        | ConfigError::Empty { field, .. }
        | ConfigError::TimeGoesUp { field, .. }
        | ConfigError::InvalidPose { field, .. } => field,
    }
}

#[test]
fn validation_names_the_offending_field() {
    let good = Piece::new(1.0, 0.1, 10, 0.02, 1.0);
    let cases: Vec<(SamplerConfig, &str)> = vec![
        (SamplerConfig::new(vec![]), "stages"),
        (one_stage(vec![]), "stages[0].pieces"),
        (
            one_stage(vec![good, Piece::new(0.1, 0.2, 10, 0.02, 1.0)]),
            "stages[0].pieces[1].t_min",
        ),
        (
            one_stage(vec![good, Piece::new(0.2, 0.05, 10, 0.02, 1.0)]),
            "stages[0].pieces[1].t_max",
        ),
        (
            one_stage(vec![Piece::new(1.0, 0.0, 10, 0.02, 1.0)]),
            "stages[0].pieces[0].t_min",
        ),
        (
            one_stage(vec![Piece::new(f64::NAN, 0.1, 10, 0.02, 1.0)]),
            "stages[0].pieces[0].t_max",
        ),
        (
            one_stage(vec![Piece::new(1.0, 0.1, 0, 0.02, 1.0)]),
            "stages[0].pieces[0].steps",
        ),
        (
            one_stage(vec![Piece::new(1.0, 0.1, 10, -0.02, 1.0)]),
            "stages[0].pieces[0].dtau",
        ),
        (
            one_stage(vec![Piece::new(1.0, 0.1, 10, 0.02, f64::INFINITY)]),
            "stages[0].pieces[0].temperature",
        ),
        (
            one_stage(vec![Piece::new(1.0, 0.1, 10, 0.02, -1.0)]),
            "stages[0].pieces[0].temperature",
        ),
        (
            SamplerConfig {
                k1: f64::NAN,
                ..one_stage(vec![good])
            },
            "k1",
        ),
        (
            SamplerConfig {
                record_every: Some(0),
                ..one_stage(vec![good])
            },
            "record_every",
        ),
        (
            SamplerConfig {
                initial: InitialPoses::Fixed {
                    pose: [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                },
                ..one_stage(vec![good])
            },
            "initial.pose",
        ),
        (
            SamplerConfig {
                initial: InitialPoses::Prior {
                    centre: [0.0; 3],
                    translation: TranslationPrior::Box {
                        half_extents: [0.1, -0.1, 0.1],
                    },
                },
                ..one_stage(vec![good])
            },
            "initial.translation.half_extents[1]",
        ),
    ];
    for (cfg, field) in cases {
        let err = Sampler::new(cfg).expect_err(field);
        let msg = err.to_string();
        assert_eq!(field_of(err), field, "{msg}");
        assert!(msg.contains(field), "{msg}");
    }
    // Between stages t may jump back up, as in the reference notebooks.
    let two = SamplerConfig::new(vec![
        StageSchedule::new("low", vec![Piece::new(1.0, 0.05, 5, 0.04, 1.0)]),
        StageSchedule::new("high", vec![Piece::new(0.09, 0.03, 5, 0.02, 1.0)]),
    ]);
    Sampler::new(two).expect("a jump between stages is allowed");
}

#[test]
fn pieces_are_log_spaced_with_exact_ends() {
    let p = Piece::new(1.0, 0.15, 200, 0.04, 1.0);
    let t = p.times();
    assert_eq!(t.len(), 200);
    assert_eq!((t[0], t[199]), (1.0, 0.15));
    let ratio = t[1] / t[0];
    for w in t.windows(2) {
        assert!((w[1] / w[0] - ratio).abs() < 1e-12);
    }
    assert!((ratio - 0.15f64.powf(1.0 / 199.0)).abs() < 1e-14);
    assert_eq!(Piece::new(0.3, 0.1, 1, 0.1, 1.0).times(), vec![0.3]);
    assert_eq!(Piece::refinement(0.012, 3, 0.01).times(), vec![0.012; 3]);
}

// ---------------------------------------------------------------- the update

#[test]
fn step_coefficients_follow_the_reference_formulas() {
    let k = Se3Kernel::new(0.15, 2.5).unwrap();
    let piece = Piece::new(1.0, 0.1, 10, 0.04, 0.7);
    let t: f64 = 0.09;
    let c = StepCoefficients::new(&k, &piece, t, 0.5, 1.0);
    assert!((c.alpha_omega - 6.25 * 0.3 * 0.04).abs() < 1e-15);
    assert!((c.alpha_nu - 0.0225 * 0.3 * 0.04).abs() < 1e-15);
    assert!((c.temperature - 0.7 * 0.09).abs() < 1e-15);
    let s = Twist::new(Vector3::new(1.0, -2.0, 0.5), Vector3::new(3.0, 0.0, -1.0));
    let zw = Vector3::new(0.3, 0.1, -0.2);
    let zn = Vector3::new(-1.0, 0.4, 2.0);
    let d = c.displacement(&s, &zw, &zn);
    let want_w = s.omega * (c.alpha_omega / 2.0) + zw * (c.temperature * c.alpha_omega).sqrt();
    let want_n = s.nu * (c.alpha_nu / 2.0) + zn * (c.temperature * c.alpha_nu).sqrt();
    assert!((d.omega - want_w).norm() < 1e-15 && (d.nu - want_n).norm() < 1e-15);
    // With k1 = 0.5 the drift does not depend on t (docs/METHOD.md §2.7): (α/2)·ŝ/(L√t).
    let c2 = StepCoefficients::new(&k, &piece, 0.01, 0.5, 1.0);
    let drift = |c: &StepCoefficients, t: f64| c.alpha_nu / 2.0 / (0.15 * t.sqrt());
    assert!((drift(&c, t) - drift(&c2, 0.01)).abs() < 1e-15);
}

#[test]
fn first_order_update_is_the_reference_quaternion_step() {
    let g = pose([0.3, -0.2, 1.0], 2.2, [0.1, -0.3, 0.5]);
    let xi = Twist::new(
        Vector3::new(0.01, -0.02, 0.015),
        Vector3::new(0.003, 0.001, -0.002),
    );
    let out = first_order_update(&g, &xi);
    // By hand: q ⊗ (0, ω) = (−v·ω, w ω + v × ω).
    let [w, x, y, z] = g.rotation().quaternion();
    let v = Vector3::new(x, y, z);
    let o = xi.omega;
    let dq_w = -0.5 * v.dot(&o);
    let dq_v = 0.5 * (o * w + v.cross(&o));
    let q = [w + dq_w, x + dq_v.x, y + dq_v.y, z + dq_v.z];
    let n = q.iter().map(|a| a * a).sum::<f64>().sqrt();
    let got = out.rotation().quaternion();
    for i in 0..4 {
        assert!((got[i] - q[i] / n).abs() < 1e-15, "{got:?} vs {q:?}");
    }
    // Translation uses the rotation before the update.
    let dp = g.rotation().rotate(&xi.nu);
    assert!((out.translation() - (g.translation() + dp)).norm() < 1e-15);
    // It agrees with g · exp(ξ) to first order: the gap shrinks quadratically.
    let gap = |s: f64| {
        let x = xi.scale(s);
        let a = first_order_update(&g, &x);
        let b = g * Se3::exp(&x);
        (a.inverse() * b).log().to_rot_first().norm()
    };
    let (g1, g2) = (gap(1.0), gap(0.1));
    assert!(g1 < 1e-3 && (g1 / g2) > 80.0, "gaps {g1} {g2}");
}

#[test]
fn noise_free_step_is_the_drift() {
    let k = kernel_m();
    let s = Twist::new(Vector3::new(0.2, 0.0, -0.1), Vector3::new(1.0, 2.0, 3.0));
    let mut field = ConstField::new(k, s);
    let piece = Piece::refinement(0.04, 1, 0.02);
    let mut cfg = one_stage(vec![piece]);
    let start = pose([1.0, 0.0, 0.0], 0.3, [0.0, 0.0, 0.3]);
    cfg.initial = InitialPoses::Fixed {
        pose: start.to_vec7(),
    };
    let out = Sampler::new(cfg)
        .unwrap()
        .sample(&mut [&mut field as &mut dyn ScoreField], 3, &mut rng(0))
        .unwrap();
    let c = StepCoefficients::new(&k, &piece, 0.04, 0.5, 1.0);
    let want = first_order_update(
        &start,
        &c.displacement(&s, &Vector3::zeros(), &Vector3::zeros()),
    );
    for g in &out.poses {
        assert_eq!(g.to_vec7(), want.to_vec7());
    }
    assert_eq!(field.calls.len(), 1);
    assert_eq!(field.calls[0].0, 0.04);
}

// ---------------------------------------------------------------- determinism and threads

fn mixture() -> DiffusedMixture {
    DiffusedMixture::new(
        kernel_m(),
        vec![
            Component::new(0.4, pose([0.0, 0.0, 1.0], 0.5, [0.05, 0.0, 0.3])),
            Component::new(0.6, pose([1.0, 0.0, 0.0], 2.0, [-0.05, 0.0, 0.3])),
        ],
    )
    .unwrap()
}

fn noisy_config() -> SamplerConfig {
    let mut cfg = one_stage(vec![
        Piece::new(1.0, 0.05, 15, 0.05, 1.0),
        Piece::refinement(0.05, 3, 0.05),
    ]);
    cfg.initial = InitialPoses::Prior {
        centre: [0.0, 0.0, 0.3],
        translation: TranslationPrior::Gaussian {
            std: [0.1, 0.1, 0.1],
        },
    };
    cfg
}

fn run_in_pool(threads: usize, n: usize, seed: u64) -> Vec<[f64; 7]> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut field = mixture();
        Sampler::new(noisy_config())
            .unwrap()
            .sample(&mut [&mut field as &mut dyn ScoreField], n, &mut rng(seed))
            .unwrap()
            .poses
            .iter()
            .map(Se3::to_vec7)
            .collect()
    })
}

#[test]
fn results_depend_on_the_seed_only_not_on_threads() {
    let n = 300; // above the parallel threshold
    let a = run_in_pool(1, n, 42);
    assert_eq!(a, run_in_pool(3, n, 42));
    assert_eq!(a, run_in_pool(2, n, 42));
    assert_ne!(a, run_in_pool(2, n, 43));
    // Sample i's stream does not depend on the batch size.
    let small = run_in_pool(1, 10, 42);
    assert_eq!(&a[..10], &small[..]);
}

// ---------------------------------------------------------------- trajectories and cascade

#[test]
fn trajectory_records_every_kth_step_and_the_end() {
    let mut cfg = noisy_config();
    cfg.record_every = Some(7);
    let times = cfg.stages[0].times();
    assert_eq!(times.len(), 18);
    let mut field = mixture();
    let out = Sampler::new(cfg)
        .unwrap()
        .sample(&mut [&mut field as &mut dyn ScoreField], 4, &mut rng(1))
        .unwrap();
    let traj = out.trajectory.expect("recording on");
    let steps: Vec<usize> = traj.frames.iter().map(|f| f.step).collect();
    assert_eq!(steps, vec![0, 7, 14, 18]);
    assert_eq!(traj.frames[0].t, None);
    for f in &traj.frames[1..] {
        assert_eq!(f.t, Some(times[f.step - 1]));
        assert_eq!(f.poses.len(), 4);
    }
    assert_eq!(traj.frames.last().unwrap().poses, out.poses);
    assert_eq!(out.stats.steps, 18);
    assert!(out.stats.score_time <= out.stats.total_time);
}

#[test]
fn cascade_continues_from_the_last_poses_with_its_own_field() {
    let low = Se3Kernel::new(0.15, 2.5).unwrap();
    let high = Se3Kernel::new(0.15, 1.25).unwrap();
    let s1 = Twist::new(Vector3::new(0.1, 0.0, 0.0), Vector3::new(0.0, 0.5, 0.0));
    let s2 = Twist::new(Vector3::new(0.0, 0.0, -0.3), Vector3::new(1.0, 0.0, 0.0));
    let mut f1 = ConstField::new(low, s1);
    let mut f2 = ConstField::new(high, s2);
    let p1 = Piece::new(1.0, 0.15, 4, 0.04, 0.0);
    let p2 = Piece::new(0.09, 0.012, 3, 0.02, 0.0);
    let mut cfg = SamplerConfig::new(vec![
        StageSchedule::new("low_res", vec![p1]),
        StageSchedule::new("high_res", vec![p2]),
    ]);
    cfg.record_every = Some(1);
    let start = Se3::try_from_vec7(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3]).unwrap();
    let out = Sampler::new(cfg)
        .unwrap()
        .sample(
            &mut [
                &mut f1 as &mut dyn ScoreField,
                &mut f2 as &mut dyn ScoreField,
            ],
            2,
            &mut rng(3),
        )
        .unwrap();
    let t1: Vec<f64> = f1.calls.iter().map(|c| c.0).collect();
    let t2: Vec<f64> = f2.calls.iter().map(|c| c.0).collect();
    assert_eq!(t1, p1.times());
    assert_eq!(t2, p2.times());
    // Replay by hand: each stage with its own kernel scales.
    let mut g = start;
    for (k, piece, s) in [(low, p1, s1), (high, p2, s2)] {
        for t in piece.times() {
            let c = StepCoefficients::new(&k, &piece, t, 0.5, 1.0);
            g = first_order_update(
                &g,
                &c.displacement(&s, &Vector3::zeros(), &Vector3::zeros()),
            );
        }
    }
    assert_eq!(out.poses[0].to_vec7(), g.to_vec7());
    // The high-res field first sees the low-res stage's final poses.
    let traj = out.trajectory.unwrap();
    assert_eq!(f2.calls[0].1, traj.frames[4].poses);
    assert_eq!(traj.frames[5].stage, 1);
}

#[test]
fn sampling_errors_are_reported() {
    let cfg = noisy_config();
    let sampler = Sampler::new(cfg).unwrap();
    let mut field = mixture();
    assert!(matches!(
        sampler.sample(&mut [], 3, &mut rng(0)),
        Err(SampleError::StageCount {
            stages: 1,
            fields: 0
        })
    ));
    assert!(matches!(
        sampler.sample(&mut [&mut field as &mut dyn ScoreField], 0, &mut rng(0)),
        Err(SampleError::NoSamples)
    ));

    struct Failing;
    impl ScoreField for Failing {
        fn kernel(&self) -> Se3Kernel {
            kernel_m()
        }
        fn score(&mut self, _: &[Se3], t: f64, out: &mut [Twist]) -> Result<(), FieldError> {
            if t < 0.5 {
                return Err("network exploded".into());
            }
            out.fill(Twist::zero());
            Ok(())
        }
    }
    let err = sampler
        .sample(&mut [&mut Failing as &mut dyn ScoreField], 2, &mut rng(0))
        .unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, SampleError::Field { stage: 0, .. }), "{msg}");
    assert!(
        msg.contains("network exploded") && msg.contains("\"only\""),
        "{msg}"
    );

    let mut nan = ConstField::new(
        kernel_m(),
        Twist::new(Vector3::new(f64::NAN, 0.0, 0.0), Vector3::zeros()),
    );
    let err = sampler
        .sample(&mut [&mut nan as &mut dyn ScoreField], 2, &mut rng(0))
        .unwrap_err();
    assert!(
        matches!(
            err,
            SampleError::NonFiniteScore {
                step: 0,
                sample: 0,
                ..
            }
        ),
        "{err}"
    );

    let bad = vec![Se3::from_translation(Vector3::new(f64::NAN, 0.0, 0.0))];
    assert!(matches!(
        sampler.sample_from(&mut [&mut field as &mut dyn ScoreField], bad, &mut rng(0)),
        Err(SampleError::NonFiniteInitialPose { index: 0 })
    ));
}

#[test]
fn sample_from_starts_at_the_given_poses() {
    let start = vec![pose([0.0, 1.0, 0.0], 1.0, [0.1, 0.2, 0.3]); 2];
    let mut field = ConstField::new(kernel_m(), Twist::zero());
    let out = Sampler::new(one_stage(vec![Piece::refinement(0.1, 2, 0.01)]))
        .unwrap()
        .sample_from(
            &mut [&mut field as &mut dyn ScoreField],
            start.clone(),
            &mut rng(0),
        )
        .unwrap();
    assert_eq!(field.calls[0].1, start);
    assert_eq!(out.poses, start);
}

// ---------------------------------------------------------------- ranking

#[test]
fn ranking_sorts_and_drops_both_ends() {
    let e = [5.0, -1.0, 3.0, 3.0, 0.5, 9.0, 2.0, -4.0];
    let all = rank_energies(&e, &RankConfig::keep_all()).unwrap();
    assert_eq!(all, vec![7, 1, 4, 6, 2, 3, 0, 5]);
    let kept = rank_energies(&e, &RankConfig::default()).unwrap();
    assert_eq!(kept, vec![4, 6, 2]);
    assert_eq!(
        rank_energies(&e, &RankConfig::bottle()).unwrap(),
        vec![4, 6, 2, 3]
    );
    let err = rank_energies(&e[..5], &RankConfig::default()).unwrap_err();
    assert!(matches!(
        err,
        RankError::TooFewSamples {
            samples: 5,
            drop_lowest: 2,
            drop_highest: 3
        }
    ));
    assert!(err.to_string().contains("at least 6"), "{err}");
    let mut bad = e;
    bad[3] = f64::NAN;
    assert!(matches!(
        rank_energies(&bad, &RankConfig::default()),
        Err(RankError::NonFiniteEnergy { index: 3, .. })
    ));
}

#[test]
fn ranking_with_a_closed_form_critic() {
    let mix = mixture();
    let mode = mix.components()[1].mean;
    // Poses at growing distance from the heavier mode: the energy −log p_t grows with it.
    let poses: Vec<Se3> = [0.02, 0.0, 0.05, 0.01, 0.08, 0.03, 0.04]
        .iter()
        .map(|d| {
            mode * Se3::exp(&Twist::from_rot_first(&Vector6::new(
                0.0, 0.0, *d, *d, 0.0, 0.0,
            )))
        })
        .collect();
    let mut critic = mix.energy_at(0.03).unwrap();
    let ranked = rank_by_energy(&poses, &mut critic, &RankConfig::default()).unwrap();
    let idx: Vec<usize> = ranked.iter().map(|r| r.index).collect();
    // Order by distance: 1 (0.0), 3, 0, 5, 6, 2, 4; drop two lowest, three highest.
    assert_eq!(idx, vec![0, 5]);
    assert!(ranked[0].energy < ranked[1].energy);
    assert_eq!(ranked[0].pose, poses[0]);

    struct Broken;
    impl EnergyField for Broken {
        fn energy(&mut self, _: &[Se3], _: &mut [f64]) -> Result<(), FieldError> {
            Err("critic offline".into())
        }
    }
    let err = rank_by_energy(&poses, &mut Broken, &RankConfig::default()).unwrap_err();
    assert!(err.to_string().contains("critic offline"));
    assert!(matches!(
        rank_by_energy(&poses[..3], &mut Broken, &RankConfig::default()),
        Err(RankError::TooFewSamples { samples: 3, .. })
    ));
}

// ---------------------------------------------------------------- properties

mod properties {
    use super::*;
    use proptest::prelude::*;

    fn vec3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-r..r, -r..r, -r..r).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    proptest! {
        /// The update keeps a unit quaternion with qw ≥ 0 and is `g · exp(ξ)` to first order.
        #[test]
        fn update_is_first_order_exp(
            axis in vec3(1.0), angle in 0.0..std::f64::consts::PI, p in vec3(1.0),
            omega in vec3(1.0), nu in vec3(1.0), scale in 1e-4..1e-2f64,
        ) {
            prop_assume!(axis.norm() > 1e-3);
            let g = pose([axis.x, axis.y, axis.z], angle, [p.x, p.y, p.z]);
            let xi = Twist::new(omega, nu).scale(scale);
            let out = first_order_update(&g, &xi);
            let q = out.rotation().quaternion();
            prop_assert!((q.iter().map(|a| a * a).sum::<f64>() - 1.0).abs() < 1e-12);
            prop_assert!(q[0] >= 0.0);
            let gap = (out.inverse() * (g * Se3::exp(&xi))).log().to_rot_first().norm();
            let size = xi.to_rot_first().norm();
            prop_assert!(gap <= 2.0 * size * size + 1e-14, "gap {} for |ξ| {}", gap, size);
        }

        /// Ranking keeps `n − drops` indices, sorted by energy, each input at most once.
        #[test]
        fn ranking_is_a_sorted_window(
            energies in proptest::collection::vec(-10.0..10.0f64, 6..40),
            lo in 0usize..3, hi in 0usize..3,
        ) {
            let cfg = RankConfig { drop_lowest: lo, drop_highest: hi };
            let kept = rank_energies(&energies, &cfg).unwrap();
            prop_assert_eq!(kept.len(), energies.len() - lo - hi);
            for w in kept.windows(2) {
                prop_assert!(energies[w[0]] <= energies[w[1]]);
            }
            let mut sorted = energies.clone();
            sorted.sort_by(f64::total_cmp);
            prop_assert_eq!(energies[kept[0]], sorted[lo]);
            let mut uniq = kept.clone();
            uniq.sort_unstable();
            uniq.dedup();
            prop_assert_eq!(uniq.len(), kept.len());
        }
    }
}

// ---------------------------------------------------------------- initial-pose policies

#[test]
fn prior_draws_have_the_configured_moments() {
    let n = 20_000;
    let mut r = rng(77);
    let gaussian = InitialPoses::Prior {
        centre: [0.1, -0.2, 0.5],
        translation: TranslationPrior::Gaussian {
            std: [0.1, 0.2, 0.05],
        },
    };
    let draws: Vec<Se3> = (0..n).map(|_| gaussian.draw(&mut r)).collect();
    let (mean, std) = common::translation_moments(&draws);
    for (i, (c, s)) in [(0.1, 0.1), (-0.2, 0.2), (0.5, 0.05)].iter().enumerate() {
        assert!(
            (mean[i] - c).abs() < 4.0 * s / (n as f64).sqrt(),
            "axis {i}: {}",
            mean[i]
        );
        assert!((std[i] / s - 1.0).abs() < 0.03, "axis {i}: {}", std[i]);
    }
    // Haar rotations: E[angle] = π/2 + 2/π.
    let angle = draws.iter().map(|g| g.rotation().angle()).sum::<f64>() / n as f64;
    let haar = std::f64::consts::FRAC_PI_2 + 2.0 / std::f64::consts::PI;
    assert!((angle - haar).abs() < 0.01, "mean angle {angle} vs {haar}");

    let boxed = InitialPoses::Prior {
        centre: [0.0, 0.0, 0.3],
        translation: TranslationPrior::Box {
            half_extents: [0.2, 0.1, 0.0],
        },
    };
    let draws: Vec<Se3> = (0..n).map(|_| boxed.draw(&mut r)).collect();
    assert!(draws.iter().all(|g| {
        let p = g.translation();
        p.x.abs() <= 0.2 && p.y.abs() <= 0.1 && p.z == 0.3
    }));
    let (_, std) = common::translation_moments(&draws);
    assert!(
        (std.x / (0.2 / 3f64.sqrt()) - 1.0).abs() < 0.03,
        "{}",
        std.x
    );

    let fixed = InitialPoses::reference_sim();
    let before = r.clone();
    assert_eq!(
        fixed.draw(&mut r).to_vec7(),
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.8]
    );
    assert_eq!(r, before, "a fixed pose consumes no randomness");
}
