//! Loading a DINOv3 checkpoint (f32, f64, f16 or bf16 safetensors, any of the three layouts)
//! onto the device: the configuration is inferred from the tensors (and a transformers
//! `config.json` where one is given), every tensor is checked by name and shape before anything is
//! uploaded, and q/k/v are fused into one qkv matrix per block.

use std::collections::HashSet;

use b3d_engine::rng::Rng;
use b3d_engine::{Gpu, Tensor};
use safetensors::Dtype;

use super::config::{Config, Ffn};
use super::error::Dinov3Error;
use super::hf_config::{HfConfig, TensorFacts};
use super::layout::{part, Layout, Names};
use crate::weights::{Shape, WeightsError, WeightsFile};

/// How the weight matrices are stored on the device (vectors are always f32).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// f16 when the file stores 16-bit matrices (f16 or bf16), else f32.
    #[default]
    Auto,
    /// f32 matrices.
    F32,
    /// IEEE half matrices (packed two per word): half the memory.
    F16,
}

/// Options for [`super::Dinov3::load_with`].
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Attention heads; `None` takes them from the config, else infers them (from Meta's stored
    /// RoPE periods, else head_dim 64, or 128 for the 7B's width 4096, as in every released
    /// variant) and reports the guess in [`LoadInfo::assumed`].
    pub heads: Option<usize>,
    /// Storage of the weight matrices on the device.
    pub precision: Precision,
    /// A transformers config to apply; `None` makes [`super::Dinov3::load_with`] read the
    /// `config.json` beside a transformers-layout file, when there is one.
    pub config: Option<HfConfig>,
}

/// Weights of one FFN.
pub(crate) enum FfnWeights {
    /// fc1 (+bias), fc2 (+bias).
    Mlp { fc1: (Tensor, Tensor), fc2: (Tensor, Tensor) },
    /// w1 (SiLU branch), w2, w3, each with bias.
    SwiGlu { w1: (Tensor, Tensor), w2: (Tensor, Tensor), w3: (Tensor, Tensor) },
}

/// Device weights of one block.
pub(crate) struct BlockWeights {
    pub norm1: (Tensor, Tensor),
    /// `[3D, D]`, rows (q, k, v) × (head, channel).
    pub qkv_w: Tensor,
    /// `[3D]` with the K third zero (DINOv3 masks the K bias), absent for the 7B.
    pub qkv_b: Option<Tensor>,
    pub o: (Tensor, Tensor),
    pub ls1: Tensor,
    pub norm2: (Tensor, Tensor),
    pub ffn: FfnWeights,
    pub ls2: Tensor,
}

/// All device weights of a backbone.
pub(crate) struct Weights {
    /// `[1, 1 + R, D]`: CLS then the register tokens.
    pub prefix_tokens: Tensor,
    pub patch_w: Tensor,
    pub patch_b: Tensor,
    /// RoPE periods (`head_dim / 4`), stored or computed from the base.
    pub periods: Vec<f32>,
    pub blocks: Vec<BlockWeights>,
    pub norm: (Tensor, Tensor),
}

/// What was loaded: layout, prefix, configuration, where it came from and storage.
#[derive(Clone, Debug)]
pub struct LoadInfo {
    /// The naming layout found.
    pub layout: Layout,
    /// Prefix of the backbone's tensors in the file.
    pub prefix: String,
    /// The configuration inferred from the tensors (and the config, when there is one).
    pub config: Config,
    /// True when the matrices live on the device as f16.
    pub f16: bool,
    /// True when the file stores RoPE periods (which are then used instead of recomputed ones).
    pub stored_periods: bool,
    /// The transformers config applied, if any.
    pub config_file: Option<String>,
    /// Settings neither the tensors nor a config gave, each as `key: value assumed (why)`.
    pub assumed: Vec<String>,
}

