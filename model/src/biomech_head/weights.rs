//! The head's weights: safetensors with PyTorch `nn.Sequential` names, checked metadata, seeded
//! PyTorch-default initialisation and an atomic writer (docs/head.md#weights).

use std::path::Path;

use b3d_engine::rng::Rng;

use super::{HeadConfig, HeadError, NetLayout, MHR_POSE, NET, NOFFSETS, NQ, NSCALE};
use crate::weights::{Dim, Shape, WeightsError, WeightsFile, WeightsWriter};

/// The metadata every head file carries, `(key, value)`.
pub const METADATA: [(&str, &str); 5] =
    [("format", "b3d-head"), ("version", "1"), ("body", "b3d-99"), ("nq", "99"), ("net", "109")];

/// One `Linear(inp → out)`: `y = x · weightᵀ + bias`.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear {
    /// Output width.
    pub out: usize,
    /// Input width.
    pub inp: usize,
    /// `[out, inp]`, row-major (PyTorch's layout).
    pub weight: Vec<f32>,
    /// `[out]`.
    pub bias: Vec<f32>,
}

impl Linear {
    /// PyTorch's default initialisation: weight and bias uniform in ±1/√inp (kaiming-uniform
    /// with a = √5), the weight drawn first, row by row.
    fn random(out: usize, inp: usize, rng: &mut Rng) -> Linear {
        let bound = 1.0 / (inp.max(1) as f32).sqrt();
        let weight = rng.vec(out * inp, -bound, bound);
        let bias = rng.vec(out, -bound, bound);
        Linear { out, inp, weight, bias }
    }
}

/// One `Linear(2D → H) → ReLU → Linear(H → out)` MLP (`.0` and `.2` in PyTorch's names).
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    /// The first layer (`<name>.0`).
    pub l0: Linear,
    /// The second layer (`<name>.2`).
    pub l2: Linear,
}

/// The three MLPs by name and output width, in the file's and the initialisation's order.
pub(crate) const MLPS: [(&str, usize); 3] = [("qpos", NET), ("scale", NSCALE), ("offset", NOFFSETS)];

/// The head's parameters, f32 on the host.
#[derive(Clone, Debug, PartialEq)]
pub struct HeadWeights {
    pub(crate) cfg: HeadConfig,
    /// `mhr_proj`: 136 → D.
    pub mhr_proj: Linear,
    /// `qpos`: 2D → H → 109 (network space).
    pub qpos: Mlp,
    /// `scale`: 2D → H → 14.
    pub scale: Mlp,
    /// `offset`: 2D → H → 306.
    pub offset: Mlp,
}

fn check_layout() -> Result<(), HeadError> {
    let l = NetLayout::b3d99();
    if l.net != NET || l.nq != NQ {
        return Err(HeadError::Layout { net: l.net, nq: l.nq });
    }
    Ok(())
}

fn check_config(cfg: HeadConfig) -> Result<(), HeadError> {
    for (what, v) in [("token width D", cfg.token), ("hidden width H", cfg.hidden)] {
        if v == 0 {
            return Err(HeadError::Input { what: "config", detail: format!("{what} is 0") });
        }
    }
    Ok(())
}

impl HeadWeights {
    /// The widths D and H.
    pub fn config(&self) -> HeadConfig {
        self.cfg
    }

