//! The kernels' operation count (`nn::kernels::flops`): an equivariant linear map's forward and
//! backward and a fused tensor product's add exactly the multiply-adds of their definitions.
//! One test in its own binary: the count is process-wide.

#![cfg(feature = "nn")]

use std::sync::Arc;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use edf_equivariant::irreps::Irreps;
use edf_equivariant::nn::EquivariantLinear;
use edf_equivariant::nn::kernels::flops::flops;
use edf_equivariant::nn::kernels::{EdgeIndex, FusedTp, KernelPath, PathMode};

#[test]
fn linear_and_tensor_product_count_their_multiply_adds() {
    let dev = Device::Cpu;
    // 4x0e → 3x0e and 2x1e → 5x1e: 4·3·1 + 2·5·3 = 42 multiply-adds per row.
    let irreps_in: Irreps = "4x0e+2x1e".parse().unwrap();
    let irreps_out: Irreps = "3x0e+5x1e".parse().unwrap();
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F64, &dev);
    let lin = EquivariantLinear::new(&irreps_in, &irreps_out, true, vb).unwrap();
    let rows = 9;
    let x = Var::from_tensor(&Tensor::ones((rows, irreps_in.dim()), DType::F64, &dev).unwrap())
        .unwrap();
    let before = flops();
    let y = lin.forward(x.as_tensor()).unwrap();
    let after_fwd = flops();
    assert_eq!(after_fwd - before, 2 * rows as u64 * 42, "linear forward");
    y.sum_all().unwrap().backward().unwrap();
    // The input gradient and the weight gradient, one pass each.
    assert_eq!(flops() - after_fwd, 4 * rows as u64 * 42, "linear backward");

    // One uvu path 2x1e ⊗ 1x1e → 2x0e (3 nonzero CG entries, the dot product) and one uvw path
    // 2x1e ⊗ 1x0e → 3x1e (3 entries): coupling 3·2 + 3·2 = 12, contraction 2·1 + 2·3·3 = 20.
    let cg = |l1: usize, l2: usize, lo: usize| -> Vec<f64> {
        let (d1, d2, d3) = (2 * l1 + 1, 2 * l2 + 1, 2 * lo + 1);
        let mut c = vec![0.0; d1 * d2 * d3];
        for i in 0..d1 {
            match (l1, l2, lo) {
                (1, 1, 0) => c[(i * d2 + i) * d3] = 1.0,
                (1, 0, 1) => c[i * d3 + i] = 1.0,
                _ => unreachable!("only the two paths of this plan"),
            }
        }
        c
    };
    let paths = [
        KernelPath {
            mode: PathMode::Uvu,
            i1: 0,
            i2: 1,
            i_out: 0,
            path_weight: 1.0,
        },
        KernelPath {
            mode: PathMode::Uvw,
            i1: 0,
            i2: 0,
            i_out: 1,
            path_weight: 1.0,
        },
    ];
    let plan = Arc::new(
        FusedTp::new(&[(2, 1)], &[(1, 0), (1, 1)], &[(2, 0), (3, 1)], &paths, cg).unwrap(),
    );
    let edges = EdgeIndex::from_parts(vec![0, 1, 1, 2], vec![0, 0, 1, 1], 3, 2).unwrap();
    let e = 4u64;
    let x1 = Var::from_tensor(&Tensor::ones((3, 6), DType::F64, &dev).unwrap()).unwrap();
    let x2 = Tensor::ones((4, 4), DType::F64, &dev).unwrap();
    let w = Var::from_tensor(&Tensor::ones((4, plan.weight_numel()), DType::F64, &dev).unwrap())
        .unwrap();
    let before = flops();
    let out = edf_equivariant::nn::kernels::fused_tensor_product(
        x1.as_tensor(),
        &x2,
        w.as_tensor(),
        &plan,
        &edges,
    )
    .unwrap();
    let after_fwd = flops();
    assert_eq!(
        after_fwd - before,
        2 * e * (12 + 20),
        "tensor product forward"
    );
    out.sum_all().unwrap().backward().unwrap();
    // Constant attributes: t again, the input-1 gradient, the output and weight gradients.
    assert_eq!(
        flops() - after_fwd,
        2 * e * (2 * 12 + 2 * 20),
        "tensor product backward"
    );
}
