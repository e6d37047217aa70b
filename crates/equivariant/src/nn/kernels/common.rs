//! Shared plumbing of the fused kernels: the float trait, storage access and the edge index.

use candle_core::backend::BackendStorage;
use candle_core::{
    CpuStorage, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Tensor, WithDType, bail,
};
use std::sync::Arc;

use crate::pointcloud::Edges;

/// The float types the kernels run in: `f32` for the networks, `f64` for gradient checks.
pub trait Real: WithDType + Send + Sync + Default {
    /// `e^x`.
    fn exp(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Larger of the two.
    fn fmax(self, o: Self) -> Self;
    /// Negative infinity.
    const NEG_INF: Self;
    /// Picks the slice of this precision out of a pair of precomputed tables.
    fn pick<'a>(f32s: &'a [f32], f64s: &'a [f64]) -> &'a [Self];
    /// The slice as `f32` when `Self` is `f32` (for the hand-vectorized f32 kernels).
    fn as_f32(s: &[Self]) -> Option<&[f32]>;
    /// The mutable slice as `f32` when `Self` is `f32`.
    fn as_f32_mut(s: &mut [Self]) -> Option<&mut [f32]>;
}

impl Real for f32 {
    fn exp(self) -> Self {
        f32::exp(self)
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    fn ln(self) -> Self {
        f32::ln(self)
    }
    fn fmax(self, o: Self) -> Self {
        f32::max(self, o)
    }
    const NEG_INF: Self = f32::NEG_INFINITY;
    fn pick<'a>(f32s: &'a [f32], _: &'a [f64]) -> &'a [Self] {
        f32s
    }
    fn as_f32(s: &[Self]) -> Option<&[f32]> {
        Some(s)
    }
    fn as_f32_mut(s: &mut [Self]) -> Option<&mut [f32]> {
        Some(s)
    }
}

impl Real for f64 {
    fn exp(self) -> Self {
        f64::exp(self)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn ln(self) -> Self {
        f64::ln(self)
    }
    fn fmax(self, o: Self) -> Self {
        f64::max(self, o)
    }
    const NEG_INF: Self = f64::NEG_INFINITY;
    fn pick<'a>(_: &'a [f32], f64s: &'a [f64]) -> &'a [Self] {
        f64s
    }
    fn as_f32(_: &[Self]) -> Option<&[f32]> {
        None
    }
    fn as_f32_mut(_: &mut [Self]) -> Option<&mut [f32]> {
        None
    }
}

/// Whether this CPU has AVX2 and FMA (the hand-vectorized f32 kernels and the
/// `target_feature` builds of the generic loops need both).
pub(crate) fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The contiguous slice of a CPU storage described by `layout`, or an error naming the argument.
pub(crate) fn cpu_slice<'a, T: WithDType>(
    op: &'static str,
    arg: &'static str,
    s: &'a CpuStorage,
    l: &Layout,
) -> Result<&'a [T]> {
    let Some((a, b)) = l.contiguous_offsets() else {
        bail!("{op}: argument `{arg}` must be contiguous");
    };
    Ok(&s.as_slice::<T>()?[a..b])
}

/// Checks that an argument has the expected 2-d shape.
pub(crate) fn expect_dims(op: &str, arg: &str, l: &Layout, rows: usize, cols: usize) -> Result<()> {
    if l.dims() != [rows, cols] {
        bail!(
            "{op}: argument `{arg}` has shape {:?}, expected [{rows}, {cols}]",
            l.dims()
        );
    }
    Ok(())
}

/// The float dtype (`f32` or `f64`) that all of `args` share, or an error naming the op.
pub(crate) fn float_dtype_of(op: &str, args: &[&CpuStorage]) -> Result<DType> {
    let Some(first) = args.first() else {
        bail!("{op}: no arguments");
    };
    let dt = first.dtype();
    if !matches!(dt, DType::F32 | DType::F64) {
        bail!("{op}: dtype {dt:?} is not supported (f32 or f64)");
    }
    if let Some(other) = args.iter().find(|s| s.dtype() != dt) {
        bail!("{op}: mixed dtypes {dt:?} and {:?}", other.dtype());
    }
    Ok(dt)
}

/// Evaluates `$body` with the type `$T` bound to the float type of `$dt`: `f32` for
/// `DType::F32`, otherwise `f64` (check `$dt` first with [`float_dtype_of`]).
macro_rules! with_float {
    ($dt:expr, $T:ident, $body:expr) => {
        match $dt {
            candle_core::DType::F32 => {
                type $T = f32;
                $body
            }
            _ => {
                type $T = f64;
                $body
            }
        }
    };
}
pub(crate) use with_float;

/// As [`with_float!`] for a `$body` that is a `Vec<$T>`, returned as a [`CpuStorage`].
macro_rules! dispatch {
    ($dt:expr, $T:ident, $body:expr) => {
        $crate::nn::kernels::common::with_float!(
            $dt,
            $T,
            <$T as candle_core::WithDType>::to_cpu_storage_owned($body)
        )
    };
}
pub(crate) use dispatch;

/// The `(rows, cols)` of a 2-d argument.
pub(crate) fn dims2(op: &str, arg: &str, l: &Layout) -> Result<(usize, usize)> {
    match l.dims() {
        [a, b] => Ok((*a, *b)),
        d => bail!("{op}: `{arg}` must be 2-d, got {d:?}"),
    }
}

/// The number of rows of a 2-d argument that must have `cols` columns.
pub(crate) fn rows_of(op: &str, arg: &str, l: &Layout, cols: usize) -> Result<usize> {
    match l.dims() {
        [n, c] if *c == cols => Ok(*n),
        d => bail!("{op}: `{arg}` has shape {d:?}, expected (N, {cols})"),
    }
}

/// Checks that an argument is a flat vector of `len` entries.
pub(crate) fn expect_len(op: &str, arg: &str, l: &Layout, len: usize) -> Result<()> {
    if l.dims() != [len] {
        bail!("{op}: `{arg}` has shape {:?}, expected [{len}]", l.dims());
    }
    Ok(())
}

/// Cuts the flat output of a backward op into consecutive gradients, each shaped like `like`.
pub(crate) fn split_grads<const N: usize>(flat: &Tensor, like: [&Shape; N]) -> Result<[Tensor; N]> {
    let mut off = 0;
    let mut out = Vec::with_capacity(N);
    for shape in like {
        let n = shape.elem_count();
        out.push(flat.narrow(0, off, n)?.reshape(shape)?);
        off += n;
    }
    Ok(out.try_into().unwrap_or_else(|_| unreachable!("N pieces")))
}

/// A fused op on an input `x`, a flat `weight` and an optional flat `bias` (the equivariant
/// linear map and layer norm). [`WeightBias`] presents it to candle as a two-argument op
/// without the bias and a three-argument op with it; both forward to these two methods.
pub(crate) trait WeightBiasOp: Send + Sync + 'static {
    /// The op's name (in errors).
    const NAME: &'static str;

