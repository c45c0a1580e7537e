//! Hyper-parameters of a DINOv3 ViT: the released variants and what a checkpoint implies.

/// Feed-forward block of each layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ffn {
    /// `fc2(GELU(fc1 x))` with exact (erf) GELU.
    Mlp,
    /// `w3(SiLU(w1 x) ⊙ w2 x)`.
    SwiGlu,
}

/// The architecture of one DINOv3 ViT (everything the forward pass needs besides the weights).
#[derive(Clone, Debug, PartialEq)]
pub struct Config {
    /// Token width D.
    pub hidden: usize,
    /// Number of transformer blocks.
    pub layers: usize,
    /// Attention heads (head_dim = hidden / heads).
    pub heads: usize,
    /// FFN hidden width.
    pub intermediate: usize,
    /// FFN kind.
    pub ffn: Ffn,
    /// Register ("storage") tokens after CLS.
    pub registers: usize,
    /// Patch size of the stride-P convolution.
    pub patch: usize,
    /// Input channels.
    pub channels: usize,
    /// LayerNorm epsilon (all norms).
    pub eps: f32,
    /// RoPE base (periods = base^(4f/head_dim)) when the checkpoint stores no periods.
    pub rope_base: f32,
    /// Whether q and v carry a bias (k never does: DINOv3 masks it).
    pub qkv_bias: bool,
}

/// The released DINOv3 ViT backbones (torch hub names `dinov3_vit*16*`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// ViT-S/16, 21M parameters.
    S16,
    /// ViT-S+/16 (SwiGLU), 29M.
    SPlus16,
    /// ViT-B/16, 86M.
    B16,
    /// ViT-L/16, 300M.
    L16,
    /// ViT-L+/16 (SwiGLU), 404M.
    LPlus16,
    /// ViT-H+/16 (SwiGLU), 840M; the SAM-3D-Body backbone.
    HPlus16,
    /// ViT-7B/16 (SwiGLU, head_dim 128, no qkv bias).
    G7B16,
}

impl Variant {
    /// Every released variant.
    pub const ALL: [Variant; 7] = [
        Variant::S16,
        Variant::SPlus16,
        Variant::B16,
        Variant::L16,
        Variant::LPlus16,
        Variant::HPlus16,
        Variant::G7B16,
    ];

    /// The torch hub name (`dinov3_vits16`, …).
    pub fn hub_name(self) -> &'static str {
        match self {
            Variant::S16 => "dinov3_vits16",
            Variant::SPlus16 => "dinov3_vits16plus",
            Variant::B16 => "dinov3_vitb16",
            Variant::L16 => "dinov3_vitl16",
            Variant::LPlus16 => "dinov3_vitl16plus",
            Variant::HPlus16 => "dinov3_vith16plus",
            Variant::G7B16 => "dinov3_vit7b16",
        }
    }

    /// The hub's hyper-parameters for this variant.
    pub fn config(self) -> Config {
        // (D, depth, heads, ffn, ffn ratio, SwiGLU alignment); hidden widths follow the hub's rules.
        let (hidden, layers, heads, ffn, ratio, align) = match self {
            Variant::S16 => (384, 12, 6, Ffn::Mlp, 4.0, 0),
            Variant::SPlus16 => (384, 12, 6, Ffn::SwiGlu, 6.0, 8),
            Variant::B16 => (768, 12, 12, Ffn::Mlp, 4.0, 0),
            Variant::L16 => (1024, 24, 16, Ffn::Mlp, 4.0, 0),
            Variant::LPlus16 => (1024, 24, 16, Ffn::SwiGlu, 6.0, 8),
            Variant::HPlus16 => (1280, 32, 20, Ffn::SwiGlu, 6.0, 8),
            Variant::G7B16 => (4096, 40, 32, Ffn::SwiGlu, 3.0, 64),
        };
        let h = (hidden as f64 * ratio) as usize;
        let intermediate = match ffn {
            Ffn::Mlp => h,
            Ffn::SwiGlu => (h * 2 / 3).div_ceil(align) * align,
        };
        Config {
            hidden,
            layers,
            heads,
            intermediate,
            ffn,
            registers: 4,
            patch: 16,
            channels: 3,
            eps: 1e-5,
            rope_base: 100.0,
            qkv_bias: self != Variant::G7B16,
        }
    }

    /// The variant with exactly this configuration, if it is a released one.
    pub fn of(config: &Config) -> Option<Variant> {
        Variant::ALL.into_iter().find(|v| v.config() == *config)
    }
}

