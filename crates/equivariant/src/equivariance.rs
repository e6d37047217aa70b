//! A reusable equivariance check (in the spirit of e3nn's `assert_equivariant`) for the
//! layers and models built on this crate, usable from any crate's tests.
//!
//! A function `f` maps a list of input slots to a list of output slots. Each slot is either
//! **features** with given irreps (`n × irreps.dim()` row-major, transformed by the
//! block-diagonal `D(R)`, times the parity `p` under inversion) or **positions** (`n × 3`,
//! transformed as `x ↦ R x + t`, or `−R x + t` with inversion). The check draws group
//! elements, evaluates `f(g·x)` and `g·f(x)` and compares them:
//!
//! ```text
//! error = max_i |f(g·x)_i − (g·f(x))_i| / max(1, max_i |(g·f(x))_i|)
//! ```
//!
//! so the tolerance is relative for large outputs and absolute below 1. Defaults per dtype:
//! [`Real::EQUIVARIANCE_TOL`] (`1e-3` for `f32`, `1e-9` for `f64`).
//!
//! ```
//! use edf_equivariant::equivariance::{EquivarianceCheck, Slot, assert_equivariant};
//! use edf_equivariant::sh::{ShNormalization, SphericalHarmonics};
//! use rand::SeedableRng;
//!
//! let sh = SphericalHarmonics::new(3, ShNormalization::Component, true);
//! let vectors: Vec<f64> = vec![0.3, -0.2, 0.9, 1.0, 0.5, -0.4];
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
//! assert_equivariant(
//!     |inputs: &[Vec<f64>]| {
//!         let v: Vec<[f64; 3]> = inputs[0].chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
//!         let mut out = vec![0.0; v.len() * sh.dim()];
//!         sh.eval_batch(&v, &mut out, Default::default()).unwrap();
//!         vec![out]
//!     },
//!     &[(Slot::Features("1x1o".parse().unwrap()), vectors)],
//!     &[Slot::Features(sh.irreps())],
//!     &EquivarianceCheck::default(),
//!     &mut rng,
//! );
//! ```

use nalgebra::{DMatrix, Matrix3, Vector3};
use rand::Rng;

use crate::irreps::Irreps;
use crate::real::Real;
use crate::wigner::{quaternion_to_matrix, wigner_d};

/// How a slot of inputs or outputs transforms.
#[derive(Clone, Debug, PartialEq)]
pub enum Slot {
    /// Features with these irreps, `n × dim` row-major.
    Features(Irreps),
    /// Points, `n × 3` row-major: rotated and translated.
    Positions,
}

/// A group element of E(3) used by the check: `x ↦ s·R x + t` with `s = −1` under inversion.
#[derive(Clone, Debug, PartialEq)]
pub struct Transform {
    /// Proper rotation.
    pub rotation: Matrix3<f64>,
    /// Whether the inversion `−I` is composed with the rotation (features pick up `p`).
    pub inversion: bool,
    /// Translation (acts on positions only).
    pub translation: Vector3<f64>,
}

/// Settings of an equivariance check.
#[derive(Clone, Debug, PartialEq)]
pub struct EquivarianceCheck {
    /// Number of random rotations to try.
    pub rotations: usize,
    /// Also try each rotation composed with the inversion (checks parities).
    pub inversion: bool,
    /// Also translate positions (by a random vector of this scale; 0 disables).
    pub translation_scale: f64,
    /// Tolerance on the error above; `None` uses the dtype default.
    pub tolerance: Option<f64>,
}

impl Default for EquivarianceCheck {
    /// Three rotations, with inversion, translations of scale 1, dtype-default tolerance.
    fn default() -> Self {
        Self {
            rotations: 3,
            inversion: true,
            translation_scale: 1.0,
            tolerance: None,
        }
    }
}

/// The worst error a passing check saw.
#[derive(Clone, Debug, PartialEq)]
pub struct EquivarianceReport {
    /// Largest error over all transforms and output slots.
    pub max_error: f64,
    /// The tolerance it was compared with.
    pub tolerance: f64,
    /// Number of transforms tried.
    pub transforms: usize,
}

