//! [`PolicyWeights`]: actor, critic and observation normaliser as one versioned safetensors blob.
//!
//! This is what the learner broadcasts and what workers (untrusted peers) send back, so
//! [`PolicyWeights::from_bytes`] never panics: it checks the container, the format version, the
//! architecture in the metadata, then every expected tensor's name, dtype and shape, refuses extra
//! tensors and non-finite values, and only then copies the data.
//!
//! Tensor names (stable, candle-style `actor.0.weight`), with `L` = number of hidden layers:
//!
//! | name                         | shape            | dtype |
//! |------------------------------|------------------|-------|
//! | `actor.{i}.weight` / `.bias` | `[h_i, h_{i-1}]` / `[h_i]` (h_{-1} = obs_dim) | f32 |
//! | `actor.{L}.weight` / `.bias` | `[act_dim, h_{L-1}]` / `[act_dim]` (mean head) | f32 |
//! | `actor.log_std`              | `[act_dim]`      | f32 |
//! | `critic.{i}.weight` / `.bias`| as the actor's   | f32 |
//! | `critic.{L}.weight` / `.bias`| `[1, h_{L-1}]` / `[1]` | f32 |
//! | `obs_rms.mean` / `.var`      | `[obs_dim]`      | f64 |
//! | `obs_rms.count`              | `[1]`            | f64 |
//!
//! The f32 tensors are also the names, shapes and layout of the trainable variables of
//! [`crate::model::ActorCritic`] (a `candle_nn::VarMap` of `candle_nn::Linear` layers, weights
//! `[out, in]`), so loading and saving need neither a renaming nor a transpose.

use crate::config::{Activation, PpoConfig};
use crate::init::orthogonal;
use crate::normalize::RunningMeanStd;
use rand::Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;

/// Version of the byte layout written by [`PolicyWeights::to_bytes`]; bumped on any change.
pub const WEIGHTS_FORMAT_VERSION: u32 = 1;

/// Largest observation or action dimension accepted from bytes (guards allocations).
const MAX_DIM: usize = 1 << 20;

/// Rewrites a safetensors blob's JSON header with its keys sorted, so equal weights give equal
/// bytes. `safetensors::serialize` writes the `__metadata__` map in `HashMap` order, which differs
/// between runs; the tensor data (and their offsets, relative to the end of the header) are kept
/// as they are. The header stays space-padded to a multiple of 8 bytes, as the format asks.
fn canonical_header(blob: Vec<u8>) -> Vec<u8> {
    use std::collections::BTreeMap;
    let n = u64::from_le_bytes(blob[..8].try_into().expect("8-byte length prefix")) as usize;
    let header: BTreeMap<String, serde_json::Value> =
        serde_json::from_slice(&blob[8..8 + n]).expect("safetensors wrote a JSON object");
    // serde_json's own map may keep insertion order (feature `preserve_order`): sort nested maps.
    fn sorted(v: serde_json::Value) -> serde_json::Value {
        match v {
            serde_json::Value::Object(m) => {
                let b: BTreeMap<String, serde_json::Value> =
                    m.into_iter().map(|(k, v)| (k, sorted(v))).collect();
                serde_json::to_value(b).expect("a map of JSON values")
            }
            other => other,
        }
    }
    let header: BTreeMap<String, serde_json::Value> =
        header.into_iter().map(|(k, v)| (k, sorted(v))).collect();
    let mut json = serde_json::to_vec(&header).expect("a map of JSON values");
    while !json.len().is_multiple_of(8) {
        json.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + json.len() + blob.len() - 8 - n);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&blob[8 + n..]);
    out
}

/// Why a weight blob was refused.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// Not a safetensors container (bad header, offsets or truncated data).
    #[error("not a valid safetensors blob: {0}")]
    Container(String),
    /// The metadata is missing a key or has a malformed value.
    #[error("weights metadata `{key}`: {problem}")]
    Metadata {
        /// The metadata key.
        key: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// Written by a different format version.
    #[error("weights format version {found}, this build reads version {expected}")]
    FormatVersion {
        /// Version in the blob.
        found: String,
        /// Version this build understands.
        expected: u32,
    },
    /// An expected tensor is absent.
    #[error("tensor `{0}` is missing")]
    Missing(String),
    /// A tensor that this architecture does not have.
    #[error("unexpected tensor `{0}`")]
    Unexpected(String),
    /// A tensor with the wrong shape or dtype.
    #[error("tensor `{name}`: expected {expected}, found {found}")]
    Shape {
        /// Tensor name.
        name: String,
        /// Expected dtype and shape.
        expected: String,
        /// Found dtype and shape.
        found: String,
    },
    /// A tensor holds NaN or infinity.
    #[error("tensor `{0}` holds a non-finite value")]
    NonFinite(String),
    /// The policy's shape does not match what the caller needs.
    #[error("policy shape mismatch: {0}")]
    Mismatch(String),
}