    /// The forward pass, `bias` absent for the two-argument op.
    fn fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        bias: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)>;

    /// `(∂x, ∂weight, ∂bias)` from the output gradient `g` (the two-argument op drops `∂bias`).
    fn grads(&self, x: &Tensor, w: &Tensor, g: &Tensor) -> Result<(Tensor, Tensor, Tensor)>;
}

/// The candle op of a [`WeightBiasOp`].
pub(crate) struct WeightBias<K>(pub K);

impl<K: WeightBiasOp> WeightBias<K> {
    /// Applies the op to contiguous `x`, `weight` and `bias` (two arguments when `bias` is
    /// `None`).
    pub(crate) fn apply(
        self,
        x: &Tensor,
        weight: &Tensor,
        bias: Option<&Tensor>,
    ) -> Result<Tensor> {
        let x = x.contiguous()?;
        let w = weight.contiguous()?;
        match bias {
            Some(b) => x.apply_op3(&w, &b.contiguous()?, self),
            None => x.apply_op2(&w, self),
        }
    }
}

impl<K: WeightBiasOp> CustomOp2 for WeightBias<K> {
    fn name(&self) -> &'static str {
        K::NAME
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.0.fwd(sx, lx, sw, lw, None)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, _) = self.0.grads(x, w, g)?;
        Ok((Some(dx), Some(dw)))
    }
}

impl<K: WeightBiasOp> CustomOp3 for WeightBias<K> {
    fn name(&self) -> &'static str {
        K::NAME
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sb: &CpuStorage,
        lb: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.0.fwd(sx, lx, sw, lw, Some((sb, lb)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, db) = self.0.grads(x, w, g)?;
        Ok((Some(dx), Some(dw), Some(db)))
    }
}

/// Checks the shapes of a [`WeightBiasOp`]'s arguments: `x` `(N, dim)`, `weight` `(n_weight,)`
/// and `bias` `(n_bias,)`; returns `N`.
pub(crate) fn check_weight_bias(
    op: &str,
    lx: &Layout,
    dim: usize,
    lw: &Layout,
    n_weight: usize,
    lb: Option<(&Layout, usize)>,
) -> Result<usize> {
    let n = rows_of(op, "x", lx, dim)?;
    expect_len(op, "weight", lw, n_weight)?;
    if let Some((lb, n_bias)) = lb {
        expect_len(op, "bias", lb, n_bias)?;
    }
    Ok(n)
}

/// Compressed sparse rows: for row `r`, `perm[offsets[r]..offsets[r+1]]` are the edges in it.
#[derive(Debug, Clone)]
pub(crate) struct Csr {
    pub offsets: Vec<usize>,
    pub perm: Vec<u32>,
}