/// Why an equivariance check failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EquivarianceError {
    /// `f(g·x)` and `g·f(x)` differ by more than the tolerance.
    #[error(
        "not equivariant: output slot {slot}, entry {index}: error {error:e} > tolerance {tolerance:e} \
         (transform {transform}: inversion = {inversion}, rotation = {rotation:?})"
    )]
    NotEquivariant {
        /// Index of the transform tried.
        transform: usize,
        /// Whether it included the inversion.
        inversion: bool,
        /// Its rotation, row-major.
        rotation: [f64; 9],
        /// Output slot.
        slot: usize,
        /// Flat index of the worst entry in that slot.
        index: usize,
        /// The error.
        error: f64,
        /// The tolerance.
        tolerance: f64,
    },
    /// An input or output buffer does not fit its slot.
    #[error("{which} slot {slot}: length {len} is not a multiple of the slot dimension {dim}")]
    BadLength {
        /// `"input"` or `"output"`.
        which: &'static str,
        /// Slot index.
        slot: usize,
        /// Buffer length.
        len: usize,
        /// Slot dimension.
        dim: usize,
    },
    /// `f` returned a different number of outputs than declared.
    #[error("f returned {got} outputs, {expected} output slots were declared")]
    OutputCount {
        /// Declared.
        expected: usize,
        /// Returned.
        got: usize,
    },
}

/// A Haar-random rotation matrix (uniform unit quaternion from four Gaussians).
pub fn random_rotation(rng: &mut impl Rng) -> Matrix3<f64> {
    loop {
        let q = [gaussian(rng), gaussian(rng), gaussian(rng), gaussian(rng)];
        let n2: f64 = q.iter().map(|x| x * x).sum();
        if n2 > 1e-12 {
            return quaternion_to_matrix(q);
        }
    }
}

/// A standard normal sample (Box–Muller).
pub fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Applies `g` to a slot's buffer (in place).
pub fn transform_slot<T: Real>(slot: &Slot, g: &Transform, data: &mut [T]) {
    match slot {
        Slot::Positions => {
            let s = if g.inversion { -1.0 } else { 1.0 };
            for p in data.chunks_exact_mut(3) {
                let v = Vector3::new(p[0].to_f64(), p[1].to_f64(), p[2].to_f64());
                let w = g.rotation * v * s + g.translation;
                for k in 0..3 {
                    p[k] = T::from_f64(w[k]);
                }
            }
        }
        Slot::Features(irreps) => {
            let dim = irreps.dim();
            if dim == 0 {
                return;
            }
            let blocks: Vec<(usize, DMatrix<f64>)> = irreps
                .iter()
                .map(|b| {
                    let sign = if g.inversion {
                        f64::from(b.ir.p())
                    } else {
                        1.0
                    };
                    (b.mul, wigner_d(b.ir.l(), &g.rotation) * sign)
                })
                .collect();
            let mut buf = Vec::new();
            for row in data.chunks_exact_mut(dim) {
                let mut off = 0;
                for (mul, d) in &blocks {
                    let k = d.nrows();
                    for _ in 0..*mul {
                        buf.clear();
                        buf.extend(row[off..off + k].iter().map(|x| x.to_f64()));
                        for i in 0..k {
                            let mut acc = 0.0;
                            for j in 0..k {
                                acc += d[(i, j)] * buf[j];
                            }
                            row[off + i] = T::from_f64(acc);
                        }
                        off += k;
                    }
                }
            }
        }
    }
}

fn slot_dim(slot: &Slot) -> usize {
    match slot {
        Slot::Positions => 3,
        Slot::Features(ir) => ir.dim(),
    }
}

