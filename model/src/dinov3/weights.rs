//! Loading a DINOv3 checkpoint (f32, f16 or bf16 safetensors, any of the three layouts) onto the
//! device: the configuration is inferred from the tensors, every tensor is checked by name and
//! shape before anything is uploaded, and q/k/v are fused into one qkv matrix per block.

use std::collections::HashSet;

use b3d_engine::{Gpu, Tensor};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensorError, SafeTensors};

use super::config::{Config, Ffn};
use super::error::Dinov3Error;
use super::layout::{part, Layout, Names};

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
    /// Attention heads; `None` infers them (from Meta's stored RoPE periods, else head_dim 64,
    /// or 128 for the 7B's width 4096, as in every released variant).
    pub heads: Option<usize>,
    /// Storage of the weight matrices on the device.
    pub precision: Precision,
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

/// What was loaded: layout, prefix, configuration and storage.
#[derive(Clone, Debug)]
pub struct LoadInfo {
    /// The naming layout found.
    pub layout: Layout,
    /// Prefix of the backbone's tensors in the file.
    pub prefix: String,
    /// The configuration inferred from the tensors.
    pub config: Config,
    /// True when the matrices live on the device as f16.
    pub f16: bool,
    /// True when the file stores RoPE periods (which are then used instead of recomputed ones).
    pub stored_periods: bool,
}

struct Reader<'a> {
    file: String,
    st: SafeTensors<'a>,
}

fn shape_str(s: &[&str]) -> String {
    format!("[{}]", s.join(", "))
}

impl<'a> Reader<'a> {
    fn get(&self, name: &str) -> Result<Option<TensorView<'a>>, Dinov3Error> {
        match self.st.tensor(name) {
            Ok(v) => Ok(Some(v)),
            Err(SafeTensorError::TensorNotFound(_)) => Ok(None),
            Err(err) => Err(Dinov3Error::Format { file: self.file.clone(), err }),
        }
    }

    /// A tensor needed to infer the configuration: present and of rank `dims.len()`.
    fn probe(&self, name: &str, dims: &[&str]) -> Result<Vec<usize>, Dinov3Error> {
        let v = self.get(name)?.ok_or_else(|| Dinov3Error::MissingTensor {
            file: self.file.clone(),
            tensor: name.into(),
            expected: shape_str(dims),
        })?;
        let s = v.shape().to_vec();
        let fixed_ok = dims.iter().zip(&s).all(|(d, &n)| d.parse::<usize>().map(|want| want == n).unwrap_or(true));
        if s.len() != dims.len() || !fixed_ok {
            return Err(Dinov3Error::Shape {
                file: self.file.clone(),
                tensor: name.into(),
                found: s,
                expected: shape_str(dims),
            });
        }
        Ok(s)
    }

    fn floats(&self, name: &str) -> Result<Vec<f32>, Dinov3Error> {
        let v = self.get(name)?.ok_or_else(|| Dinov3Error::MissingTensor {
            file: self.file.clone(),
            tensor: name.into(),
            expected: "(any)".into(),
        })?;
        let data = v.data();
        Ok(match v.dtype() {
            Dtype::F32 => data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
            Dtype::F16 => data.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
            Dtype::BF16 => data.chunks_exact(2).map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
            found => return Err(Dinov3Error::Dtype { file: self.file.clone(), tensor: name.into(), found }),
        })
    }

    fn optional_floats(&self, name: &str) -> Result<Option<Vec<f32>>, Dinov3Error> {
        if self.get(name)?.is_none() {
            return Ok(None);
        }
        self.floats(name).map(Some)
    }
}

/// Infer the configuration, check every tensor, then upload. `file` names the source in errors.
pub(crate) fn load(
    gpu: &Gpu,
    bytes: &[u8],
    file: &str,
    opts: &LoadOptions,
) -> Result<(Weights, LoadInfo), Dinov3Error> {
    let st = SafeTensors::deserialize(bytes).map_err(|err| Dinov3Error::Format { file: file.into(), err })?;
    let r = Reader { file: file.into(), st };
    let all: Vec<&str> = r.st.names().into_iter().collect();
    let names = Names::detect(&all).map_err(|detail| Dinov3Error::Layout { file: file.into(), detail })?;
    let config = infer_config(&r, &names, &all, opts)?;
    config.validate().map_err(|detail| Dinov3Error::Invalid { file: file.into(), detail })?;
    check(&r, &names, &config, &all)?;

    let sixteen = matches!(r.get(&names.patch_weight())?.map(|v| v.dtype()), Some(Dtype::F16 | Dtype::BF16));
    let f16 = match opts.precision {
        Precision::Auto => sixteen,
        Precision::F32 => false,
        Precision::F16 => true,
    };
    let up = Uploader { gpu, r: &r, f16 };
    let stored_periods = names.periods().map(|p| r.get(&p).map(|v| v.is_some())).transpose()?.unwrap_or(false);
    let weights = upload(&up, &names, &config)?;
    Ok((weights, LoadInfo { layout: names.layout, prefix: names.prefix.clone(), config, f16, stored_periods }))
}