    /// The three MLPs by name.
    pub fn mlps(&self) -> [(&'static str, &Mlp); 3] {
        [("qpos", &self.qpos), ("scale", &self.scale), ("offset", &self.offset)]
    }

    /// Reads and checks a head file (memory-mapped).
    pub fn load(path: &Path) -> Result<Self, HeadError> {
        Self::from_file(&WeightsFile::open(path)?)
    }

    /// Reads and checks a head from the bytes of a file; `file` names it in errors.
    pub fn from_bytes(bytes: &[u8], file: &str) -> Result<Self, HeadError> {
        Self::from_file(&WeightsFile::from_slice(bytes, file)?)
    }

    fn from_file(f: &WeightsFile) -> Result<Self, HeadError> {
        check_layout()?;
        let meta = f.metadata();
        for (key, expected) in METADATA {
            let found = meta.and_then(|m| m.get(key));
            if found.map(String::as_str) != Some(expected) {
                return Err(HeadError::Metadata {
                    file: f.file().into(),
                    key,
                    found: found.cloned(),
                    expected: expected.into(),
                });
            }
        }
        let mut known = vec!["mhr_proj.weight".to_string(), "mhr_proj.bias".to_string()];
        for (m, _) in MLPS {
            for l in ["0", "2"] {
                for p in ["weight", "bias"] {
                    known.push(format!("{m}.{l}.{p}"));
                }
            }
        }
        if let Some(t) = f.names().iter().find(|n| !known.contains(n)) {
            return Err(HeadError::UnexpectedTensor { file: f.file().into(), tensor: t.clone() });
        }
        // D and H come from the shapes; every other tensor is then checked against them.
        let token =
            f.require::<f32>("mhr_proj.weight", Shape::new(vec![Dim::any("D"), Dim::is("MHR_POSE", MHR_POSE)]))?;
        let token = token.shape()[0];
        let hidden = f.require::<f32>("qpos.0.weight", Shape::new(vec![Dim::any("H"), Dim::is("2D", 2 * token)]))?;
        let hidden = hidden.shape()[0];
        let cfg = HeadConfig { token, hidden };
        check_config(cfg)
            .map_err(|_| f.invalid("mhr_proj.weight", format!("zero width: D = {token}, H = {hidden}")))?;
        let linear = |name: &str, out: (&str, usize), inp: (&str, usize)| -> Result<Linear, WeightsError> {
            let weight = f.values::<f32>(
                &format!("{name}.weight"),
                Shape::new(vec![Dim::is(out.0, out.1), Dim::is(inp.0, inp.1)]),
            )?;
            let bias = f.values::<f32>(&format!("{name}.bias"), Shape::new(vec![Dim::is(out.0, out.1)]))?;
            Ok(Linear { out: out.1, inp: inp.1, weight, bias })
        };
        let mlp = |name: &str, out: usize| -> Result<Mlp, WeightsError> {
            Ok(Mlp {
                l0: linear(&format!("{name}.0"), ("H", hidden), ("2D", 2 * token))?,
                l2: linear(&format!("{name}.2"), (&name.to_uppercase(), out), ("H", hidden))?,
            })
        };
        Ok(HeadWeights {
            cfg,
            mhr_proj: linear("mhr_proj", ("D", token), ("MHR_POSE", MHR_POSE))?,
            qpos: mlp("qpos", NET)?,
            scale: mlp("scale", NSCALE)?,
            offset: mlp("offset", NOFFSETS)?,
        })
    }

    /// A freshly initialised head (PyTorch's default `Linear` initialisation, seeded; the
    /// tensors are drawn in the file's order: `mhr_proj`, `qpos.0`, `qpos.2`, `scale.0`, …).
    /// A zero width gives empty matrices, which [`HeadWeights::save`] and the forwards refuse.
    pub fn random(cfg: HeadConfig, seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let (d, h) = (cfg.token, cfg.hidden);
        let mhr_proj = Linear::random(d, MHR_POSE, &mut rng);
        let mut mlp = |out| {
            let l0 = Linear::random(h, 2 * d, &mut rng);
            Mlp { l0, l2: Linear::random(out, h, &mut rng) }
        };
        let (qpos, scale, offset) = (mlp(NET), mlp(NSCALE), mlp(NOFFSETS));
        HeadWeights { cfg, mhr_proj, qpos, scale, offset }
    }

    /// Checks that every part has the configuration's shapes and finite values.
    pub(crate) fn check(&self) -> Result<(), HeadError> {
        check_config(self.cfg)?;
        let (d, h) = (self.cfg.token, self.cfg.hidden);
        let mut parts = vec![("mhr_proj".to_string(), &self.mhr_proj, d, MHR_POSE)];
        for ((name, m), (_, out)) in self.mlps().into_iter().zip(MLPS) {
            parts.push((format!("{name}.0"), &m.l0, h, 2 * d));
            parts.push((format!("{name}.2"), &m.l2, out, h));
        }
        for (name, l, out, inp) in parts {
            if l.out != out || l.inp != inp || l.weight.len() != out * inp || l.bias.len() != out {
                return Err(HeadError::Input {
                    what: "weights",
                    detail: format!(
                        "`{name}` is [{}, {}] with {} weights and {} biases, expected [{out}, {inp}]",
                        l.out,
                        l.inp,
                        l.weight.len(),
                        l.bias.len()
                    ),
                });
            }
            for (what, v) in [("weight", &l.weight), ("bias", &l.bias)] {
                if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                    return Err(HeadError::Input {
                        what: "weights",
                        detail: format!("`{name}.{what}` element {i} is {} (not finite)", v[i]),
                    });
                }
            }
        }
        Ok(())
    }

    /// The head as a safetensors writer (f32 tensors and the head metadata).
    pub fn to_writer(&self) -> Result<WeightsWriter, HeadError> {
        self.check()?;
        let mut w = WeightsWriter::new();
        for (k, v) in METADATA {
            w.metadata(k, v);
        }
        let mut put = |name: &str, l: &Linear| -> Result<(), WeightsError> {
            w.f32(&format!("{name}.weight"), &[l.out, l.inp], &l.weight)?;
            w.f32(&format!("{name}.bias"), &[l.out], &l.bias)?;
            Ok(())
        };
        put("mhr_proj", &self.mhr_proj)?;
        for (name, m) in self.mlps() {
            put(&format!("{name}.0"), &m.l0)?;
            put(&format!("{name}.2"), &m.l2)?;
        }
        Ok(w)
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, HeadError> {
        Ok(self.to_writer()?.to_bytes()?)
    }

    /// Writes the head to `path` atomically (temporary file, sync, rename).
    pub fn save(&self, path: &Path) -> Result<(), HeadError> {
        Ok(self.to_writer()?.write(path)?)
    }
}
