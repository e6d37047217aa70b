//! `cg.json`: e3nn's real Clebsch–Gordan tensors (`wigner_3j`) for all l ≤ 3, signs included.

mod oracle_util;

use edf_equivariant::cg::wigner_3j;
use oracle_util::{flat, load, max_abs_diff};

#[test]
fn all_tensors_match_e3nn_with_signs() {
    let d = load("cg.json");
    let tensors = d["tensors"].as_array().unwrap();
    assert_eq!(tensors.len(), 34);
    for t in tensors {
        let l = [&t["l1"], &t["l2"], &t["l3"]].map(|v| v.as_u64().unwrap() as u32);
        let ours = wigner_3j(l[0], l[1], l[2]).expect("triangle rule holds");
        let shape: Vec<usize> = flat(&t["shape"]).iter().map(|&x| x as usize).collect();
        assert_eq!(ours.shape.to_vec(), shape, "{l:?}");
        let err = max_abs_diff(&ours.data, &flat(&t["C"]));
        assert!(err < 1e-13, "{l:?}: error {err:e}");
    }
}

#[test]
fn triangle_rule_violations_have_no_tensor() {
    assert!(wigner_3j(1, 1, 3).is_none());
    assert!(wigner_3j(4, 1, 2).is_none());
}
