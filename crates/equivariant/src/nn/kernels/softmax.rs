//! Segment softmax: a numerically stable softmax of per-edge, per-head logits over the incoming
//! edges of each destination node, with a hand-written backward pass.
//!
//! Forward, for destination `i`, head `h` and edge `e → i`:
//! `α[e,h] = exp(z[e,h] − m[i,h]) / Σ_{e'→i} exp(z[e',h] − m[i,h])` with `m[i,h] = max z`.
//! Backward: `∂L/∂z[e,h] = α[e,h] (g[e,h] − Σ_{e'→i} α[e',h] g[e',h])`.
//! A destination whose logits are all `−∞` gets `α = 0` (no NaN). Parallel over destination
//! nodes; the edge grouping comes from the [`EdgeIndex`], so edges need not be sorted.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

use super::SyncPtr;
use super::common::{EdgeIndex, Real, cpu_slice, dispatch, float_dtype_of};

/// Segment softmax over the incoming edges of each destination node. `logits` is `(E, H)` (or
/// `(E,)`, one head); the result has the same shape. Differentiable (first order) with respect
/// to `logits`. CPU only.
pub fn segment_softmax(logits: &Tensor, edges: &EdgeIndex) -> Result<Tensor> {
    if logits.dim(0)? != edges.n_edges() {
        bail!(
            "segment_softmax: logits have {} rows, the edge index has {} edges",
            logits.dim(0)?,
            edges.n_edges()
        );
    }
    logits.contiguous()?.apply_op1(SegmentSoftmax {
        edges: edges.clone(),
    })
}

struct SegmentSoftmax {
    edges: EdgeIndex,
}

fn heads(l: &Layout) -> Result<usize> {
    match l.dims() {
        [_] => Ok(1),
        [_, h] => Ok(*h),
        d => bail!("segment_softmax: logits must be (E,) or (E, H), got {d:?}"),
    }
}

fn forward<T: Real>(z: &[T], h: usize, edges: &EdgeIndex) -> Vec<T> {
    let mut out = vec![T::zero(); z.len()];
    let ptr = SyncPtr(out.as_mut_ptr());
    let csr = &edges.inner.by_dst;
    (0..edges.n_dst()).into_par_iter().for_each(|i| {
        let row = csr.row(i);
        for k in 0..h {
            let mut m = T::NEG_INF;
            for &e in row {
                m = m.fmax(z[e as usize * h + k]);
            }
            if m == T::NEG_INF {
                continue; // all −∞ (or no edges): α stays 0
            }
            let mut s = T::zero();
            for &e in row {
                let v = (z[e as usize * h + k] - m).exp();
                // SAFETY: every edge belongs to exactly one destination row, so no two threads
                // write the same element, and `e * h + k < out.len()`.
                unsafe { *ptr.get().add(e as usize * h + k) = v };
                s += v;
            }
            let inv = T::one() / s;
            for &e in row {
                // SAFETY: as above.
                unsafe { *ptr.get().add(e as usize * h + k) *= inv };
            }
        }
    });
    out
}

fn backward<T: Real>(a: &[T], g: &[T], h: usize, edges: &EdgeIndex) -> Vec<T> {
    let mut out = vec![T::zero(); a.len()];
    let ptr = SyncPtr(out.as_mut_ptr());
    let csr = &edges.inner.by_dst;
    (0..edges.n_dst()).into_par_iter().for_each(|i| {
        let row = csr.row(i);
        for k in 0..h {
            let mut dot = T::zero();
            for &e in row {
                let j = e as usize * h + k;
                dot += a[j] * g[j];
            }
            for &e in row {
                let j = e as usize * h + k;
                // SAFETY: disjoint rows as in `forward`.
                unsafe { *ptr.get().add(j) = a[j] * (g[j] - dot) };
            }
        }
    });
    out
}

impl CustomOp1 for SegmentSoftmax {
    fn name(&self) -> &'static str {
        "segment-softmax"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let h = heads(l)?;
        let dt = float_dtype_of(name, &[s])?;
        let out = dispatch!(
            dt,
            T,
            forward(cpu_slice::<T>(name, "logits", s, l)?, h, &self.edges)
        );
        Ok((out, l.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let g = grad_res.contiguous()?;
        Ok(Some(res.apply_op2_no_bwd(
            &g,
            &SegmentSoftmaxBackward {
                edges: self.edges.clone(),
            },
        )?))
    }
}

struct SegmentSoftmaxBackward {
    edges: EdgeIndex,
}

impl CustomOp2 for SegmentSoftmaxBackward {
    fn name(&self) -> &'static str {
        "segment-softmax-backward"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let h = heads(l1)?;
        if l1.dims() != l2.dims() {
            bail!("{name}: gradient shape {:?} != {:?}", l2.dims(), l1.dims());
        }
        let dt = float_dtype_of(name, &[s1, s2])?;
        let out = dispatch!(
            dt,
            T,
            backward(
                cpu_slice::<T>(name, "alpha", s1, l1)?,
                cpu_slice::<T>(name, "grad", s2, l2)?,
                h,
                &self.edges,
            )
        );
        Ok((out, l1.shape().clone()))
    }
}