/// Infer the configuration, check every tensor, then upload. `find_config` is asked for the
/// transformers config beside the file when the file has transformers names and `opts` gives none.
pub(crate) fn load(
    gpu: &Gpu,
    r: &WeightsFile<'_>,
    opts: &LoadOptions,
    find_config: impl FnOnce() -> Result<Option<HfConfig>, Dinov3Error>,
) -> Result<(Weights, LoadInfo), Dinov3Error> {
    let file = r.file();
    let all: Vec<&str> = r.names().iter().map(String::as_str).collect();
    let names = Names::detect(&all).map_err(|detail| Dinov3Error::Layout { file: file.into(), detail })?;
    let hf = match &opts.config {
        Some(c) => Some(c.clone()),
        None if names.layout == Layout::Hf => find_config()?,
        None => None,
    };
    let (config, assumed) = infer_config(r, &names, &all, opts, hf.as_ref())?;
    config.validate().map_err(|detail| Dinov3Error::Invalid { file: file.into(), detail })?;
    check(r, &names, &config, &all)?;

    let sixteen = matches!(r.get(&names.patch_weight()).map(|v| v.dtype()), Some(Dtype::F16 | Dtype::BF16));
    let f16 = match opts.precision {
        Precision::Auto => sixteen,
        Precision::F32 => false,
        Precision::F16 => true,
    };
    let up = Uploader { gpu, r, f16 };
    let stored_periods = names.periods().is_some_and(|p| r.contains(&p));
    let weights = upload(&up, &names, &config)?;
    let info = LoadInfo {
        layout: names.layout,
        prefix: names.prefix.clone(),
        config,
        f16,
        stored_periods,
        config_file: hf.map(|c| c.file),
        assumed,
    };
    Ok((weights, info))
}

/// Shape of a tensor needed to infer the configuration, checked against `pattern`.
fn probe(r: &WeightsFile<'_>, name: &str, pattern: impl Into<Shape>) -> Result<Vec<usize>, WeightsError> {
    Ok(r.require::<f32>(name, pattern)?.shape().to_vec())
}

fn floats(r: &WeightsFile<'_>, name: &str) -> Result<Vec<f32>, WeightsError> {
    r.values(name, Shape::any())
}

fn optional_floats(r: &WeightsFile<'_>, name: &str) -> Result<Option<Vec<f32>>, WeightsError> {
    Ok(r.read_optional(name, Shape::any())?.map(|(_, v)| v))
}

fn infer_config(
    r: &WeightsFile<'_>,
    names: &Names,
    all: &[&str],
    opts: &LoadOptions,
    hf: Option<&HfConfig>,
) -> Result<(Config, Vec<String>), Dinov3Error> {
    let cls = probe(r, &names.cls(), "[1, 1, D]")?;
    let d = cls[2];
    let reg = probe(r, &names.registers(), format!("[1, R, D={d}]"))?;
    let pw = probe(r, &names.patch_weight(), format!("[D={d}, C, P, P]"))?;
    if pw[2] != pw[3] {
        return Err(WeightsError::Shape {
            file: r.file().into(),
            tensor: names.patch_weight(),
            found: pw,
            expected: format!("[D={d}, C, P, P] (square patches)"),
        }
        .into());
    }
    let layers = names.block_count(all);
    if layers == 0 {
        return Err(WeightsError::MissingTensor {
            file: r.file().into(),
            tensor: names.block(0, part::NORM1_W, Ffn::Mlp),
            expected: format!("[{d}]"),
            dtype: <f32 as crate::weights::Element>::ACCEPTS,
        }
        .into());
    }
    let ffn = if r.contains(&names.block(0, part::GATE_W, Ffn::SwiGlu)) { Ffn::SwiGlu } else { Ffn::Mlp };
    let up = probe(r, &names.block(0, part::UP_W, ffn), format!("[H, D={d}]"))?;
    let qkv_bias = match names.layout {
        Layout::Meta => r.contains(&names.block(0, part::QKV_B, ffn)),
        _ => r.contains(&names.block(0, part::Q_B, ffn)) || r.contains(&names.block(0, part::V_B, ffn)),
    };
    let stored = names.periods().and_then(|p| r.shape(&p).map(<[usize]>::to_vec));
    let facts = TensorFacts {
        heads_option: opts.heads,
        // Meta stores head_dim / 4 periods.
        heads_from_periods: match &stored {
            Some(s) if s.len() == 1 && s[0] > 0 && d.is_multiple_of(4 * s[0]) => Some(d / (4 * s[0])),
            _ => None,
        },
        stored_periods: stored.is_some(),
        key_bias: names.layout != Layout::Meta && r.contains(&names.block(0, part::K_B, ffn)),
    };
    let mut cfg = Config {
        hidden: d,
        layers,
        heads: opts.heads.or(facts.heads_from_periods).unwrap_or_else(|| Config::default_heads(d)),
        intermediate: up[0],
        ffn,
        registers: reg[1],
        patch: pw[2],
        channels: pw[1],
        eps: 1e-5,
        rope_base: 100.0,
        qkv_bias,
    };
    if let Some(hf) = hf {
        hf.apply(&mut cfg, &facts)?;
    }
    let assumed = HfConfig::missing(hf, &cfg, &facts);
    Ok((cfg, assumed))
}