/// Checks `f(g·x) = g·f(x)` for the given transforms. `inputs` pairs each input slot with its
/// data; `outputs` declares how each returned buffer transforms.
pub fn check_equivariant_with<T: Real, F>(
    mut f: F,
    inputs: &[(Slot, Vec<T>)],
    outputs: &[Slot],
    transforms: &[Transform],
    tolerance: f64,
) -> Result<EquivarianceReport, EquivarianceError>
where
    F: FnMut(&[Vec<T>]) -> Vec<Vec<T>>,
{
    for (i, (slot, data)) in inputs.iter().enumerate() {
        let dim = slot_dim(slot);
        if dim > 0 && data.len() % dim != 0 {
            return Err(EquivarianceError::BadLength {
                which: "input",
                slot: i,
                len: data.len(),
                dim,
            });
        }
    }
    let x: Vec<Vec<T>> = inputs.iter().map(|(_, d)| d.clone()).collect();
    let fx = f(&x);
    if fx.len() != outputs.len() {
        return Err(EquivarianceError::OutputCount {
            expected: outputs.len(),
            got: fx.len(),
        });
    }
    for (i, (slot, data)) in outputs.iter().zip(&fx).enumerate() {
        let dim = slot_dim(slot);
        if dim > 0 && data.len() % dim != 0 {
            return Err(EquivarianceError::BadLength {
                which: "output",
                slot: i,
                len: data.len(),
                dim,
            });
        }
    }
    let mut max_error: f64 = 0.0;
    for (ti, g) in transforms.iter().enumerate() {
        let gx: Vec<Vec<T>> = inputs
            .iter()
            .map(|(slot, d)| {
                let mut d = d.clone();
                transform_slot(slot, g, &mut d);
                d
            })
            .collect();
        let fgx = f(&gx);
        if fgx.len() != outputs.len() {
            return Err(EquivarianceError::OutputCount {
                expected: outputs.len(),
                got: fgx.len(),
            });
        }
        for (si, ((slot, a), b)) in outputs.iter().zip(&fgx).zip(&fx).enumerate() {
            let mut gfx = b.clone();
            transform_slot(slot, g, &mut gfx);
            if a.len() != gfx.len() {
                return Err(EquivarianceError::BadLength {
                    which: "output",
                    slot: si,
                    len: a.len(),
                    dim: gfx.len(),
                });
            }
            let scale = gfx.iter().fold(1.0_f64, |m, v| m.max(v.to_f64().abs()));
            let (mut worst, mut at) = (0.0_f64, 0);
            for (i, (p, q)) in a.iter().zip(&gfx).enumerate() {
                let e = (p.to_f64() - q.to_f64()).abs() / scale;
                // NaN counts as a failure.
                if e > worst || e.is_nan() {
                    worst = if e.is_nan() { f64::INFINITY } else { e };
                    at = i;
                }
            }
            if worst > tolerance {
                let r = &g.rotation;
                return Err(EquivarianceError::NotEquivariant {
                    transform: ti,
                    inversion: g.inversion,
                    rotation: std::array::from_fn(|k| r[(k / 3, k % 3)]),
                    slot: si,
                    index: at,
                    error: worst,
                    tolerance,
                });
            }
            max_error = max_error.max(worst);
        }
    }
    Ok(EquivarianceReport {
        max_error,
        tolerance,
        transforms: transforms.len(),
    })
}

/// Draws the transforms of `check` (random rotations, optionally composed with the
/// inversion, random translations) and runs [`check_equivariant_with`].
pub fn check_equivariant<T: Real, F>(
    f: F,
    inputs: &[(Slot, Vec<T>)],
    outputs: &[Slot],
    check: &EquivarianceCheck,
    rng: &mut impl Rng,
) -> Result<EquivarianceReport, EquivarianceError>
where
    F: FnMut(&[Vec<T>]) -> Vec<Vec<T>>,
{
    let mut transforms = Vec::new();
    for _ in 0..check.rotations {
        let rotation = random_rotation(rng);
        let s = check.translation_scale;
        let translation = Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng)) * s;
        transforms.push(Transform {
            rotation,
            inversion: false,
            translation,
        });
        if check.inversion {
            transforms.push(Transform {
                rotation,
                inversion: true,
                translation,
            });
        }
    }
    let tol = check.tolerance.unwrap_or(T::EQUIVARIANCE_TOL);
    check_equivariant_with(f, inputs, outputs, &transforms, tol)
}

/// [`check_equivariant`] that panics with the error's message (for tests).
///
/// # Panics
/// When the check fails or the buffers do not fit their slots.
pub fn assert_equivariant<T: Real, F>(
    f: F,
    inputs: &[(Slot, Vec<T>)],
    outputs: &[Slot],
    check: &EquivarianceCheck,
    rng: &mut impl Rng,
) -> EquivarianceReport
where
    F: FnMut(&[Vec<T>]) -> Vec<Vec<T>>,
{
    check_equivariant(f, inputs, outputs, check, rng)
        .unwrap_or_else(|e| panic!("assert_equivariant: {e}"))
}
