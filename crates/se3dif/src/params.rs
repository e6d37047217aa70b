//! Parameter storage: a candle `VarBuilder` backend that creates every missing parameter from a
//! generator seeded by `(seed, parameter name)`, so initialization is deterministic by seed and
//! independent of construction order, and never touches a global RNG.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Shape, Tensor, Var, bail};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Names of parameters that are fixed buffers, not trained (the Gaussian-Fourier frequencies).
pub const FROZEN_SUFFIX: &str = "fourier.freq";

/// The model's variables, by full path (`encoder.block_0.fc_0.weight`, ...).
#[derive(Clone)]
pub struct ParamStore {
    vars: Arc<Mutex<HashMap<String, Var>>>,
    seed: u64,
    /// When set, a missing parameter is an error (loading a checkpoint).
    strict: bool,
}

impl ParamStore {
    /// An empty store initializing missing parameters from `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            vars: Arc::new(Mutex::new(HashMap::new())),
            seed,
            strict: false,
        }
    }

    /// A store holding exactly `tensors`; building a model over it fails on any parameter it
    /// lacks.
    pub fn from_tensors(tensors: HashMap<String, Tensor>) -> candle_core::Result<Self> {
        let mut vars = HashMap::new();
        for (k, t) in tensors {
            vars.insert(k, Var::from_tensor(&t)?);
        }
        Ok(Self {
            vars: Arc::new(Mutex::new(vars)),
            seed: 0,
            strict: true,
        })
    }

    /// A [`VarBuilder`] over this store.
    pub fn var_builder(&self, dtype: DType, dev: &Device) -> VarBuilder<'static> {
        VarBuilder::from_backend(Box::new(self.clone()), dtype, dev.clone())
    }

    /// All variables, sorted by name.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let data = self.vars.lock().expect("param store lock");
        let mut v: Vec<_> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// The trainable variables whose names start with `prefix`, sorted by name.
    pub fn trainable(&self, prefix: &str) -> Vec<Var> {
        self.named_vars()
            .into_iter()
            .filter(|(k, _)| k.starts_with(prefix) && !k.ends_with(FROZEN_SUFFIX))
            .map(|(_, v)| v)
            .collect()
    }

    /// [`ParamStore::trainable`] with the variables' names.
    pub fn trainable_named(&self, prefix: &str) -> Vec<(String, Var)> {
        self.named_vars()
            .into_iter()
            .filter(|(k, _)| k.starts_with(prefix) && !k.ends_with(FROZEN_SUFFIX))
            .collect()
    }

    /// Copies of all tensors by name (for saving).
    pub fn tensors(&self) -> HashMap<String, Tensor> {
        self.named_vars()
            .into_iter()
            .map(|(k, v)| (k, v.as_tensor().clone()))
            .collect()
    }

    /// Number of scalar parameters.
    pub fn parameter_count(&self) -> usize {
        self.named_vars()
            .iter()
            .map(|(_, v)| v.as_tensor().elem_count())
            .sum()
    }
}

/// FNV-1a, so each parameter's stream depends only on its name.
fn name_hash(name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// A standard normal draw by Box–Muller (`1 − u` keeps the logarithm finite).
pub fn standard_normal(rng: &mut impl Rng) -> f64 {
    let u: f64 = rng.random();
    let v: f64 = rng.random();
    (-2.0 * (1.0 - u).ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

impl SimpleBackend for ParamStore {
    fn get(
        &self,
        s: Shape,
        name: &str,
        h: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let mut data = self.vars.lock().expect("param store lock");
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                bail!(
                    "parameter `{name}` has shape {:?}, expected {:?}",
                    v.shape(),
                    s
                );
            }
            return v.as_tensor().to_dtype(dtype);
        }
        if self.strict {
            bail!("parameter `{name}` is missing");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ name_hash(name));
        let n = s.elem_count();
        let vals: Vec<f64> = match h {
            Init::Const(c) => vec![c; n],
            Init::Randn { mean, stdev } => (0..n)
                .map(|_| mean + stdev * standard_normal(&mut rng))
                .collect(),
            Init::Uniform { lo, up } => (0..n)
                .map(|_| lo + (up - lo) * rng.random::<f64>())
                .collect(),
            other => bail!("unsupported init {other:?} for `{name}`"),
        };
        let t = Tensor::from_vec(vals, s, dev)?.to_dtype(dtype)?;
        let v = Var::from_tensor(&t)?;
        let out = v.as_tensor().clone();
        data.insert(name.to_string(), v);
        Ok(out)
    }

    fn get_unchecked(
        &self,
        name: &str,
        dtype: DType,
        _dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let data = self.vars.lock().expect("param store lock");
        match data.get(name) {
            Some(v) => v.as_tensor().to_dtype(dtype),
            None => bail!("parameter `{name}` not found"),
        }
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.vars
            .lock()
            .expect("param store lock")
            .contains_key(name)
    }
}