/// Every expected tensor present (unless optional) with its shape and a float dtype, and no
/// tensor under the prefix that the model would silently ignore.
fn check(r: &WeightsFile<'_>, names: &Names, cfg: &Config, all: &[&str]) -> Result<(), Dinov3Error> {
    let expected = names.expected(cfg);
    for e in &expected {
        if e.required {
            r.require::<f32>(&e.name, &e.shape)?;
        } else {
            r.find::<f32>(&e.name, &e.shape)?;
        }
    }
    let known: HashSet<&str> = expected.iter().map(|e| e.name.as_str()).collect();
    let extra = all.iter().find(|n| n.starts_with(names.prefix.as_str()) && !known.contains(**n));
    if let Some(n) = extra {
        return Err(Dinov3Error::ExtraTensor {
            file: r.file().into(),
            tensor: n.to_string(),
            found: r.shape(n).map(<[usize]>::to_vec).unwrap_or_default(),
            layout: names.layout.name(),
        });
    }
    Ok(())
}

struct Uploader<'a, 'b> {
    gpu: &'a Gpu,
    r: &'a WeightsFile<'b>,
    f16: bool,
}

impl Uploader<'_, '_> {
    fn vector(&self, name: &str) -> Result<Tensor, Dinov3Error> {
        let v = floats(self.r, name)?;
        Ok(Tensor::from_f32(self.gpu, &[v.len()], &v)?)
    }

    fn matrix_data(&self, shape: &[usize], data: &[f32]) -> Result<Tensor, Dinov3Error> {
        Ok(if self.f16 {
            Tensor::from_f32_as_f16(self.gpu, shape, data)?
        } else {
            Tensor::from_f32(self.gpu, shape, data)?
        })
    }

    fn matrix(&self, name: &str, shape: &[usize]) -> Result<Tensor, Dinov3Error> {
        let v = floats(self.r, name)?;
        self.matrix_data(shape, &v)
    }

    fn linear(&self, w: &str, b: &str, shape: [usize; 2]) -> Result<(Tensor, Tensor), Dinov3Error> {
        Ok((self.matrix(w, &shape)?, self.vector(b)?))
    }
}

