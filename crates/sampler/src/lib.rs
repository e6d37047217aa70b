//! edf-sampler: Annealed Langevin sampling on SE(3), the low-to-high-resolution cascade and energy-critic ranking.