/// The network's shape: everything needed to rebuild it from bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyArch {
    /// Observation length of one env.
    pub obs_dim: usize,
    /// Action length of one env: one desired speed per AV (a joint action).
    pub act_dim: usize,
    /// Actor hidden widths.
    pub actor_hidden: Vec<usize>,
    /// Critic hidden widths.
    pub critic_hidden: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Normalised observations are clipped to [-obs_clip, obs_clip].
    pub obs_clip: f32,
}

impl PolicyArch {
    /// The architecture a [`PpoConfig`] describes for the given dimensions.
    pub fn from_config(cfg: &PpoConfig, obs_dim: usize, act_dim: usize) -> PolicyArch {
        PolicyArch {
            obs_dim,
            act_dim,
            actor_hidden: cfg.actor_hidden.clone(),
            critic_hidden: cfg.critic_hidden.clone(),
            activation: cfg.activation,
            obs_clip: cfg.obs_clip as f32,
        }
    }

    /// Names and shapes of the f32 parameters, in the canonical order used everywhere
    /// (weights, Adam moments, gradients).
    pub fn param_specs(&self) -> Vec<(String, Vec<usize>)> {
        fn mlp(
            specs: &mut Vec<(String, Vec<usize>)>,
            prefix: &str,
            fan_in: usize,
            hidden: &[usize],
            out: usize,
        ) {
            let mut fan_in = fan_in;
            for (i, &h) in hidden.iter().chain(std::iter::once(&out)).enumerate() {
                specs.push((format!("{prefix}.{i}.weight"), vec![h, fan_in]));
                specs.push((format!("{prefix}.{i}.bias"), vec![h]));
                fan_in = h;
            }
        }
        let mut specs = Vec::new();
        mlp(
            &mut specs,
            "actor",
            self.obs_dim,
            &self.actor_hidden,
            self.act_dim,
        );
        specs.push(("actor.log_std".to_string(), vec![self.act_dim]));
        mlp(&mut specs, "critic", self.obs_dim, &self.critic_hidden, 1);
        specs
    }

    /// Index of `actor.log_std` in [`PolicyArch::param_specs`].
    pub fn log_std_index(&self) -> usize {
        2 * (self.actor_hidden.len() + 1)
    }
}

/// Actor, critic and observation statistics of one policy version.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyWeights {
    /// Policy version (number of updates that produced it); rollouts carry it back.
    pub version: u64,
    /// The network's shape.
    pub arch: PolicyArch,
    /// Parameter data in the order of [`PolicyArch::param_specs`], each row-major.
    pub params: Vec<Vec<f32>>,
    /// Raw-observation statistics the policy normalises with.
    pub obs_rms: RunningMeanStd,
}

impl PolicyWeights {
    /// Fresh weights: orthogonal init (gain sqrt 2 hidden, 0.01 mean head, 1 value head), zero
    /// biases except the mean head's, which is `init_action_mean` so that the initial policy drives
    /// at a sensible speed (see [`crate::policy`]), and log-std `init_log_std`.
    pub fn init(
        cfg: &PpoConfig,
        obs_dim: usize,
        act_dim: usize,
        rng: &mut impl Rng,
    ) -> PolicyWeights {
        let arch = PolicyArch::from_config(cfg, obs_dim, act_dim);
        let specs = arch.param_specs();
        let n_actor_layers = arch.actor_hidden.len() + 1;
        let n_critic_layers = arch.critic_hidden.len() + 1;
        let mut params = Vec::with_capacity(specs.len());
        for (name, shape) in &specs {
            let data = if name == "actor.log_std" {
                vec![cfg.init_log_std; shape[0]]
            } else if name.ends_with(".weight") {
                let layer: usize = name
                    .split('.')
                    .nth(1)
                    .and_then(|s| s.parse().ok())
                    .unwrap_or(0);
                let last = if name.starts_with("actor") {
                    n_actor_layers
                } else {
                    n_critic_layers
                } - 1;
                let gain = match (layer == last, name.starts_with("actor")) {
                    (false, _) => 2f64.sqrt(),
                    (true, true) => 0.01,
                    (true, false) => 1.0,
                };
                orthogonal(shape[0], shape[1], gain, rng)
            } else if *name == format!("actor.{}.bias", n_actor_layers - 1) {
                vec![cfg.init_action_mean; shape[0]]
            } else {
                vec![0.0; shape[0]]
            };
            params.push(data);
        }
        PolicyWeights {
            version: 0,
            arch,
            params,
            obs_rms: RunningMeanStd::new(obs_dim),
        }
    }

