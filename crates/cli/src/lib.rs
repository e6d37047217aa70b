//! # edf-cli
//!
//! The composition root of the Diffusion-EDFs workspace: the pipelines a user runs.
//! `edf train` generates a task's demonstration dataset (scripted demonstrations filtered by the
//! physics evaluator of `edf-sim`) and trains the six models of the task (pick and place ×
//! low-resolution, high-resolution, critic; `edf-model`); `edf eval` samples poses with them
//! (`edf-sampler`), executes the poses in the rapier evaluator, and writes a report.
//! `cargo xtask train` and `cargo xtask eval` run these commands in release mode.
//!
//! **What it owns.** The run directory layout ([`run`]), loading and exporting checkpoints
//! ([`checkpoint`]), the training pipeline ([`train`]) with its progress bars, metrics and loss
//! curves ([`plot`]), the evaluation pipeline ([`eval`]), and inference on a user's own clouds
//! ([`infer`]: `edf infer`, `edf example-clouds`) and over HTTP ([`serve`]: `edf serve`); the
//! SE(3)-DiF baseline's training and policy in the same pipelines ([`se3dif`],
//! `edf train --model se3dif`).
//!
//! **What it is not for.** Maths, models, physics and file formats live in the library crates;
//! this crate only wires them together, so each of them stays usable on its own.
//!
//! **Key design decision.** Everything a run produces lives in one directory, and every file
//! in it is written atomically; an interrupted `edf train` resumes from the last checkpoint of
//! each model, and gives the same result as an uninterrupted run with the same seed.

pub mod checkpoint;
pub mod diagnose;
pub mod eval;
pub mod infer;
pub mod plot;
pub mod pool;
mod progress;
pub mod run;
pub mod se3dif;
pub mod serve;
pub mod train;
