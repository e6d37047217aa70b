//! The equivariant linear map with e3nn `o3.Linear` semantics, with its reference forward and
//! backward passes.
//!
//! # Formula
//!
//! One path for every pair `(i_in, i_out)` of blocks with the same irrep, **`i_in` the outer
//! loop**. Path weights `W` are `(mul_in, mul_out)` row-major, concatenated in path order.
//!
//! ```text
//! out[i_out][w, m] = Σ_{paths into i_out} pw · Σ_u W[u, w] x[i_in][u, m]   (+ bias[w] if 0e)
//! pw = 1/√fan_in,  fan_in = Σ_{paths into i_out} mul_in                      ('element')
//! ```
//!
//! Biases exist only on `0e` output blocks (concatenated over those blocks, one per channel),
//! and only when requested. An output block that no input feeds is zero (plus its bias).
//!
//! ```
//! use edf_equivariant::linear::Linear;
//! let lin = Linear::new(&"2x0e+1x1o".parse().unwrap(), &"1x0e+2x1o".parse().unwrap(), true);
//! assert_eq!(lin.weight_numel(), 2 + 2);
//! assert_eq!(lin.bias_numel(), 1);
//! ```

use crate::error::{ShapeError, check_len};
use crate::irreps::Irreps;
use crate::real::Real;

/// One path of a [`Linear`] map.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearPath {
    /// Input block.
    pub i_in: usize,
    /// Output block.
    pub i_out: usize,
    /// `(mul_in, mul_out)`.
    pub path_shape: [usize; 2],
    /// Start of the path's weights.
    pub weight_offset: usize,
    /// `Σ mul_in` over the paths into `i_out`.
    pub fan_in: usize,
    /// `1/√fan_in`.
    pub path_weight: f64,
}

/// A bias block: the channels of one `0e` output block.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BiasBlock {
    /// Output block (a `0e` block).
    pub i_out: usize,
    /// Start in the flat bias vector.
    pub bias_offset: usize,
    /// Number of channels.
    pub numel: usize,
}

/// e3nn's `o3.Linear(irreps_in, irreps_out, biases=…)` with shared weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear {
    irreps_in: Irreps,
    irreps_out: Irreps,
    paths: Vec<LinearPath>,
    bias_blocks: Vec<BiasBlock>,
    weight_numel: usize,
    bias_numel: usize,
}

impl Linear {
    /// The map from `irreps_in` to `irreps_out`, with biases on the `0e` outputs when
    /// `biases` is true.
    pub fn new(irreps_in: &Irreps, irreps_out: &Irreps, biases: bool) -> Self {
        let mut pairs = Vec::new();
        for (i, a) in irreps_in.iter().enumerate() {
            for (o, b) in irreps_out.iter().enumerate() {
                if a.ir == b.ir {
                    pairs.push((i, o));
                }
            }
        }
        let mut paths = Vec::with_capacity(pairs.len());
        let mut offset = 0;
        for &(i, o) in &pairs {
            let fan_in: usize = pairs
                .iter()
                .filter(|p| p.1 == o)
                .map(|p| irreps_in.blocks()[p.0].mul)
                .sum();
            let shape = [irreps_in.blocks()[i].mul, irreps_out.blocks()[o].mul];
            paths.push(LinearPath {
                i_in: i,
                i_out: o,
                path_shape: shape,
                weight_offset: offset,
                fan_in,
                path_weight: if fan_in > 0 {
                    1.0 / (fan_in as f64).sqrt()
                } else {
                    1.0
                },
            });
            offset += shape[0] * shape[1];
        }
        let mut bias_blocks = Vec::new();
        let mut boff = 0;
        if biases {
            for (o, b) in irreps_out.iter().enumerate() {
                if b.ir.is_scalar() {
                    bias_blocks.push(BiasBlock {
                        i_out: o,
                        bias_offset: boff,
                        numel: b.mul,
                    });
                    boff += b.mul;
                }
            }
        }
        Self {
            irreps_in: irreps_in.clone(),
            irreps_out: irreps_out.clone(),
            paths,
            bias_blocks,
            weight_numel: offset,
            bias_numel: boff,
        }
    }

    /// Input irreps.
    pub fn irreps_in(&self) -> &Irreps {
        &self.irreps_in
    }

    /// Output irreps.
    pub fn irreps_out(&self) -> &Irreps {
        &self.irreps_out
    }

    /// The paths, in weight-layout order.
    pub fn paths(&self) -> &[LinearPath] {
        &self.paths
    }

