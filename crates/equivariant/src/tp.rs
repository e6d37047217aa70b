//! Tensor-product plans (explicit lists of paths, e3nn's `TensorProduct` instructions) and
//! their reference evaluation: forward, and gradients with respect to both inputs and the
//! weights, with shared or per-sample weights.
//!
//! # Formula
//!
//! For a path `(i1, i2, i_out, mode)` with `a` the `x1` block (`mul1 × (2l1+1)`), `b` the
//! `x2` block (`mul2 × (2l2+1)`), `C = wigner_3j(l1, l2, l_out)` ([`crate::cg`]) and path
//! weight `pw`:
//!
//! ```text
//! uvw:  out[w,k] += pw · Σ_{u,v,i,j} W[u,v,w] C[i,j,k] a[u,i] b[v,j]     W: (mul1, mul2, mul_out)
//! uvu:  out[u,k] += pw · Σ_{v,i,j}   W[u,v]   C[i,j,k] a[u,i] b[v,j]     W: (mul1, mul2)
//! ```
//!
//! (an unweighted `uvu` path uses `W = 1`). The weights are one flat vector: the paths'
//! row-major `W` concatenated in path order ([`Path::weight_offset`]); per-sample weights are
//! `n` such rows.
//!
//! # Normalization (e3nn, all input variances 1)
//!
//! `pw = sqrt(α / x · extra)`, with `α = 2l_out+1` (`component`), `(2l1+1)(2l2+1)` (`norm`)
//! or `1` (`none`); `x = Σ_{paths into i_out} n_el` (`element`), `n_el · #paths into i_out`
//! (`path`) or `1` (`none`); `n_el = mul1·mul2` for `uvw`, `mul2` for `uvu`; `extra` is the
//! instruction's own multiplier (1 by default).
//!
//! ```
//! use edf_equivariant::tp::{TensorProductPlan, TpNormalization, Weights};
//! let plan = TensorProductPlan::fully_connected(
//!     &"2x0e+1x1o".parse().unwrap(),
//!     &"1x0e+1x1o".parse().unwrap(),
//!     &"1x0e+1x1o".parse().unwrap(),
//!     TpNormalization::default(),
//! );
//! assert_eq!(plan.paths().len(), 4);
//! let w = vec![0.5; plan.weight_numel()];
//! let (x1, x2) = (vec![1.0; 5], vec![1.0, 0.0, 0.0, 1.0]);
//! let mut out = vec![0.0; 4];
//! plan.forward(&x1, &x2, Weights::Shared(&w), &mut out).unwrap();
//! ```

use std::fmt;
use std::sync::Arc;

use crate::cg::{CgTensor, wigner_3j};
use crate::error::{ShapeError, check_len};
use crate::irreps::{Irrep, Irreps};
use crate::real::Real;

/// How the channels of a path connect (e3nn's `connection_mode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ConnectionMode {
    /// Fully connected: every `(u, v)` pair feeds every output channel `w` (`W[u,v,w]`).
    Uvw,
    /// Depthwise in the first input: output channel `u` gets `Σ_v W[u,v] a_u ⊗ b_v`;
    /// `mul_out = mul1`.
    Uvu,
}

impl fmt::Display for ConnectionMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ConnectionMode::Uvw => "uvw",
            ConnectionMode::Uvu => "uvu",
        })
    }
}

/// e3nn's `irrep_normalization`: the numerator `α` of the path weight.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum IrrepNormalization {
    /// `α = 2l_out + 1` (e3nn's default): outputs of unit-variance inputs have unit
    /// component variance.
    #[default]
    Component,
    /// `α = (2l1+1)(2l2+1)`.
    Norm,
    /// `α = 1`.
    None,
}

/// e3nn's `path_normalization`: the denominator `x` of the path weight.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum PathNormalization {
    /// `x = Σ over the paths into the same output block of their element counts`
    /// (e3nn's default).
    #[default]
    Element,
    /// `x = element count of this path × number of paths into the same output block`.
    Path,
    /// `x = 1`.
    None,
}

/// Both normalization choices of a tensor product.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct TpNormalization {
    /// Numerator choice.
    pub irrep: IrrepNormalization,
    /// Denominator choice.
    pub path: PathNormalization,
}