fn infer_config(r: &Reader, names: &Names, all: &[&str], opts: &LoadOptions) -> Result<Config, Dinov3Error> {
    let cls = r.probe(&names.cls(), &["1", "1", "D"])?;
    let d = cls[2];
    let reg = r.probe(&names.registers(), &["1", "R", &d.to_string()])?;
    let pw = r.probe(&names.patch_weight(), &[&d.to_string(), "C", "P", "P"])?;
    if pw[2] != pw[3] {
        return Err(Dinov3Error::Shape {
            file: r.file.clone(),
            tensor: names.patch_weight(),
            found: pw,
            expected: format!("[{d}, C, P, P]"),
        });
    }
    let layers = names.block_count(all);
    if layers == 0 {
        return Err(Dinov3Error::MissingTensor {
            file: r.file.clone(),
            tensor: names.block(0, part::NORM1_W, Ffn::Mlp),
            expected: format!("[{d}]"),
        });
    }
    let swiglu_probe = names.block(0, part::GATE_W, Ffn::SwiGlu);
    let ffn = if r.get(&swiglu_probe)?.is_some() { Ffn::SwiGlu } else { Ffn::Mlp };
    let up = r.probe(&names.block(0, part::UP_W, ffn), &["H", &d.to_string()])?;
    let qkv_bias = match names.layout {
        Layout::Meta => r.get(&names.block(0, part::QKV_B, ffn))?.is_some(),
        _ => r.get(&names.block(0, part::Q_B, ffn))?.is_some() || r.get(&names.block(0, part::V_B, ffn))?.is_some(),
    };
    let stored = match names.periods() {
        Some(p) => r.get(&p)?.map(|v| v.shape().to_vec()),
        None => None,
    };
    let heads = match (opts.heads, &stored) {
        (Some(h), _) => h,
        // Meta stores head_dim / 4 periods.
        (None, Some(s)) if s.len() == 1 && s[0] > 0 && d.is_multiple_of(4 * s[0]) => d / (4 * s[0]),
        _ => Config::default_heads(d),
    };
    Ok(Config {
        hidden: d,
        layers,
        heads,
        intermediate: up[0],
        ffn,
        registers: reg[1],
        patch: pw[2],
        channels: pw[1],
        eps: 1e-5,
        rope_base: 100.0,
        qkv_bias,
    })
}

/// Every expected tensor present (unless optional) with its shape and a float dtype, and no
/// tensor under the prefix that the model would silently ignore.
fn check(r: &Reader, names: &Names, cfg: &Config, all: &[&str]) -> Result<(), Dinov3Error> {
    let expected = names.expected(cfg);
    for e in &expected {
        match r.get(&e.name)? {
            None if e.required => {
                return Err(Dinov3Error::MissingTensor {
                    file: r.file.clone(),
                    tensor: e.name.clone(),
                    expected: format!("{:?}", e.shape),
                });
            }
            None => {}
            Some(v) => {
                if v.shape() != e.shape.as_slice() {
                    return Err(Dinov3Error::Shape {
                        file: r.file.clone(),
                        tensor: e.name.clone(),
                        found: v.shape().to_vec(),
                        expected: format!("{:?}", e.shape),
                    });
                }
                if !matches!(v.dtype(), Dtype::F32 | Dtype::F16 | Dtype::BF16) {
                    return Err(Dinov3Error::Dtype { file: r.file.clone(), tensor: e.name.clone(), found: v.dtype() });
                }
            }
        }
    }
    let known: HashSet<&str> = expected.iter().map(|e| e.name.as_str()).collect();
    let mut extra: Vec<&&str> =
        all.iter().filter(|n| n.starts_with(names.prefix.as_str()) && !known.contains(**n)).collect();
    extra.sort();
    if let Some(n) = extra.first() {
        let found = r.get(n)?.map(|v| v.shape().to_vec()).unwrap_or_default();
        return Err(Dinov3Error::ExtraTensor {
            file: r.file.clone(),
            tensor: n.to_string(),
            found,
            layout: names.layout.name(),
        });
    }
    Ok(())
}

struct Uploader<'a, 'b> {
    gpu: &'a Gpu,
    r: &'a Reader<'b>,
    f16: bool,
}