    /// Serialises to a safetensors blob with the format and policy versions in its metadata.
    pub fn to_bytes(&self) -> Vec<u8> {
        let specs = self.arch.param_specs();
        let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> =
            Vec::with_capacity(specs.len() + 3);
        for ((name, shape), data) in specs.into_iter().zip(&self.params) {
            owned.push((
                name,
                Dtype::F32,
                shape,
                data.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ));
        }
        let f64_bytes = |v: &[f64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let d = self.arch.obs_dim;
        owned.push((
            "obs_rms.mean".into(),
            Dtype::F64,
            vec![d],
            f64_bytes(&self.obs_rms.mean),
        ));
        owned.push((
            "obs_rms.var".into(),
            Dtype::F64,
            vec![d],
            f64_bytes(&self.obs_rms.var),
        ));
        owned.push((
            "obs_rms.count".into(),
            Dtype::F64,
            vec![1],
            f64_bytes(&[self.obs_rms.count]),
        ));
        let views: Vec<(String, TensorView<'_>)> = owned
            .iter()
            .map(|(n, dt, s, b)| {
                (
                    n.clone(),
                    TensorView::new(*dt, s.clone(), b).expect("shape matches data"),
                )
            })
            .collect();
        let join = |h: &[usize]| {
            h.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(",")
        };
        let meta: HashMap<String, String> = [
            ("format_version", WEIGHTS_FORMAT_VERSION.to_string()),
            ("policy_version", self.version.to_string()),
            ("obs_dim", self.arch.obs_dim.to_string()),
            ("act_dim", self.arch.act_dim.to_string()),
            ("actor_hidden", join(&self.arch.actor_hidden)),
            ("critic_hidden", join(&self.arch.critic_hidden)),
            ("activation", self.arch.activation.as_str().to_string()),
            ("obs_clip", self.arch.obs_clip.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let blob = safetensors::serialize(views, Some(meta))
            .expect("serialising in-memory tensors cannot fail");
        canonical_header(blob)
    }

    /// Parses and checks a blob written by [`PolicyWeights::to_bytes`]. Never panics.
    pub fn from_bytes(bytes: &[u8]) -> Result<PolicyWeights, WeightsError> {
        let st =
            SafeTensors::deserialize(bytes).map_err(|e| WeightsError::Container(e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| WeightsError::Container(e.to_string()))?;
        let empty = HashMap::new();
        let meta = header.metadata().as_ref().unwrap_or(&empty);
        let get = |key: &'static str| {
            meta.get(key).ok_or(WeightsError::Metadata {
                key,
                problem: "missing".into(),
            })
        };
        let format = get("format_version")?;
        if format.parse::<u32>().ok() != Some(WEIGHTS_FORMAT_VERSION) {
            return Err(WeightsError::FormatVersion {
                found: format.clone(),
                expected: WEIGHTS_FORMAT_VERSION,
            });
        }
        let parse_u64 = |key: &'static str| -> Result<u64, WeightsError> {
            let s = get(key)?;
            s.parse::<u64>().map_err(|_| WeightsError::Metadata {
                key,
                problem: format!("`{s}` is not an integer"),
            })
        };
        let parse_dim = |key: &'static str| -> Result<usize, WeightsError> {
            let v = parse_u64(key)?;
            if v == 0 || v > MAX_DIM as u64 {
                return Err(WeightsError::Metadata {
                    key,
                    problem: format!("{v} is not in 1..={MAX_DIM}"),
                });
            }
            Ok(v as usize)
        };
        let parse_hidden = |key: &'static str| -> Result<Vec<usize>, WeightsError> {
            let s = get(key)?;
            let bad = || WeightsError::Metadata {
                key,
                problem: format!("`{s}` is not 1 to 8 widths in 1..=4096"),
            };
            let h: Vec<usize> = s
                .split(',')
                .map(|x| x.trim().parse::<usize>())
                .collect::<Result<_, _>>()
                .map_err(|_| bad())?;
            if h.is_empty() || h.len() > 8 || h.iter().any(|&x| x == 0 || x > 4096) {
                return Err(bad());
            }
            Ok(h)
        };
        let version = parse_u64("policy_version")?;
        let activation_s = get("activation")?;
        let activation = Activation::parse(activation_s).ok_or(WeightsError::Metadata {
            key: "activation",
            problem: format!("`{activation_s}` is not tanh or relu"),
        })?;
        let clip_s = get("obs_clip")?;
        let obs_clip = clip_s
            .parse::<f32>()
            .ok()
            .filter(|c| c.is_finite() && *c > 0.0)
            .ok_or(WeightsError::Metadata {
                key: "obs_clip",
                problem: format!("`{clip_s}` is not a positive number"),
            })?;
        let arch = PolicyArch {
            obs_dim: parse_dim("obs_dim")?,
            act_dim: parse_dim("act_dim")?,
            actor_hidden: parse_hidden("actor_hidden")?,
            critic_hidden: parse_hidden("critic_hidden")?,
            activation,
            obs_clip,
        };

        let specs = arch.param_specs();
        let mut expected: Vec<(String, Dtype, Vec<usize>)> = specs
            .iter()
            .map(|(n, s)| (n.clone(), Dtype::F32, s.clone()))
            .collect();
        expected.push(("obs_rms.mean".into(), Dtype::F64, vec![arch.obs_dim]));
        expected.push(("obs_rms.var".into(), Dtype::F64, vec![arch.obs_dim]));
        expected.push(("obs_rms.count".into(), Dtype::F64, vec![1]));
        for name in st.names() {
            if !expected.iter().any(|(n, _, _)| n == name) {
                return Err(WeightsError::Unexpected(name.to_string()));
            }
        }
        let mut f32s = Vec::with_capacity(specs.len());
        let mut f64s = Vec::with_capacity(3);
        for (name, dtype, shape) in &expected {
            let view = st
                .tensor(name)
                .map_err(|_| WeightsError::Missing(name.clone()))?;
            if view.dtype() != *dtype || view.shape() != shape.as_slice() {
                return Err(WeightsError::Shape {
                    name: name.clone(),
                    expected: format!("{dtype:?} {shape:?}"),
                    found: format!("{:?} {:?}", view.dtype(), view.shape()),
                });
            }
            let data = view.data();
            if *dtype == Dtype::F32 {
                let v: Vec<f32> = data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(WeightsError::NonFinite(name.clone()));
                }
                f32s.push(v);
            } else {
                let v: Vec<f64> = data
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                    .collect();
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(WeightsError::NonFinite(name.clone()));
                }
                f64s.push(v);
            }
        }
        let count = f64s[2][0];
        let mut f64s = f64s.into_iter();
        let (mean, var) = (
            f64s.next().unwrap_or_default(),
            f64s.next().unwrap_or_default(),
        );
        let obs_rms = RunningMeanStd { mean, var, count };
        if !obs_rms.is_valid() {
            return Err(WeightsError::Mismatch(
                "observation statistics have a negative variance or count".into(),
            ));
        }
        Ok(PolicyWeights {
            version,
            arch,
            params: f32s,
            obs_rms,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngCore, SeedableRng};

    fn sample() -> PolicyWeights {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut w = PolicyWeights::init(&PpoConfig::default(), 7, 2, &mut rng);
        w.version = 42;
        w.obs_rms.update(&[
            0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.3, 0.2, 0.1, 0.9, 0.8, 0.7, 0.1,
        ]);
        w
    }

    #[test]
    fn round_trip_is_exact() {
        let w = sample();
        let back = PolicyWeights::from_bytes(&w.to_bytes()).unwrap();
        assert_eq!(back, w);
        assert_eq!(back.version, 42);
    }

    #[test]
    fn equal_weights_give_equal_bytes() {
        // Each `to_bytes` builds a fresh HashMap (a fresh random seed): without the canonical
        // header the metadata order, hence the bytes, would differ between calls.
        let w = sample();
        let first = w.to_bytes();
        for _ in 0..20 {
            assert_eq!(w.clone().to_bytes(), first);
        }
        let n = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize;
        assert_eq!(n % 8, 0);
        let header = std::str::from_utf8(&first[8..8 + n]).unwrap();
        let meta_at = header.find("__metadata__").unwrap();
        assert!(header.find("actor.0.bias").unwrap() > meta_at, "{header}");
        assert!(header.find("\"act_dim\"").unwrap() < header.find("\"obs_dim\"").unwrap());
    }

    #[test]
    fn init_biases_the_mean_head_and_log_std() {
        let w = sample();
        let specs = w.arch.param_specs();
        let head = specs.iter().position(|(n, _)| n == "actor.2.bias").unwrap();
        assert_eq!(w.params[head], vec![0.75, 0.75]);
        assert_eq!(w.params[w.arch.log_std_index()], vec![-1.0, -1.0]);
        assert_eq!(specs[w.arch.log_std_index()].0, "actor.log_std");
    }

    #[test]
    fn malformed_bytes_are_rejected_without_panic() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        // Random bytes of many lengths, including a plausible header length prefix.
        for len in [0usize, 1, 7, 8, 9, 16, 100, 4096] {
            for _ in 0..20 {
                let mut b = vec![0u8; len];
                rng.fill_bytes(&mut b);
                if len >= 8 && rng.next_u32() % 2 == 0 {
                    b[..8].copy_from_slice(&((len as u64).saturating_sub(8)).to_le_bytes());
                }
                assert!(PolicyWeights::from_bytes(&b).is_err());
            }
        }
        // Truncations and bit flips of a valid blob.
        let good = sample().to_bytes();
        for cut in [1, 8, 100, good.len() / 2, good.len() - 1] {
            assert!(
                PolicyWeights::from_bytes(&good[..cut]).is_err(),
                "cut {cut}"
            );
        }
        for _ in 0..300 {
            let mut b = good.clone();
            let i = (rng.next_u64() as usize) % b.len();
            b[i] ^= 1 << (rng.next_u32() % 8);
            let _ = PolicyWeights::from_bytes(&b); // may parse (a flipped mantissa bit), must not panic
        }
    }