/// One requested path, before normalization (e3nn's instruction tuple).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathSpec {
    /// Block of `x1`.
    pub i_in1: usize,
    /// Block of `x2`.
    pub i_in2: usize,
    /// Block of the output.
    pub i_out: usize,
    /// Channel connection.
    pub mode: ConnectionMode,
    /// Whether the path has weights (an unweighted `uvu` uses `W = 1`; `uvw` must be weighted).
    pub has_weight: bool,
    /// Extra multiplier under the square root of the path weight (e3nn's instruction
    /// `path_weight`, default 1).
    pub extra: f64,
}

impl PathSpec {
    /// A weighted path with `extra = 1`.
    pub fn weighted(i_in1: usize, i_in2: usize, i_out: usize, mode: ConnectionMode) -> Self {
        Self {
            i_in1,
            i_in2,
            i_out,
            mode,
            has_weight: true,
            extra: 1.0,
        }
    }
}

/// One path of a plan, with everything the evaluation needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Path {
    /// Block of `x1`.
    pub i_in1: usize,
    /// Block of `x2`.
    pub i_in2: usize,
    /// Block of the output.
    pub i_out: usize,
    /// Degrees `(l1, l2, l_out)`.
    pub l: [u32; 3],
    /// Multiplicities `(mul1, mul2, mul_out)`.
    pub mul: [usize; 3],
    /// Channel connection.
    pub mode: ConnectionMode,
    /// Whether the path has weights.
    pub has_weight: bool,
    /// The normalized path weight `pw`.
    pub path_weight: f64,
    /// Start of this path's weights in the flat weight vector.
    pub weight_offset: usize,
    /// Shape of `W`: `(mul1, mul2, mul_out)` for `uvw`, `(mul1, mul2)` for `uvu`, empty when
    /// unweighted.
    pub path_shape: Vec<usize>,
    cg: Arc<CgTensor>,
}

impl Path {
    /// Number of weights of this path.
    pub fn weight_numel(&self) -> usize {
        if self.has_weight {
            self.path_shape.iter().product()
        } else {
            0
        }
    }

    /// The CG tensor of the path.
    pub fn cg(&self) -> &CgTensor {
        &self.cg
    }
}

/// Why a tensor-product plan could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TpError {
    /// A path names a block that does not exist.
    #[error("path {path}: {which} block {index} out of range ({len} blocks)")]
    BlockOutOfRange {
        /// Index of the path in the list.
        path: usize,
        /// `"in1"`, `"in2"` or `"out"`.
        which: &'static str,
        /// The bad block index.
        index: usize,
        /// Number of blocks.
        len: usize,
    },
    /// The output irrep is not in `ir1 ⊗ ir2` (triangle rule or parity).
    #[error("path {path}: {out} is not in {ir1} x {ir2}")]
    Forbidden {
        /// Index of the path.
        path: usize,
        /// First input irrep.
        ir1: Irrep,
        /// Second input irrep.
        ir2: Irrep,
        /// Requested output irrep.
        out: Irrep,
    },
    /// A `uvu` path whose output multiplicity differs from `mul1`.
    #[error("path {path}: uvu needs mul_out = mul1, got mul1 = {mul1}, mul_out = {mul_out}")]
    MulMismatch {
        /// Index of the path.
        path: usize,
        /// Multiplicity of the first input block.
        mul1: usize,
        /// Multiplicity of the output block.
        mul_out: usize,
    },
    /// A `uvw` path without weights.
    #[error("path {path}: uvw paths must be weighted")]
    UnweightedUvw {
        /// Index of the path.
        path: usize,
    },
}

/// The weights of a tensor product for a batch.
#[derive(Clone, Copy, Debug)]
pub enum Weights<'a, T> {
    /// One weight vector (`weight_numel`) for every sample.
    Shared(&'a [T]),
    /// One row per sample (`n × weight_numel`): how a radial MLP feeds per-edge weights.
    PerSample(&'a [T]),
}

/// A tensor product as explicit data: the irreps of both inputs and the output, and the paths.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorProductPlan {
    in1: Irreps,
    in2: Irreps,
    out: Irreps,
    paths: Vec<Path>,
    weight_numel: usize,
    normalization: TpNormalization,
}