impl Config {
    /// Channels per head.
    pub fn head_dim(&self) -> usize {
        self.hidden / self.heads.max(1)
    }

    /// Prefix tokens (CLS + registers) before the patch tokens.
    pub fn prefix(&self) -> usize {
        1 + self.registers
    }

    /// Heads implied by the width when the checkpoint does not say: every released variant has
    /// head_dim 64 except the 7B (D 4096, head_dim 128).
    pub fn default_heads(hidden: usize) -> usize {
        if hidden == 4096 {
            32
        } else {
            (hidden / 64).max(1)
        }
    }

    /// Multiply-adds ×2 of one forward pass over a `height`×`width` image (batch 1): the linear
    /// layers, the patch embedding and the two attention matmuls.
    pub fn flops(&self, height: usize, width: usize) -> f64 {
        let (d, i) = (self.hidden as f64, self.intermediate as f64);
        let hw = ((height / self.patch) * (width / self.patch)) as f64;
        let n = hw + self.prefix() as f64;
        let ffn_mats = match self.ffn {
            Ffn::Mlp => 2.0,
            Ffn::SwiGlu => 3.0,
        };
        let per_layer = 2.0 * n * (4.0 * d * d + ffn_mats * d * i) + 4.0 * n * n * d;
        let embed = 2.0 * hw * d * (self.channels * self.patch * self.patch) as f64;
        embed + self.layers as f64 * per_layer
    }

    /// Refuse configurations the kernels cannot run, naming the offending value.
    pub fn validate(&self) -> Result<(), String> {
        if self.hidden == 0 || self.heads == 0 || !self.hidden.is_multiple_of(self.heads) {
            return Err(format!("hidden size {} is not a positive multiple of {} heads", self.hidden, self.heads));
        }
        let dh = self.head_dim();
        if !dh.is_multiple_of(4) || dh > 128 {
            return Err(format!("head_dim {dh} must be a multiple of 4 and at most 128"));
        }
        if self.patch == 0 || self.layers == 0 || self.intermediate == 0 {
            return Err(format!(
                "patch {}, layers {}, intermediate {} must be positive",
                self.patch, self.layers, self.intermediate
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hub_hidden_widths_and_parameter_counts_match_the_spec() {
        // FFN widths from the hub rules; parameter counts of the original checkpoints (DINOv3 release).
        let want = [
            (Variant::S16, 1536, 21_601_152u64),
            (Variant::SPlus16, 1536, 28_697_472),
            (Variant::B16, 3072, 85_669_632),
            (Variant::L16, 4096, 303_154_176),
            (Variant::LPlus16, 4096, 403_915_776),
            (Variant::HPlus16, 5120, 840_633_600),
        ];
        for (v, inter, params) in want {
            let c = v.config();
            assert_eq!(c.intermediate, inter, "{v:?}");
            let (d, h) = (c.hidden as u64, c.intermediate as u64);
            let ffn = match c.ffn {
                Ffn::Mlp => 2 * d * h + h + d,
                Ffn::SwiGlu => 3 * d * h + 2 * h + d,
            };
            let block = 2 * d + 3 * d * d + 3 * d + d * d + d + d + 2 * d + ffn + d;
            let total = 3 * 256 * d + d + d + 4 * d + d + c.layers as u64 * block + 2 * d;
            assert_eq!(total, params, "{v:?}");
            assert_eq!(Variant::of(&c), Some(v));
        }
        let g = Variant::G7B16.config();
        assert_eq!((g.intermediate, g.head_dim(), g.qkv_bias), (8192, 128, false));
        assert_eq!(Config::default_heads(4096), 32);
        assert_eq!(Config::default_heads(1280), 20);
    }
}
