//! Host-side layers of the decoder and heads (the CPU reference path): linear layers, LayerNorm,
//! two-layer ReLU MLPs, loaded by name from a [`Sam3dWeights`] with their shapes checked.

use b3d_engine::ops::elementwise::cpu::gelu;
use b3d_engine::ops::norm::cpu::layer_norm;

use super::error::Sam3dError;
use super::weights::Sam3dWeights;

/// LayerNorm epsilon of every decoder, ray and mask LayerNorm.
pub const LN_EPS: f32 = 1e-6;

/// `y = x·Wᵀ + b` with `W [out, in]` row-major.
#[derive(Clone, Debug)]
pub struct Linear {
    /// Weight `[out, in]`.
    pub w: Vec<f32>,
    /// Bias `[out]` (zeros where the layer has none).
    pub b: Vec<f32>,
    /// Output width.
    pub out: usize,
    /// Input width.
    pub inp: usize,
}

impl Linear {
    /// Loads `{name}.weight [out, in]` and `{name}.bias [out]`.
    pub fn load(w: &Sam3dWeights, name: &str, out: usize, inp: usize) -> Result<Self, Sam3dError> {
        Ok(Self {
            w: w.tensor(&format!("{name}.weight"), &[out, inp])?,
            b: w.tensor(&format!("{name}.bias"), &[out])?,
            out,
            inp,
        })
    }

    /// Applies the layer to `rows × in` values (f64 accumulation, f32 result like the reference).
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let rows = x.len() / self.inp;
        let mut y = vec![0.0f32; rows * self.out];
        for r in 0..rows {
            let xr = &x[r * self.inp..(r + 1) * self.inp];
            for o in 0..self.out {
                let wr = &self.w[o * self.inp..(o + 1) * self.inp];
                let s: f64 = xr.iter().zip(wr).map(|(a, b)| *a as f64 * *b as f64).sum();
                y[r * self.out + o] = (s + self.b[o] as f64) as f32;
            }
        }
        y
    }
}

/// LayerNorm over the last axis.
#[derive(Clone, Debug)]
pub struct Norm {
    /// Scale.
    pub w: Vec<f32>,
    /// Shift.
    pub b: Vec<f32>,
}

impl Norm {
    /// Loads `{name}.weight` and `{name}.bias`, both `[width]`.
    pub fn load(w: &Sam3dWeights, name: &str, width: usize) -> Result<Self, Sam3dError> {
        Ok(Self { w: w.tensor(&format!("{name}.weight"), &[width])?, b: w.tensor(&format!("{name}.bias"), &[width])? })
    }

    /// Normalises each row of `x`.
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        layer_norm(x, self.w.len(), &self.w, &self.b, LN_EPS)
    }
}

/// `l2(act(l1(x)))`: the heads' and keypoint-PE MLPs (ReLU) and the decoder FFN (exact GELU).
#[derive(Clone, Debug)]
pub struct Mlp {
    /// First layer.
    pub l1: Linear,
    /// Second layer.
    pub l2: Linear,
    /// GELU instead of ReLU between the layers.
    pub gelu: bool,
}

impl Mlp {
    /// Loads the upstream `{name}.layers.0.0` / `{name}.layers.1` pair with a ReLU between.
    pub fn load_relu(w: &Sam3dWeights, name: &str, inp: usize, hidden: usize, out: usize) -> Result<Self, Sam3dError> {
        Ok(Self {
            l1: Linear::load(w, &format!("{name}.layers.0.0"), hidden, inp)?,
            l2: Linear::load(w, &format!("{name}.layers.1"), out, hidden)?,
            gelu: false,
        })
    }

    /// Applies the MLP to `rows × in` values.
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut h = self.l1.forward(x);
        for v in &mut h {
            *v = if self.gelu { gelu(*v) } else { v.max(0.0) };
        }
        self.l2.forward(&h)
    }
}

/// `a + b` element-wise.
pub fn add(a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter().zip(b).map(|(x, y)| x + y).collect()
}