impl TensorProductPlan {
    /// A plan from explicit path specifications (e3nn's `TensorProduct(irreps_in1, irreps_in2,
    /// irreps_out, instructions, …)`), computing path weights and weight offsets.
    pub fn new(
        in1: &Irreps,
        in2: &Irreps,
        out: &Irreps,
        specs: &[PathSpec],
        normalization: TpNormalization,
    ) -> Result<Self, TpError> {
        let b1 = in1.blocks();
        let b2 = in2.blocks();
        let bo = out.blocks();
        let check = |path, which, index, len| {
            if index < len {
                Ok(())
            } else {
                Err(TpError::BlockOutOfRange {
                    path,
                    which,
                    index,
                    len,
                })
            }
        };
        for (p, s) in specs.iter().enumerate() {
            check(p, "in1", s.i_in1, b1.len())?;
            check(p, "in2", s.i_in2, b2.len())?;
            check(p, "out", s.i_out, bo.len())?;
            let (ir1, ir2, iro) = (b1[s.i_in1].ir, b2[s.i_in2].ir, bo[s.i_out].ir);
            if !ir1.couples_to(ir2, iro) {
                return Err(TpError::Forbidden {
                    path: p,
                    ir1,
                    ir2,
                    out: iro,
                });
            }
            match s.mode {
                ConnectionMode::Uvu if b1[s.i_in1].mul != bo[s.i_out].mul => {
                    return Err(TpError::MulMismatch {
                        path: p,
                        mul1: b1[s.i_in1].mul,
                        mul_out: bo[s.i_out].mul,
                    });
                }
                ConnectionMode::Uvw if !s.has_weight => {
                    return Err(TpError::UnweightedUvw { path: p });
                }
                _ => {}
            }
        }
        let num_elements = |s: &PathSpec| match s.mode {
            ConnectionMode::Uvw => b1[s.i_in1].mul * b2[s.i_in2].mul,
            ConnectionMode::Uvu => b2[s.i_in2].mul,
        };
        let mut paths = Vec::with_capacity(specs.len());
        let mut offset = 0;
        for s in specs {
            let (m1, m2, mo) = (b1[s.i_in1].mul, b2[s.i_in2].mul, bo[s.i_out].mul);
            let (ir1, ir2, iro) = (b1[s.i_in1].ir, b2[s.i_in2].ir, bo[s.i_out].ir);
            let mut alpha = match normalization.irrep {
                IrrepNormalization::Component => iro.dim() as f64,
                IrrepNormalization::Norm => (ir1.dim() * ir2.dim()) as f64,
                IrrepNormalization::None => 1.0,
            };
            let same_out = specs.iter().filter(|t| t.i_out == s.i_out);
            let x = match normalization.path {
                PathNormalization::Element => same_out.map(num_elements).sum::<usize>() as f64,
                PathNormalization::Path => (num_elements(s) * same_out.count()) as f64,
                PathNormalization::None => 1.0,
            };
            if x > 0.0 {
                alpha /= x;
            }
            alpha *= s.extra;
            let path_shape = match (s.has_weight, s.mode) {
                (false, _) => Vec::new(),
                (true, ConnectionMode::Uvw) => vec![m1, m2, mo],
                (true, ConnectionMode::Uvu) => vec![m1, m2],
            };
            let cg = wigner_3j(ir1.l(), ir2.l(), iro.l()).expect("triangle rule checked above");
            let path = Path {
                i_in1: s.i_in1,
                i_in2: s.i_in2,
                i_out: s.i_out,
                l: [ir1.l(), ir2.l(), iro.l()],
                mul: [m1, m2, mo],
                mode: s.mode,
                has_weight: s.has_weight,
                path_weight: alpha.sqrt(),
                weight_offset: offset,
                path_shape,
                cg,
            };
            offset += path.weight_numel();
            paths.push(path);
        }
        Ok(Self {
            in1: in1.clone(),
            in2: in2.clone(),
            out: out.clone(),
            paths,
            weight_numel: offset,
            normalization,
        })
    }

    /// e3nn's `FullyConnectedTensorProduct`: one weighted `uvw` path for every
    /// `(i1, i2, i_out)` with `ir_out ∈ ir1 ⊗ ir2`, loops nested `i1 → i2 → i_out`.
    pub fn fully_connected(
        in1: &Irreps,
        in2: &Irreps,
        out: &Irreps,
        norm: TpNormalization,
    ) -> Self {
        let mut specs = Vec::new();
        for (i1, a) in in1.iter().enumerate() {
            for (i2, b) in in2.iter().enumerate() {
                for (io, o) in out.iter().enumerate() {
                    if a.ir.couples_to(b.ir, o.ir) {
                        specs.push(PathSpec::weighted(i1, i2, io, ConnectionMode::Uvw));
                    }
                }
            }
        }
        Self::new(in1, in2, out, &specs, norm)
            .expect("fully connected paths are valid by construction")
    }

