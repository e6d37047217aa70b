//! Loading the oracle fixtures (`fixtures/oracle/*.json`) for the oracle tests.
#![allow(dead_code)]

use serde_json::Value;

/// Parses `fixtures/oracle/<name>`.
pub fn load(name: &str) -> Value {
    let path = format!(
        "{}/../../fixtures/oracle/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("reading {path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {path}: {e}"))
}

/// A JSON number.
pub fn f(v: &Value) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("expected a number, got {v}"))
}

/// A JSON array of numbers, flattened to any depth (row-major).
pub fn flat(v: &Value) -> Vec<f64> {
    let mut out = Vec::new();
    fn go(v: &Value, out: &mut Vec<f64>) {
        match v {
            Value::Array(a) => a.iter().for_each(|x| go(x, out)),
            other => out.push(f(other)),
        }
    }
    go(v, &mut out);
    out
}

/// A JSON array of 3-vectors.
pub fn vec3s(v: &Value) -> Vec<[f64; 3]> {
    v.as_array()
        .expect("array of 3-vectors")
        .iter()
        .map(|r| {
            let r = flat(r);
            [r[0], r[1], r[2]]
        })
        .collect()
}

/// Largest absolute difference, with a length check.
pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}
