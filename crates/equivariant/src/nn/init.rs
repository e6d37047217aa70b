//! Deterministic parameter initialization: a candle `VarBuilder` backend that creates every
//! missing parameter from a seeded generator keyed by the parameter's full path, so a model
//! initializes identically whatever order its layers are built in, and never calls a global RNG.

use candle_core::{DType, Device, Result, Shape, Tensor, Var, bail};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A [`VarMap`] whose missing variables are initialized from `seed` and the variable name.
///
/// Supported hints: `Init::Const`, `Init::Randn` and `Init::Uniform` (the layers of this crate use
/// only these). Variables already in the map (for example loaded from a checkpoint) are returned
/// as they are, after a shape check.
#[derive(Clone)]
pub struct SeededVarMap {
    /// The variables (trainable; save them with [`VarMap::save`]).
    pub varmap: VarMap,
    seed: u64,
}

impl SeededVarMap {
    /// An empty map initializing from `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            varmap: VarMap::new(),
            seed,
        }
    }

    /// A [`VarBuilder`] over this map.
    pub fn var_builder(&self, dtype: DType, dev: &Device) -> VarBuilder<'static> {
        VarBuilder::from_backend(Box::new(self.clone()), dtype, dev.clone())
    }
}

/// FNV-1a, so the stream of each parameter depends only on its name.
fn name_hash(name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// A standard normal draw (Box–Muller; `1 − u` keeps the logarithm finite).
pub(crate) fn standard_normal(rng: &mut impl Rng) -> f64 {
    let u: f64 = rng.random();
    let v: f64 = rng.random();
    (-2.0 * (1.0 - u).ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

/// Draws `n` values for an init hint from a generator seeded by `(seed, name)`.
pub fn init_values(seed: u64, name: &str, n: usize, init: Init) -> Result<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ name_hash(name));
    Ok(match init {
        Init::Const(c) => vec![c; n],
        Init::Randn { mean, stdev } => (0..n)
            .map(|_| mean + stdev * standard_normal(&mut rng))
            .collect(),
        Init::Uniform { lo, up } => (0..n)
            .map(|_| lo + (up - lo) * rng.random::<f64>())
            .collect(),
        other => bail!("SeededVarMap: unsupported init {other:?} for `{name}`"),
    })
}

impl SimpleBackend for SeededVarMap {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut data = self.varmap.data().lock().expect("varmap lock");
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                bail!(
                    "parameter `{name}` has shape {:?}, expected {:?}",
                    v.shape(),
                    s
                );
            }
            return Ok(v.as_tensor().clone());
        }
        let vals = init_values(self.seed, name, s.elem_count(), h)?;
        let t = Tensor::from_vec(vals, s, dev)?.to_dtype(dtype)?;
        let v = Var::from_tensor(&t)?;
        let out = v.as_tensor().clone();
        data.insert(name.to_string(), v);
        Ok(out)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        let data = self.varmap.data().lock().expect("varmap lock");
        match data.get(name) {
            Some(v) => Ok(v.as_tensor().clone()),
            None => bail!("parameter `{name}` not found"),
        }
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.varmap
            .data()
            .lock()
            .expect("varmap lock")
            .contains_key(name)
    }
}