    /// A depthwise (`uvu`) product: for every block pair `(i1, i2)` (loops `i1 → i2`) and every
    /// `ir_out ∈ ir1 ⊗ ir2` (increasing `l`) with `keep(ir_out)`, one weighted path into its
    /// own new output block `mul1 × ir_out`. The output blocks are in creation order, neither
    /// sorted nor simplified; use [`Self::permute_output`] to reorder them.
    pub fn depthwise(
        in1: &Irreps,
        in2: &Irreps,
        keep: impl Fn(Irrep) -> bool,
        norm: TpNormalization,
    ) -> Self {
        let mut out = Vec::new();
        let mut specs = Vec::new();
        for (i1, a) in in1.iter().enumerate() {
            for (i2, b) in in2.iter().enumerate() {
                for ir in a.ir.product(b.ir) {
                    if keep(ir) {
                        specs.push(PathSpec::weighted(i1, i2, out.len(), ConnectionMode::Uvu));
                        out.push((a.mul, ir));
                    }
                }
            }
        }
        Self::new(in1, in2, &Irreps::from_pairs(out), &specs, norm)
            .expect("depthwise paths are valid by construction")
    }

    /// The same plan with its output blocks moved: old block `i` becomes block `p[i]` (for
    /// example `p` of [`Irreps::sort_even_first`] on [`Self::irreps_out`]). Paths keep their
    /// order, weights and weight layout.
    ///
    /// # Panics
    /// If `p` is not a permutation of the output blocks.
    pub fn permute_output(&self, p: &[usize]) -> Self {
        let n = self.out.len();
        assert_eq!(p.len(), n, "permute_output: permutation length");
        let mut blocks = vec![None; n];
        for (old, &new) in p.iter().enumerate() {
            assert!(
                new < n && blocks[new].is_none(),
                "permute_output: not a permutation"
            );
            blocks[new] = Some(self.out.blocks()[old]);
        }
        let mut plan = self.clone();
        plan.out = Irreps::new(blocks.into_iter().map(|b| b.expect("filled")).collect());
        for path in &mut plan.paths {
            path.i_out = p[path.i_out];
        }
        plan
    }

    /// Irreps of `x1`.
    pub fn irreps_in1(&self) -> &Irreps {
        &self.in1
    }

    /// Irreps of `x2`.
    pub fn irreps_in2(&self) -> &Irreps {
        &self.in2
    }

    /// Irreps of the output.
    pub fn irreps_out(&self) -> &Irreps {
        &self.out
    }

    /// The paths, in weight-layout order.
    pub fn paths(&self) -> &[Path] {
        &self.paths
    }

    /// Total number of weights (per sample, for per-sample weights).
    pub fn weight_numel(&self) -> usize {
        self.weight_numel
    }

    /// The normalization the path weights were computed with.
    pub fn normalization(&self) -> TpNormalization {
        self.normalization
    }

    fn batch_size<T>(
        &self,
        x1: &[T],
        x2: &[T],
        weights: &Weights<'_, T>,
    ) -> Result<usize, ShapeError> {
        let d1 = self.in1.dim();
        let n = x1
            .len()
            .checked_div(d1)
            .unwrap_or_else(|| x2.len() / self.in2.dim().max(1));
        check_len("TensorProductPlan: x1", n * d1, x1.len())?;
        check_len("TensorProductPlan: x2", n * self.in2.dim(), x2.len())?;
        match weights {
            Weights::Shared(w) => check_len(
                "TensorProductPlan: shared weights",
                self.weight_numel,
                w.len(),
            )?,
            Weights::PerSample(w) => check_len(
                "TensorProductPlan: per-sample weights",
                n * self.weight_numel,
                w.len(),
            )?,
        }
        Ok(n)
    }