impl Csr {
    fn build(keys: &[u32], n_rows: usize) -> Self {
        let mut offsets = vec![0usize; n_rows + 1];
        for &k in keys {
            offsets[k as usize + 1] += 1;
        }
        for r in 0..n_rows {
            offsets[r + 1] += offsets[r];
        }
        let mut fill = offsets.clone();
        let mut perm = vec![0u32; keys.len()];
        // Counting sort: stable, so edges keep their input order inside a row.
        for (e, &k) in keys.iter().enumerate() {
            perm[fill[k as usize]] = e as u32;
            fill[k as usize] += 1;
        }
        Self { offsets, perm }
    }

    pub fn row(&self, r: usize) -> &[u32] {
        &self.perm[self.offsets[r]..self.offsets[r + 1]]
    }
}

/// Errors building a [`EdgeIndex`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EdgeIndexError {
    /// `src` and `dst` have different lengths.
    #[error("edge list has {src} sources but {dst} destinations")]
    LengthMismatch {
        /// Number of sources.
        src: usize,
        /// Number of destinations.
        dst: usize,
    },
    /// An index is out of range.
    #[error("edge {edge}: {side} index {index} is out of range for {n} nodes")]
    OutOfRange {
        /// Which side (`src` or `dst`).
        side: &'static str,
        /// Edge number.
        edge: usize,
        /// The bad index.
        index: u32,
        /// Number of nodes on that side.
        n: usize,
    },
}

/// A validated edge list between `n_src` source nodes and `n_dst` destination nodes, with the
/// edges grouped by destination and by source (CSR), so that the fused kernels scatter by
/// iterating over nodes in parallel without atomics or races. Build it once per graph and share
/// it (it is cheap to clone: the data is reference counted).
#[derive(Debug, Clone)]
pub struct EdgeIndex {
    pub(crate) inner: Arc<EdgeIndexInner>,
}

#[derive(Debug)]
pub(crate) struct EdgeIndexInner {
    pub src: Vec<u32>,
    pub dst: Vec<u32>,
    pub n_src: usize,
    pub n_dst: usize,
    pub by_dst: Csr,
    pub by_src: Csr,
}

impl EdgeIndex {
    /// Validates `edges` against the node counts and builds the per-node groupings.
    pub fn new(
        edges: &Edges,
        n_src: usize,
        n_dst: usize,
    ) -> std::result::Result<Self, EdgeIndexError> {
        Self::from_parts(edges.src.clone(), edges.dst.clone(), n_src, n_dst)
    }

    /// As [`EdgeIndex::new`], taking the index vectors by value.
    pub fn from_parts(
        src: Vec<u32>,
        dst: Vec<u32>,
        n_src: usize,
        n_dst: usize,
    ) -> std::result::Result<Self, EdgeIndexError> {
        if src.len() != dst.len() {
            return Err(EdgeIndexError::LengthMismatch {
                src: src.len(),
                dst: dst.len(),
            });
        }
        for (side, v, n) in [("src", &src, n_src), ("dst", &dst, n_dst)] {
            if let Some(edge) = v.iter().position(|&i| i as usize >= n) {
                return Err(EdgeIndexError::OutOfRange {
                    side,
                    edge,
                    index: v[edge],
                    n,
                });
            }
        }
        let by_dst = Csr::build(&dst, n_dst);
        let by_src = Csr::build(&src, n_src);
        Ok(Self {
            inner: Arc::new(EdgeIndexInner {
                src,
                dst,
                n_src,
                n_dst,
                by_dst,
                by_src,
            }),
        })
    }

    /// The identity pairing of `n` samples with themselves (edge `e` goes from node `e` to node
    /// `e`): turns the per-edge tensor product into a plain batched tensor product.
    pub fn identity(n: usize) -> Self {
        let v: Vec<u32> = (0..n as u32).collect();
        Self::from_parts(v.clone(), v, n, n).expect("identity edges are in range")
    }

    /// Number of edges.
    pub fn n_edges(&self) -> usize {
        self.inner.src.len()
    }

    /// Number of source nodes.
    pub fn n_src(&self) -> usize {
        self.inner.n_src
    }

    /// Number of destination nodes.
    pub fn n_dst(&self) -> usize {
        self.inner.n_dst
    }

    /// Source node of each edge.
    pub fn src(&self) -> &[u32] {
        &self.inner.src
    }

    /// Destination node of each edge.
    pub fn dst(&self) -> &[u32] {
        &self.inner.dst
    }

    /// In-degree of every destination node.
    pub fn in_degree(&self) -> Vec<usize> {
        self.inner
            .by_dst
            .offsets
            .windows(2)
            .map(|w| w[1] - w[0])
            .collect()
    }
}
