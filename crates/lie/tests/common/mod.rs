//! Helpers shared by the integration tests.
#![allow(dead_code)]

use nalgebra::{Matrix3, Matrix4, Matrix6, Vector3};
use serde_json::Value;

/// Loads a file of `fixtures/oracle/`.
pub fn oracle(name: &str) -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/oracle/").to_owned() + name;
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

pub fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

pub fn vec_f(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(f).collect()
}

pub fn v3(v: &Value) -> Vector3<f64> {
    let x = vec_f(v);
    Vector3::new(x[0], x[1], x[2])
}

pub fn m3(v: &Value) -> Matrix3<f64> {
    let rows: Vec<Vec<f64>> = v.as_array().unwrap().iter().map(vec_f).collect();
    Matrix3::from_fn(|i, j| rows[i][j])
}

pub fn m4(v: &Value) -> Matrix4<f64> {
    let rows: Vec<Vec<f64>> = v.as_array().unwrap().iter().map(vec_f).collect();
    Matrix4::from_fn(|i, j| rows[i][j])
}

pub fn m6(v: &Value) -> Matrix6<f64> {
    let rows: Vec<Vec<f64>> = v.as_array().unwrap().iter().map(vec_f).collect();
    Matrix6::from_fn(|i, j| rows[i][j])
}