    /// Forward evaluation of `n` samples: `x1` is `n × dim1`, `x2` is `n × dim2`, `out`
    /// (`n × dim_out`) is overwritten.
    pub fn forward<T: Real>(
        &self,
        x1: &[T],
        x2: &[T],
        weights: Weights<'_, T>,
        out: &mut [T],
    ) -> Result<(), ShapeError> {
        let n = self.batch_size(x1, x2, &weights)?;
        let (d1, d2, dout) = (self.in1.dim(), self.in2.dim(), self.out.dim());
        check_len("TensorProductPlan::forward: out", n * dout, out.len())?;
        out.fill(T::ZERO);
        let kernels = self.kernels::<T>();
        let mut t = Vec::new();
        for z in 0..n {
            let w = sample_weights(&weights, z, self.weight_numel);
            let (a_all, b_all) = (&x1[z * d1..(z + 1) * d1], &x2[z * d2..(z + 1) * d2]);
            let o_all = &mut out[z * dout..(z + 1) * dout];
            for k in &kernels {
                k.contract(a_all, b_all, &mut t);
                k.forward(w, &t, o_all);
            }
        }
        Ok(())
    }

    /// Gradients of `L = Σ out·grad_out` with respect to `x1`, `x2` and the weights, for the
    /// same arguments as [`Self::forward`]. All gradient buffers are overwritten; `grad_w`
    /// has the shape of the weights (`weight_numel`, or `n × weight_numel` per sample).
    pub fn backward<T: Real>(
        &self,
        x1: &[T],
        x2: &[T],
        weights: Weights<'_, T>,
        grad_out: &[T],
        grad_x1: &mut [T],
        grad_x2: &mut [T],
        grad_w: &mut [T],
    ) -> Result<(), ShapeError> {
        let n = self.batch_size(x1, x2, &weights)?;
        let (d1, d2, dout) = (self.in1.dim(), self.in2.dim(), self.out.dim());
        let wn = self.weight_numel;
        check_len(
            "TensorProductPlan::backward: grad_out",
            n * dout,
            grad_out.len(),
        )?;
        check_len(
            "TensorProductPlan::backward: grad_x1",
            n * d1,
            grad_x1.len(),
        )?;
        check_len(
            "TensorProductPlan::backward: grad_x2",
            n * d2,
            grad_x2.len(),
        )?;
        let per_sample = matches!(weights, Weights::PerSample(_));
        check_len(
            "TensorProductPlan::backward: grad_w",
            if per_sample { n * wn } else { wn },
            grad_w.len(),
        )?;
        grad_x1.fill(T::ZERO);
        grad_x2.fill(T::ZERO);
        grad_w.fill(T::ZERO);
        let kernels = self.kernels::<T>();
        let (mut t, mut gt) = (Vec::new(), Vec::new());
        for z in 0..n {
            let w = sample_weights(&weights, z, wn);
            let gw = if per_sample {
                &mut grad_w[z * wn..(z + 1) * wn]
            } else {
                &mut grad_w[..]
            };
            let (a_all, b_all) = (&x1[z * d1..(z + 1) * d1], &x2[z * d2..(z + 1) * d2]);
            let g_all = &grad_out[z * dout..(z + 1) * dout];
            let ga_all = &mut grad_x1[z * d1..(z + 1) * d1];
            let gb_all = &mut grad_x2[z * d2..(z + 1) * d2];
            for k in &kernels {
                k.contract(a_all, b_all, &mut t);
                k.backward(w, &t, g_all, gw, &mut gt);
                k.contract_backward(a_all, b_all, &gt, ga_all, gb_all);
            }
        }
        Ok(())
    }

    fn kernels<T: Real>(&self) -> Vec<PathKernel<T>> {
        let off1 = self.in1.offsets();
        let off2 = self.in2.offsets();
        let offo = self.out.offsets();
        self.paths
            .iter()
            .map(|p| PathKernel {
                mode: p.mode,
                has_weight: p.has_weight,
                pw: T::from_f64(p.path_weight),
                mul: p.mul,
                dims: p.l.map(|l| 2 * l as usize + 1),
                off: [off1[p.i_in1], off2[p.i_in2], offo[p.i_out]],
                woff: p.weight_offset,
                cg: p
                    .cg
                    .nonzeros()
                    .into_iter()
                    .map(|(i, j, k, c)| (i, j, k, T::from_f64(c)))
                    .collect(),
            })
            .collect()
    }
}