    fn reserialise(
        w: &PolicyWeights,
        edit: impl FnOnce(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>, &mut HashMap<String, String>),
    ) -> Vec<u8> {
        let bytes = w.to_bytes();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let mut meta = header.metadata().clone().unwrap();
        let mut owned: Vec<_> = st
            .tensors()
            .into_iter()
            .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
            .collect();
        edit(&mut owned, &mut meta);
        let views: Vec<_> = owned
            .iter()
            .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
            .collect();
        safetensors::serialize(views, Some(meta)).unwrap()
    }

    #[test]
    fn wrong_names_shapes_and_versions_are_rejected_clearly() {
        let w = sample();
        let renamed = reserialise(&w, |t, _| t[0].0 = "actor.0.weights".into());
        let e = PolicyWeights::from_bytes(&renamed).unwrap_err().to_string();
        assert!(e.contains("actor.0.weights"), "{e}");
        let reshaped = reserialise(&w, |t, _| {
            let i = t.iter().position(|x| x.0 == "critic.2.bias").unwrap();
            t[i].2 = vec![1, 1];
        });
        let e = PolicyWeights::from_bytes(&reshaped)
            .unwrap_err()
            .to_string();
        assert!(e.contains("critic.2.bias") && e.contains("expected"), "{e}");
        let dropped = reserialise(&w, |t, _| t.retain(|x| x.0 != "actor.log_std"));
        assert!(
            PolicyWeights::from_bytes(&dropped)
                .unwrap_err()
                .to_string()
                .contains("actor.log_std")
        );
        let wrong_dims = reserialise(&w, |_, m| {
            m.insert("obs_dim".into(), "8".into());
        });
        assert!(matches!(
            PolicyWeights::from_bytes(&wrong_dims),
            Err(WeightsError::Shape { .. })
        ));
        let future = reserialise(&w, |_, m| {
            m.insert("format_version".into(), "99".into());
        });
        let e = PolicyWeights::from_bytes(&future).unwrap_err().to_string();
        assert!(e.contains("99"), "{e}");
        // Name the tensors: `SafeTensors::tensors` comes back in HashMap order, so `t[0]` may be
        // an f64 tensor, where an f32 NaN pattern in the low bytes is a finite number.
        let nan = reserialise(&w, |t, _| {
            let i = t.iter().position(|x| x.0 == "actor.0.weight").unwrap();
            t[i].3[..4].copy_from_slice(&f32::NAN.to_le_bytes())
        });
        match PolicyWeights::from_bytes(&nan) {
            Err(WeightsError::NonFinite(name)) => assert_eq!(name, "actor.0.weight"),
            other => panic!("expected NonFinite(actor.0.weight), got {other:?}"),
        }
        let inf_var = reserialise(&w, |t, _| {
            let i = t.iter().position(|x| x.0 == "obs_rms.var").unwrap();
            t[i].3[..8].copy_from_slice(&f64::INFINITY.to_le_bytes())
        });
        match PolicyWeights::from_bytes(&inf_var) {
            Err(WeightsError::NonFinite(name)) => assert_eq!(name, "obs_rms.var"),
            other => panic!("expected NonFinite(obs_rms.var), got {other:?}"),
        }
        let huge = reserialise(&w, |_, m| {
            m.insert("actor_hidden".into(), "64,99999999999".into());
        });
        assert!(matches!(
            PolicyWeights::from_bytes(&huge),
            Err(WeightsError::Metadata { .. })
        ));
    }
}