impl Uploader<'_, '_> {
    fn vector(&self, name: &str) -> Result<Tensor, Dinov3Error> {
        let v = self.r.floats(name)?;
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
        let v = self.r.floats(name)?;
        self.matrix_data(shape, &v)
    }

    fn linear(&self, w: &str, b: &str, shape: [usize; 2]) -> Result<(Tensor, Tensor), Dinov3Error> {
        Ok((self.matrix(w, &shape)?, self.vector(b)?))
    }
}

fn upload(up: &Uploader, names: &Names, cfg: &Config) -> Result<Weights, Dinov3Error> {
    let (d, h) = (cfg.hidden, cfg.intermediate);
    let r = up.r;
    let mut prefix = r.floats(&names.cls())?;
    prefix.extend(r.floats(&names.registers())?);
    let prefix_tokens = Tensor::from_f32(up.gpu, &[1, cfg.prefix(), d], &prefix)?;
    let patch_w = up.matrix(&names.patch_weight(), &[d, cfg.channels, cfg.patch, cfg.patch])?;
    let patch_b = up.vector(&names.patch_bias())?;
    let periods = match names.periods().map(|p| r.optional_floats(&p)).transpose()?.flatten() {
        Some(p) => {
            if p.iter().any(|v| !v.is_finite() || *v <= 0.0) {
                return Err(Dinov3Error::Invalid {
                    file: r.file.clone(),
                    detail: format!(
                        "tensor `{}` holds a non-positive or non-finite RoPE period",
                        names.periods().unwrap_or_default()
                    ),
                });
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
        let w = r.floats(&b(part::QKV_W))?;
        let bias = match r.optional_floats(&b(part::QKV_B))? {
            Some(mut bias) => {
                match r.optional_floats(&b(part::QKV_MASK))? {
                    // The original multiplies the bias by this buffer (1 for q and v, 0 for k).
                    Some(mask) => {
                        if mask.iter().any(|m| !m.is_finite()) {
                            return Err(Dinov3Error::Invalid {
                                file: r.file.clone(),
                                detail: format!("tensor `{}` holds non-finite values", b(part::QKV_MASK)),
                            });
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
        let mut w = r.floats(&b(part::Q_W))?;
        w.extend(r.floats(&b(part::K_W))?);
        w.extend(r.floats(&b(part::V_W))?);
        let bias = if cfg.qkv_bias {
            let mut bias = r.floats(&b(part::Q_B))?;
            bias.extend(r.optional_floats(&b(part::K_B))?.unwrap_or_else(|| vec![0.0; d]));
            bias.extend(r.floats(&b(part::V_B))?);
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

/// Deterministic SplitMix64 uniform numbers (no dependency needed for random weights).
struct SplitMix(u64);

impl SplitMix {
    fn uniform(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n)
            .map(|_| {
                self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = self.0;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                z ^= z >> 31;
                lo + (hi - lo) * ((z >> 40) as f32 / (1u64 << 24) as f32)
            })
            .collect()
    }
}

/// Random weights of `cfg` (for benches and smoke tests): matrices uniform in ±1/√fan_in,
/// norms near 1, small biases and layer scales, so activations stay finite at any depth.
pub(crate) fn random(gpu: &Gpu, cfg: &Config, seed: u64, f16: bool) -> Result<Weights, Dinov3Error> {
    let (d, h) = (cfg.hidden, cfg.intermediate);
    let mut rng = SplitMix(seed);
    let mat = |rng: &mut SplitMix, shape: &[usize]| -> Result<Tensor, Dinov3Error> {
        let fan_in: usize = shape[1..].iter().product();
        let a = 1.0 / (fan_in as f32).sqrt();
        let v = rng.uniform(shape.iter().product(), -a, a);
        Ok(if f16 { Tensor::from_f32_as_f16(gpu, shape, &v)? } else { Tensor::from_f32(gpu, shape, &v)? })
    };
    let v = |rng: &mut SplitMix, n: usize, lo: f32, hi: f32| -> Result<Tensor, Dinov3Error> {
        Ok(Tensor::from_f32(gpu, &[n], &rng.uniform(n, lo, hi))?)
    };
    let prefix_tokens = Tensor::from_f32(gpu, &[1, cfg.prefix(), d], &rng.uniform(cfg.prefix() * d, -1.0, 1.0))?;
    let patch_w = mat(&mut rng, &[d, cfg.channels, cfg.patch, cfg.patch])?;
    let patch_b = v(&mut rng, d, -0.1, 0.1)?;
    let lin = |r: &mut SplitMix, out: usize, inp: usize| -> Result<(Tensor, Tensor), Dinov3Error> {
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