fn sample_weights<'a, T>(w: &Weights<'a, T>, z: usize, numel: usize) -> &'a [T] {
    match *w {
        Weights::Shared(w) => w,
        Weights::PerSample(w) => &w[z * numel..(z + 1) * numel],
    }
}

/// One path specialised to a scalar type, with absolute offsets.
struct PathKernel<T> {
    mode: ConnectionMode,
    has_weight: bool,
    pw: T,
    mul: [usize; 3],
    dims: [usize; 3],
    off: [usize; 3],
    woff: usize,
    cg: Vec<(usize, usize, usize, T)>,
}

impl<T: Real> PathKernel<T> {
    /// `t[u,v,k] = Σ_{ij} C_ijk a[u,i] b[v,j]`, shape `(mul1, mul2, d3)`.
    fn contract(&self, a_all: &[T], b_all: &[T], t: &mut Vec<T>) {
        let [m1, m2, _] = self.mul;
        let [d1, d2, d3] = self.dims;
        t.clear();
        t.resize(m1 * m2 * d3, T::ZERO);
        for u in 0..m1 {
            let a = &a_all[self.off[0] + u * d1..self.off[0] + (u + 1) * d1];
            for v in 0..m2 {
                let b = &b_all[self.off[1] + v * d2..self.off[1] + (v + 1) * d2];
                let tt = &mut t[(u * m2 + v) * d3..(u * m2 + v + 1) * d3];
                for &(i, j, k, c) in &self.cg {
                    tt[k] += c * a[i] * b[j];
                }
            }
        }
    }

    /// `grad_a[u,i] += Σ C_ijk gt[u,v,k] b[v,j]`, `grad_b[v,j] += Σ C_ijk gt[u,v,k] a[u,i]`.
    fn contract_backward(
        &self,
        a_all: &[T],
        b_all: &[T],
        gt: &[T],
        ga_all: &mut [T],
        gb_all: &mut [T],
    ) {
        let [m1, m2, _] = self.mul;
        let [d1, d2, d3] = self.dims;
        for u in 0..m1 {
            let ao = self.off[0] + u * d1;
            for v in 0..m2 {
                let bo = self.off[1] + v * d2;
                let g = &gt[(u * m2 + v) * d3..(u * m2 + v + 1) * d3];
                for &(i, j, k, c) in &self.cg {
                    let cg = c * g[k];
                    ga_all[ao + i] += cg * b_all[bo + j];
                    gb_all[bo + j] += cg * a_all[ao + i];
                }
            }
        }
    }

    fn forward(&self, w_all: &[T], t: &[T], o_all: &mut [T]) {
        let [m1, m2, mo] = self.mul;
        let d3 = self.dims[2];
        let w = &w_all[self.woff..];
        let o = &mut o_all[self.off[2]..self.off[2] + mo * d3];
        match self.mode {
            ConnectionMode::Uvw => {
                for uv in 0..m1 * m2 {
                    let tt = &t[uv * d3..(uv + 1) * d3];
                    for wc in 0..mo {
                        let c = self.pw * w[uv * mo + wc];
                        for k in 0..d3 {
                            o[wc * d3 + k] += c * tt[k];
                        }
                    }
                }
            }
            ConnectionMode::Uvu => {
                for u in 0..m1 {
                    for v in 0..m2 {
                        let c = if self.has_weight {
                            self.pw * w[u * m2 + v]
                        } else {
                            self.pw
                        };
                        let tt = &t[(u * m2 + v) * d3..(u * m2 + v + 1) * d3];
                        for k in 0..d3 {
                            o[u * d3 + k] += c * tt[k];
                        }
                    }
                }
            }
        }
    }