fn upload(up: &Uploader, names: &Names, cfg: &Config) -> Result<Weights, Dinov3Error> {
    let (d, h) = (cfg.hidden, cfg.intermediate);
    let r = up.r;
    let mut prefix = floats(r, &names.cls())?;
    prefix.extend(floats(r, &names.registers())?);
    let prefix_tokens = Tensor::from_f32(up.gpu, &[1, cfg.prefix(), d], &prefix)?;
    let patch_w = up.matrix(&names.patch_weight(), &[d, cfg.channels, cfg.patch, cfg.patch])?;
    let patch_b = up.vector(&names.patch_bias())?;
    let stored = match names.periods() {
        Some(name) => optional_floats(r, &name)?.map(|p| (name, p)),
        None => None,
    };
    let periods = match stored {
        Some((name, p)) => {
            if p.iter().any(|v| !v.is_finite() || *v <= 0.0) {
                return Err(r.invalid(&name, "holds a non-positive or non-finite RoPE period").into());
            }
            p
        }
        None => default_periods(cfg),
    };
    let mut blocks = Vec::with_capacity(cfg.layers);
    for i in 0..cfg.layers {
        let b = |p: &str| names.block(i, p, cfg.ffn);
        let (qkv_w, qkv_b) = qkv(up, names, cfg, i)?;
        let ffn = match cfg.ffn {
            Ffn::Mlp => FfnWeights::Mlp {
                fc1: up.linear(&b(part::UP_W), &b(part::UP_B), [h, d])?,
                fc2: up.linear(&b(part::DOWN_W), &b(part::DOWN_B), [d, h])?,
            },
            Ffn::SwiGlu => FfnWeights::SwiGlu {
                w1: up.linear(&b(part::GATE_W), &b(part::GATE_B), [h, d])?,
                w2: up.linear(&b(part::UP_W), &b(part::UP_B), [h, d])?,
                w3: up.linear(&b(part::DOWN_W), &b(part::DOWN_B), [d, h])?,
            },
        };
        blocks.push(BlockWeights {
            norm1: (up.vector(&b(part::NORM1_W))?, up.vector(&b(part::NORM1_B))?),
            qkv_w,
            qkv_b,
            o: up.linear(&b(part::O_W), &b(part::O_B), [d, d])?,
            ls1: up.vector(&b(part::LS1))?,
            norm2: (up.vector(&b(part::NORM2_W))?, up.vector(&b(part::NORM2_B))?),
            ffn,
            ls2: up.vector(&b(part::LS2))?,
        });
    }
    let norm = (up.vector(&names.norm("weight"))?, up.vector(&names.norm("bias"))?);
    Ok(Weights { prefix_tokens, patch_w, patch_b, periods, blocks, norm })
}

/// RoPE periods `base^(4f / head_dim)` as DINOv3 initialises its `periods` buffer.
pub(crate) fn default_periods(cfg: &Config) -> Vec<f32> {
    let dh = cfg.head_dim();
    (0..dh / 4).map(|f| (cfg.rope_base as f64).powf(4.0 * f as f64 / dh as f64) as f32).collect()
}

/// The fused qkv weight `[3D, D]` and its bias with the K third masked to zero.
fn qkv(up: &Uploader, names: &Names, cfg: &Config, i: usize) -> Result<(Tensor, Option<Tensor>), Dinov3Error> {
    let d = cfg.hidden;
    let r = up.r;
    let b = |p: &str| names.block(i, p, cfg.ffn);
    let (w, bias) = if names.layout == Layout::Meta {
        let w = floats(r, &b(part::QKV_W))?;
        let bias = match optional_floats(r, &b(part::QKV_B))? {
            Some(mut bias) => {
                match optional_floats(r, &b(part::QKV_MASK))? {
                    // The original multiplies the bias by this buffer (1 for q and v, 0 for k).
                    Some(mask) => {
                        if mask.iter().any(|m| !m.is_finite()) {
                            return Err(r.invalid(&b(part::QKV_MASK), "holds non-finite values").into());
                        }
                        bias.iter_mut().zip(&mask).for_each(|(v, m)| *v *= m);
                    }
                    None => bias[d..2 * d].iter_mut().for_each(|v| *v = 0.0),
                }
                Some(bias)
            }
            None => None,
        };
        (w, bias)
    } else {
        let mut w = floats(r, &b(part::Q_W))?;
        w.extend(floats(r, &b(part::K_W))?);
        w.extend(floats(r, &b(part::V_W))?);
        let bias = if cfg.qkv_bias {
            let mut bias = floats(r, &b(part::Q_B))?;
            bias.extend(optional_floats(r, &b(part::K_B))?.unwrap_or_else(|| vec![0.0; d]));
            bias.extend(floats(r, &b(part::V_B))?);
            Some(bias)
        } else {
            None
        };
        (w, bias)
    };
    let wt = up.matrix_data(&[3 * d, d], &w)?;
    let bt = match bias {
        Some(v) => Some(Tensor::from_f32(up.gpu, &[3 * d], &v)?),
        None => None,
    };
    Ok((wt, bt))
}