    /// The bias blocks, in bias-layout order.
    pub fn bias_blocks(&self) -> &[BiasBlock] {
        &self.bias_blocks
    }

    /// Number of weights.
    pub fn weight_numel(&self) -> usize {
        self.weight_numel
    }

    /// Number of biases (0 without biases).
    pub fn bias_numel(&self) -> usize {
        self.bias_numel
    }

    fn batch<T>(&self, x: &[T], weights: usize, bias: usize) -> Result<usize, ShapeError> {
        let d = self.irreps_in.dim();
        let n = x.len().checked_div(d).unwrap_or(0);
        check_len("Linear: x", n * d, x.len())?;
        check_len("Linear: weights", self.weight_numel, weights)?;
        check_len("Linear: bias", self.bias_numel, bias)?;
        Ok(n)
    }

    /// `out = Linear(x)` for `n` samples (`x`: `n × dim_in`, `out`: `n × dim_out`,
    /// overwritten). `bias` has length [`Self::bias_numel`] (empty without biases).
    pub fn forward<T: Real>(
        &self,
        x: &[T],
        weights: &[T],
        bias: &[T],
        out: &mut [T],
    ) -> Result<(), ShapeError> {
        let n = self.batch(x, weights.len(), bias.len())?;
        let (din, dout) = (self.irreps_in.dim(), self.irreps_out.dim());
        check_len("Linear::forward: out", n * dout, out.len())?;
        let (oin, oout) = (self.irreps_in.offsets(), self.irreps_out.offsets());
        for z in 0..n {
            let xz = &x[z * din..(z + 1) * din];
            let oz = &mut out[z * dout..(z + 1) * dout];
            oz.fill(T::ZERO);
            for p in &self.paths {
                let d = self.irreps_in.blocks()[p.i_in].ir.dim();
                let [mi, mo] = p.path_shape;
                let pw = T::from_f64(p.path_weight);
                for u in 0..mi {
                    for w in 0..mo {
                        let c = pw * weights[p.weight_offset + u * mo + w];
                        for m in 0..d {
                            oz[oout[p.i_out] + w * d + m] += c * xz[oin[p.i_in] + u * d + m];
                        }
                    }
                }
            }
            for b in &self.bias_blocks {
                for w in 0..b.numel {
                    oz[oout[b.i_out] + w] += bias[b.bias_offset + w];
                }
            }
        }
        Ok(())
    }

    /// Gradients of `L = Σ out·grad_out` with respect to `x`, the weights and the biases
    /// (all overwritten; the weight and bias gradients are summed over the batch).
    pub fn backward<T: Real>(
        &self,
        x: &[T],
        weights: &[T],
        grad_out: &[T],
        grad_x: &mut [T],
        grad_weights: &mut [T],
        grad_bias: &mut [T],
    ) -> Result<(), ShapeError> {
        let n = self.batch(x, weights.len(), grad_bias.len())?;
        let (din, dout) = (self.irreps_in.dim(), self.irreps_out.dim());
        check_len("Linear::backward: grad_out", n * dout, grad_out.len())?;
        check_len("Linear::backward: grad_x", n * din, grad_x.len())?;
        check_len(
            "Linear::backward: grad_weights",
            self.weight_numel,
            grad_weights.len(),
        )?;
        let (oin, oout) = (self.irreps_in.offsets(), self.irreps_out.offsets());
        grad_x.fill(T::ZERO);
        grad_weights.fill(T::ZERO);
        grad_bias.fill(T::ZERO);
        for z in 0..n {
            let xz = &x[z * din..(z + 1) * din];
            let gz = &grad_out[z * dout..(z + 1) * dout];
            let gxz = &mut grad_x[z * din..(z + 1) * din];
            for p in &self.paths {
                let d = self.irreps_in.blocks()[p.i_in].ir.dim();
                let [mi, mo] = p.path_shape;
                let pw = T::from_f64(p.path_weight);
                for u in 0..mi {
                    for w in 0..mo {
                        let widx = p.weight_offset + u * mo + w;
                        let c = pw * weights[widx];
                        let mut dot = T::ZERO;
                        for m in 0..d {
                            let g = gz[oout[p.i_out] + w * d + m];
                            dot += g * xz[oin[p.i_in] + u * d + m];
                            gxz[oin[p.i_in] + u * d + m] += c * g;
                        }
                        grad_weights[widx] += pw * dot;
                    }
                }
            }
            for b in &self.bias_blocks {
                for w in 0..b.numel {
                    grad_bias[b.bias_offset + w] += gz[oout[b.i_out] + w];
                }
            }
        }
        Ok(())
    }
}
