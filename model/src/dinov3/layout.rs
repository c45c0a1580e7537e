//! The three checkpoint naming layouts of a DINOv3 backbone and the tensors each must hold.
//!
//! * [`Layout::Hf`]: transformers `DINOv3ViTModel` (`embeddings.*`, `layer.N.attention.{q,k,v,o}_proj`,
//!   `layer_scaleK.lambda1`, `mlp.{gate,up,down}_proj`, `norm.*`); `model.layer.N` (transformers
//!   5 in-memory names) is accepted too.
//! * [`Layout::Comfy`]: the same names under a prefix (`backbone.` in Comfy-Org's SAM-3D-Body file).
//! * [`Layout::Meta`]: facebookresearch/dinov3 `DinoVisionTransformer` (`cls_token`,
//!   `storage_tokens`, `patch_embed.proj`, `rope_embed.periods`, `blocks.N.attn.qkv` fused with a
//!   masked K bias, `lsK.gamma`, `mlp.fc1/fc2` or `mlp.w1/w2/w3`), possibly under a prefix
//!   (`backbone.encoder.` in the SAM-3D-Body checkpoint).

use super::config::{Config, Ffn};

/// Which naming convention a checkpoint uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Hugging Face transformers names, no prefix.
    Hf,
    /// Meta's original names (fused qkv), any prefix.
    Meta,
    /// transformers names under a prefix (Comfy-Org SAM-3D-Body: `backbone.`).
    Comfy,
}

impl Layout {
    /// Human-readable name for messages.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Hf => "Hugging Face transformers",
            Layout::Meta => "Meta original",
            Layout::Comfy => "Comfy-Org",
        }
    }
}

/// One tensor a checkpoint must (or may) hold.
#[derive(Clone, Debug)]
pub(crate) struct Expect {
    pub name: String,
    pub shape: Vec<usize>,
    pub required: bool,
}

/// The detected layout with its prefixes; maps the model's parts to file names.
#[derive(Clone, Debug)]
pub(crate) struct Names {
    pub layout: Layout,
    /// Prefix of every backbone tensor (`""`, `backbone.`, `backbone.encoder.`).
    pub prefix: String,
    /// Prefix of block `N`'s tensors, without the index (`layer.`, `model.layer.`, `blocks.`).
    pub blocks: String,
}

/// The HF-style part names of a block, translated per layout by [`Names::block`].
pub(crate) mod part {
    pub const NORM1_W: &str = "norm1.weight";
    pub const NORM1_B: &str = "norm1.bias";
    pub const NORM2_W: &str = "norm2.weight";
    pub const NORM2_B: &str = "norm2.bias";
    pub const Q_W: &str = "attention.q_proj.weight";
    pub const Q_B: &str = "attention.q_proj.bias";
    pub const K_W: &str = "attention.k_proj.weight";
    pub const K_B: &str = "attention.k_proj.bias";
    pub const V_W: &str = "attention.v_proj.weight";
    pub const V_B: &str = "attention.v_proj.bias";
    pub const QKV_W: &str = "attn.qkv.weight";
    pub const QKV_B: &str = "attn.qkv.bias";
    pub const QKV_MASK: &str = "attn.qkv.bias_mask";
    pub const O_W: &str = "attention.o_proj.weight";
    pub const O_B: &str = "attention.o_proj.bias";
    pub const LS1: &str = "layer_scale1.lambda1";
    pub const LS2: &str = "layer_scale2.lambda1";
    /// MLP fc1 / SwiGLU w2 (the linear branch).
    pub const UP_W: &str = "mlp.up_proj.weight";
    pub const UP_B: &str = "mlp.up_proj.bias";
    /// SwiGLU w1 (the SiLU branch).
    pub const GATE_W: &str = "mlp.gate_proj.weight";
    pub const GATE_B: &str = "mlp.gate_proj.bias";
    /// MLP fc2 / SwiGLU w3.
    pub const DOWN_W: &str = "mlp.down_proj.weight";
    pub const DOWN_B: &str = "mlp.down_proj.bias";
}

impl Names {
    /// Find the layout from the tensor names: exactly one backbone must be present.
    pub fn detect(names: &[&str]) -> Result<Names, String> {
        let mut found = Vec::new();
        for n in names {
            if let Some(p) = n.strip_suffix("embeddings.cls_token") {
                let layout = if p.is_empty() { Layout::Hf } else { Layout::Comfy };
                let nested = format!("{p}model.layer.");
                let blocks = if names.iter().any(|m| m.starts_with(&nested)) { nested } else { format!("{p}layer.") };
                found.push(Names { layout, prefix: p.to_string(), blocks });
            } else if let Some(p) = n.strip_suffix("storage_tokens") {
                found.push(Names { layout: Layout::Meta, prefix: p.to_string(), blocks: format!("{p}blocks.") });
            }
        }
        match found.len() {
            1 => Ok(found.remove(0)),
            0 => Err("no DINOv3 backbone found: expected a tensor named `[prefix]embeddings.cls_token` (transformers/Comfy names) or `[prefix]storage_tokens` (Meta names)".into()),
            _ => Err(format!(
                "more than one DINOv3 backbone in the file (prefixes {})",
                found.iter().map(|f| format!("`{}`", f.prefix)).collect::<Vec<_>>().join(", ")
            )),
        }
    }

    pub fn cls(&self) -> String {
        match self.layout {
            Layout::Meta => format!("{}cls_token", self.prefix),
            _ => format!("{}embeddings.cls_token", self.prefix),
        }
    }

    pub fn registers(&self) -> String {
        match self.layout {
            Layout::Meta => format!("{}storage_tokens", self.prefix),
            _ => format!("{}embeddings.register_tokens", self.prefix),
        }
    }