    /// Accumulates the weight gradient into `gw_all` and writes `gt = ∂L/∂t`.
    fn backward(&self, w_all: &[T], t: &[T], g_all: &[T], gw_all: &mut [T], gt: &mut Vec<T>) {
        let [m1, m2, mo] = self.mul;
        let d3 = self.dims[2];
        let w = &w_all[self.woff..];
        let g = &g_all[self.off[2]..self.off[2] + mo * d3];
        gt.clear();
        gt.resize(m1 * m2 * d3, T::ZERO);
        match self.mode {
            ConnectionMode::Uvw => {
                let gw = &mut gw_all[self.woff..self.woff + m1 * m2 * mo];
                for uv in 0..m1 * m2 {
                    let tt = &t[uv * d3..(uv + 1) * d3];
                    let gtt = &mut gt[uv * d3..(uv + 1) * d3];
                    for wc in 0..mo {
                        let gg = &g[wc * d3..(wc + 1) * d3];
                        let mut dot = T::ZERO;
                        let c = self.pw * w[uv * mo + wc];
                        for k in 0..d3 {
                            dot += gg[k] * tt[k];
                            gtt[k] += c * gg[k];
                        }
                        gw[uv * mo + wc] += self.pw * dot;
                    }
                }
            }
            ConnectionMode::Uvu => {
                for u in 0..m1 {
                    let gg = &g[u * d3..(u + 1) * d3];
                    for v in 0..m2 {
                        let uv = u * m2 + v;
                        let tt = &t[uv * d3..(uv + 1) * d3];
                        let gtt = &mut gt[uv * d3..(uv + 1) * d3];
                        let c = if self.has_weight {
                            self.pw * w[uv]
                        } else {
                            self.pw
                        };
                        let mut dot = T::ZERO;
                        for k in 0..d3 {
                            dot += gg[k] * tt[k];
                            gtt[k] += c * gg[k];
                        }
                        if self.has_weight {
                            gw_all[self.woff + uv] += self.pw * dot;
                        }
                    }
                }
            }
        }
    }
}

impl fmt::Display for TensorProductPlan {
    /// A header, then one line per path: `  1:4x1o x 0:1x1o -> 0:4x0e  uvw  pw=0.316228  w[64..80]`
    /// (block index:block of each operand, mode, path weight, weight range).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "TensorProductPlan {} x {} -> {} ({} weights)",
            self.in1, self.in2, self.out, self.weight_numel
        )?;
        for p in &self.paths {
            let (b1, b2, bo) = (
                self.in1.blocks()[p.i_in1],
                self.in2.blocks()[p.i_in2],
                self.out.blocks()[p.i_out],
            );
            write!(
                f,
                "  {}:{} x {}:{} -> {}:{}  {}  pw={:.6}",
                p.i_in1, b1, p.i_in2, b2, p.i_out, bo, p.mode, p.path_weight
            )?;
            if p.has_weight {
                writeln!(
                    f,
                    "  w[{}..{}]",
                    p.weight_offset,
                    p.weight_offset + p.weight_numel()
                )?;
            } else {
                writeln!(f, "  unweighted")?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_prints_as_a_path_table() {
        let plan = TensorProductPlan::fully_connected(
            &"1x0e+1x1o".parse().unwrap(),
            &"1x1o".parse().unwrap(),
            &"1x1o+1x0e".parse().unwrap(),
            TpNormalization::default(),
        );
        assert_eq!(
            plan.to_string(),
            "TensorProductPlan 1x0e+1x1o x 1x1o -> 1x1o+1x0e (2 weights)\n  \
             0:1x0e x 0:1x1o -> 0:1x1o  uvw  pw=1.732051  w[0..1]\n  \
             1:1x1o x 0:1x1o -> 1:1x0e  uvw  pw=1.000000  w[1..2]\n"
        );
    }

    #[test]
    fn invalid_paths_are_typed_errors() {
        let a: Irreps = "2x0e+1x1o".parse().unwrap();
        let b: Irreps = "1x1o".parse().unwrap();
        let o: Irreps = "2x1o+1x2e+1x1o".parse().unwrap();
        let norm = TpNormalization::default();
        let bad = |spec: PathSpec| TensorProductPlan::new(&a, &b, &o, &[spec], norm).unwrap_err();
        assert!(matches!(
            bad(PathSpec::weighted(0, 0, 1, ConnectionMode::Uvw)),
            TpError::Forbidden { .. }
        ));
        assert!(matches!(
            bad(PathSpec::weighted(0, 3, 0, ConnectionMode::Uvw)),
            TpError::BlockOutOfRange { which: "in2", .. }
        ));
        assert!(matches!(
            bad(PathSpec::weighted(0, 0, 2, ConnectionMode::Uvu)),
            TpError::MulMismatch { .. }
        ));
        let unweighted = PathSpec {
            has_weight: false,
            ..PathSpec::weighted(0, 0, 0, ConnectionMode::Uvw)
        };
        assert!(matches!(bad(unweighted), TpError::UnweightedUvw { .. }));
    }
}