/// Random weights of `cfg` (for benches and smoke tests): matrices uniform in ±1/√fan_in,
/// norms near 1, small biases and layer scales, so activations stay finite at any depth.
pub(crate) fn random(gpu: &Gpu, cfg: &Config, seed: u64, f16: bool) -> Result<Weights, Dinov3Error> {
    let (d, h) = (cfg.hidden, cfg.intermediate);
    let mut rng = Rng::new(seed);
    let mat = |rng: &mut Rng, shape: &[usize]| -> Result<Tensor, Dinov3Error> {
        let fan_in: usize = shape[1..].iter().product();
        let a = 1.0 / (fan_in as f32).sqrt();
        let v = rng.vec(shape.iter().product(), -a, a);
        Ok(if f16 { Tensor::from_f32_as_f16(gpu, shape, &v)? } else { Tensor::from_f32(gpu, shape, &v)? })
    };
    let v = |rng: &mut Rng, n: usize, lo: f32, hi: f32| -> Result<Tensor, Dinov3Error> {
        Ok(Tensor::from_f32(gpu, &[n], &rng.vec(n, lo, hi))?)
    };
    let prefix_tokens = Tensor::from_f32(gpu, &[1, cfg.prefix(), d], &rng.vec(cfg.prefix() * d, -1.0, 1.0))?;
    let patch_w = mat(&mut rng, &[d, cfg.channels, cfg.patch, cfg.patch])?;
    let patch_b = v(&mut rng, d, -0.1, 0.1)?;
    let lin = |r: &mut Rng, out: usize, inp: usize| -> Result<(Tensor, Tensor), Dinov3Error> {
        Ok((mat(r, &[out, inp])?, v(r, out, -0.1, 0.1)?))
    };
    let mut blocks = Vec::with_capacity(cfg.layers);
    for _ in 0..cfg.layers {
        let r = &mut rng;
        let ffn = match cfg.ffn {
            Ffn::Mlp => FfnWeights::Mlp { fc1: lin(r, h, d)?, fc2: lin(r, d, h)? },
            Ffn::SwiGlu => FfnWeights::SwiGlu { w1: lin(r, h, d)?, w2: lin(r, h, d)?, w3: lin(r, d, h)? },
        };
        let (qkv_w, qkv_b) = lin(r, 3 * d, d)?;
        blocks.push(BlockWeights {
            norm1: (v(r, d, 0.9, 1.1)?, v(r, d, -0.1, 0.1)?),
            qkv_w,
            qkv_b: cfg.qkv_bias.then_some(qkv_b),
            o: lin(r, d, d)?,
            ls1: v(r, d, 0.05, 0.15)?,
            norm2: (v(r, d, 0.9, 1.1)?, v(r, d, -0.1, 0.1)?),
            ffn,
            ls2: v(r, d, 0.05, 0.15)?,
        });
    }
    let norm = (v(&mut rng, d, 0.9, 1.1)?, v(&mut rng, d, -0.1, 0.1)?);
    Ok(Weights { prefix_tokens, patch_w, patch_b, periods: default_periods(cfg), blocks, norm })
}