    pub fn mask_token(&self) -> String {
        match self.layout {
            Layout::Meta => format!("{}mask_token", self.prefix),
            _ => format!("{}embeddings.mask_token", self.prefix),
        }
    }

    pub fn patch_weight(&self) -> String {
        match self.layout {
            Layout::Meta => format!("{}patch_embed.proj.weight", self.prefix),
            _ => format!("{}embeddings.patch_embeddings.weight", self.prefix),
        }
    }

    pub fn patch_bias(&self) -> String {
        match self.layout {
            Layout::Meta => format!("{}patch_embed.proj.bias", self.prefix),
            _ => format!("{}embeddings.patch_embeddings.bias", self.prefix),
        }
    }

    /// The stored RoPE periods (Meta only; transformers recomputes them).
    pub fn periods(&self) -> Option<String> {
        (self.layout == Layout::Meta).then(|| format!("{}rope_embed.periods", self.prefix))
    }

    pub fn norm(&self, what: &str) -> String {
        format!("{}norm.{what}", self.prefix)
    }

    /// File name of `part` (an HF-style name from [`part`]) of block `i`.
    pub fn block(&self, i: usize, part: &str, ffn: Ffn) -> String {
        let local = match self.layout {
            Layout::Meta => meta_part(part, ffn),
            _ => part,
        };
        format!("{}{i}.{local}", self.blocks)
    }

    /// Block indices that appear in the file (from names under the block prefix).
    pub fn block_count(&self, names: &[&str]) -> usize {
        names
            .iter()
            .filter_map(|n| n.strip_prefix(self.blocks.as_str()))
            .filter_map(|rest| rest.split('.').next()?.parse::<usize>().ok())
            .map(|i| i + 1)
            .max()
            .unwrap_or(0)
    }

    /// Every tensor a checkpoint of `cfg` holds in this layout, with its shape.
    pub fn expected(&self, cfg: &Config) -> Vec<Expect> {
        let (d, h, r) = (cfg.hidden, cfg.intermediate, cfg.registers);
        let mut e = Vec::new();
        let mut add = |name: String, shape: Vec<usize>, required: bool| e.push(Expect { name, shape, required });
        add(self.cls(), vec![1, 1, d], true);
        add(self.registers(), vec![1, r, d], true);
        add(self.mask_token(), if self.layout == Layout::Meta { vec![1, d] } else { vec![1, 1, d] }, false);
        add(self.patch_weight(), vec![d, cfg.channels, cfg.patch, cfg.patch], true);
        add(self.patch_bias(), vec![d], true);
        if let Some(p) = self.periods() {
            add(p, vec![cfg.head_dim() / 4], false);
        }
        for i in 0..cfg.layers {
            let b = |p: &str| self.block(i, p, cfg.ffn);
            for p in [part::NORM1_W, part::NORM1_B, part::NORM2_W, part::NORM2_B, part::O_B, part::LS1, part::LS2] {
                add(b(p), vec![d], true);
            }
            add(b(part::O_W), vec![d, d], true);
            if self.layout == Layout::Meta {
                add(b(part::QKV_W), vec![3 * d, d], true);
                if cfg.qkv_bias {
                    add(b(part::QKV_B), vec![3 * d], true);
                    add(b(part::QKV_MASK), vec![3 * d], false);
                }
            } else {
                for p in [part::Q_W, part::K_W, part::V_W] {
                    add(b(p), vec![d, d], true);
                }
                if cfg.qkv_bias {
                    add(b(part::Q_B), vec![d], true);
                    add(b(part::V_B), vec![d], true);
                    add(b(part::K_B), vec![d], false);
                }
            }
            add(b(part::UP_W), vec![h, d], true);
            add(b(part::UP_B), vec![h], true);
            add(b(part::DOWN_W), vec![d, h], true);
            add(b(part::DOWN_B), vec![d], true);
            if cfg.ffn == Ffn::SwiGlu {
                add(b(part::GATE_W), vec![h, d], true);
                add(b(part::GATE_B), vec![h], true);
            }
        }
        add(self.norm("weight"), vec![d], true);
        add(self.norm("bias"), vec![d], true);
        if self.layout == Layout::Meta {
            // Train-only norm of the 7B and ViT-L SAT checkpoints; never used at inference.
            add(format!("{}local_cls_norm.weight", self.prefix), vec![d], false);
            add(format!("{}local_cls_norm.bias", self.prefix), vec![d], false);
        }
        e
    }
}

/// Meta's name for an HF-style block part.
fn meta_part(part: &str, ffn: Ffn) -> &str {
    match (part, ffn) {
        (part::O_W, _) => "attn.proj.weight",
        (part::O_B, _) => "attn.proj.bias",
        (part::LS1, _) => "ls1.gamma",
        (part::LS2, _) => "ls2.gamma",
        (part::UP_W, Ffn::Mlp) => "mlp.fc1.weight",
        (part::UP_B, Ffn::Mlp) => "mlp.fc1.bias",
        (part::DOWN_W, Ffn::Mlp) => "mlp.fc2.weight",
        (part::DOWN_B, Ffn::Mlp) => "mlp.fc2.bias",
        (part::GATE_W, Ffn::SwiGlu) => "mlp.w1.weight",
        (part::GATE_B, Ffn::SwiGlu) => "mlp.w1.bias",
        (part::UP_W, Ffn::SwiGlu) => "mlp.w2.weight",
        (part::UP_B, Ffn::SwiGlu) => "mlp.w2.bias",
        (part::DOWN_W, Ffn::SwiGlu) => "mlp.w3.weight",
        (part::DOWN_B, Ffn::SwiGlu) => "mlp.w3.bias",
        (p, _) => p,
    }
}
