//! The Hugging Face `config.json` of a transformers DINOv3 checkpoint: the settings a checkpoint's
//! tensors cannot tell (heads, LayerNorm epsilon, RoPE θ, activation), checked against the
//! tensors for the ones they can.

use super::config::{Config, Ffn};
use super::error::Dinov3Error;

/// The settings of a transformers `DINOv3ViTConfig` that the loader reads; absent keys stay
/// `None` and unknown keys are ignored.
#[derive(Clone, Debug, Default, PartialEq, serde::Deserialize)]
#[serde(default)]
pub struct HfConfig {
    /// The file it was read from, for messages.
    #[serde(skip)]
    pub file: String,
    /// `dinov3_vit` for a DINOv3 ViT.
    pub model_type: Option<String>,
    /// Token width D.
    pub hidden_size: Option<usize>,
    /// FFN hidden width.
    pub intermediate_size: Option<usize>,
    /// Transformer blocks.
    pub num_hidden_layers: Option<usize>,
    /// Attention heads.
    pub num_attention_heads: Option<usize>,
    /// Register tokens after CLS.
    pub num_register_tokens: Option<usize>,
    /// Patch size.
    pub patch_size: Option<usize>,
    /// Input channels.
    pub num_channels: Option<usize>,
    /// FFN activation (`gelu` for the MLP, `silu` for the gated MLP).
    pub hidden_act: Option<String>,
    /// LayerNorm epsilon.
    pub layer_norm_eps: Option<f64>,
    /// RoPE base.
    pub rope_theta: Option<f64>,
    /// Gated (SwiGLU) FFN.
    pub use_gated_mlp: Option<bool>,
    /// Whether q carries a bias.
    pub query_bias: Option<bool>,
    /// Whether k carries a bias.
    pub key_bias: Option<bool>,
    /// Whether v carries a bias.
    pub value_bias: Option<bool>,
    /// Whether the attention output projection carries a bias.
    pub proj_bias: Option<bool>,
    /// Whether the FFN layers carry biases.
    pub mlp_bias: Option<bool>,
}

/// What the tensors say about a checkpoint, for [`HfConfig::apply`].
pub(crate) struct TensorFacts {
    /// Heads given by the caller.
    pub heads_option: Option<usize>,
    /// Heads implied by stored RoPE periods.
    pub heads_from_periods: Option<usize>,
    /// Whether the file stores RoPE periods (θ is then unused).
    pub stored_periods: bool,
    /// Whether block 0 has a k bias.
    pub key_bias: bool,
}

impl HfConfig {
    /// The name transformers gives the file beside the weights.
    pub const FILE_NAME: &'static str = "config.json";

    /// Parses the JSON text of a config; `file` names it in errors.
    pub fn from_json(text: &str, file: impl Into<String>) -> Result<HfConfig, Dinov3Error> {
        let file = file.into();
        let mut c: HfConfig = serde_json::from_str(text).map_err(|e| Dinov3Error::Config {
            file: file.clone(),
            key: Self::FILE_NAME.into(),
            detail: format!("not a valid transformers config: {e}"),
        })?;
        c.file = file;
        Ok(c)
    }

    /// Reads and parses a config file (not available on wasm32; use [`Self::from_json`]).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn read(path: &std::path::Path) -> Result<HfConfig, Dinov3Error> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| Dinov3Error::Config {
            file: file.clone(),
            key: Self::FILE_NAME.into(),
            detail: format!("cannot read: {e}"),
        })?;
        Self::from_json(&text, file)
    }

    /// The `config.json` in the directory of `weights`, `None` when there is none.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn beside(weights: &std::path::Path) -> Result<Option<HfConfig>, Dinov3Error> {
        let dir = weights.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
        let path = dir.join(Self::FILE_NAME);
        if path.is_file() {
            Self::read(&path).map(Some)
        } else {
            Ok(None)
        }
    }

    fn error(&self, key: &str, detail: String) -> Dinov3Error {
        Dinov3Error::Config { file: self.file.clone(), key: key.into(), detail }
    }

    /// A setting the tensors also determine must agree with them.
    fn agree<T: PartialEq + std::fmt::Debug>(&self, key: &str, set: Option<T>, tensors: T) -> Result<(), Dinov3Error> {
        match set {
            Some(v) if v != tensors => {
                Err(self.error(key, format!("is {v:?} but the weights' tensors have {tensors:?}")))
            }
            _ => Ok(()),
        }
    }

    /// Checks the config against the configuration `cfg` inferred from the tensors and fills in
    /// the settings only the config holds (heads, epsilon, RoPE θ).
    pub(crate) fn apply(&self, cfg: &mut Config, facts: &TensorFacts) -> Result<(), Dinov3Error> {
        if let Some(t) = &self.model_type {
            if t != "dinov3_vit" {
                return Err(self.error("model_type", format!("is `{t}`, expected `dinov3_vit` (a DINOv3 ViT)")));
            }
        }
        self.agree("hidden_size", self.hidden_size, cfg.hidden)?;
        self.agree("intermediate_size", self.intermediate_size, cfg.intermediate)?;
        self.agree("num_hidden_layers", self.num_hidden_layers, cfg.layers)?;
        self.agree("num_register_tokens", self.num_register_tokens, cfg.registers)?;
        self.agree("patch_size", self.patch_size, cfg.patch)?;
        self.agree("num_channels", self.num_channels, cfg.channels)?;
        self.agree("use_gated_mlp", self.use_gated_mlp, cfg.ffn == Ffn::SwiGlu)?;
        self.agree("query_bias", self.query_bias, cfg.qkv_bias)?;
        self.agree("value_bias", self.value_bias, cfg.qkv_bias)?;
        self.agree("key_bias", self.key_bias, facts.key_bias)?;
        for (key, v) in [("proj_bias", self.proj_bias), ("mlp_bias", self.mlp_bias)] {
            if v == Some(false) {
                return Err(self.error(key, "is false; this port runs only layers with biases".into()));
            }
        }
        if let Some(act) = &self.hidden_act {
            let ok = match cfg.ffn {
                Ffn::Mlp => act == "gelu",
                Ffn::SwiGlu => act == "silu" || act == "swish",
            };
            if !ok {
                let want = if cfg.ffn == Ffn::Mlp { "`gelu` (exact) for the MLP" } else { "`silu` for the gated MLP" };
                return Err(self.error("hidden_act", format!("is `{act}`; this port runs {want}")));
            }
        }
        if let Some(h) = self.num_attention_heads {
            if h == 0 || !cfg.hidden.is_multiple_of(h) {
                return Err(self.error(
                    "num_attention_heads",
                    format!("is {h}, which does not divide the hidden size {}", cfg.hidden),
                ));
            }
            if let Some(asked) = facts.heads_option.filter(|a| *a != h) {
                return Err(self.error("num_attention_heads", format!("is {h} but the heads option asks for {asked}")));
            }
            if let Some(p) = facts.heads_from_periods.filter(|p| *p != h) {
                return Err(self.error("num_attention_heads", format!("is {h} but the stored RoPE periods imply {p}")));
            }
            cfg.heads = h;
        }
        if let Some(eps) = self.layer_norm_eps {
            if !(eps.is_finite() && eps > 0.0) {
                return Err(self.error("layer_norm_eps", format!("is {eps}, expected a positive number")));
            }
            cfg.eps = eps as f32;
        }
        if let Some(theta) = self.rope_theta {
            if !(theta.is_finite() && theta > 0.0) {
                return Err(self.error("rope_theta", format!("is {theta}, expected a positive number")));
            }
            cfg.rope_base = theta as f32;
        }
        Ok(())
    }

    /// The settings that were neither in the tensors nor in this config, as `key: value assumed`.
    pub(crate) fn missing(config: Option<&HfConfig>, cfg: &Config, facts: &TensorFacts) -> Vec<String> {
        let mut out = Vec::new();
        let c = config.cloned().unwrap_or_default();
        if c.num_attention_heads.is_none() && facts.heads_option.is_none() && facts.heads_from_periods.is_none() {
            out.push(format!(
                "num_attention_heads: {} assumed ({}-wide heads, as in the released variants); give the head count \
                 or put config.json beside the weights",
                cfg.heads,
                cfg.head_dim()
            ));
        }
        if c.layer_norm_eps.is_none() {
            out.push(format!("layer_norm_eps: {:e} assumed (the released variants' value)", cfg.eps));
        }
        if c.rope_theta.is_none() && !facts.stored_periods {
            out.push(format!("rope_theta: {} assumed (the released variants' value)", cfg.rope_base));
        }
        if c.hidden_act.is_none() {
            out.push(match cfg.ffn {
                Ffn::Mlp => "hidden_act: gelu (exact) assumed for the MLP".to_string(),
                Ffn::SwiGlu => "hidden_act: silu assumed for the gated MLP".to_string(),
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dinov3::Variant;

    fn facts() -> TensorFacts {
        TensorFacts { heads_option: None, heads_from_periods: None, stored_periods: false, key_bias: false }
    }

    #[test]
    fn a_config_fills_heads_eps_and_theta_and_must_agree_with_the_tensors() {
        let json = r#"{"model_type": "dinov3_vit", "hidden_size": 768, "num_attention_heads": 24,
            "layer_norm_eps": 1e-6, "rope_theta": 50.0, "hidden_act": "gelu", "use_gated_mlp": false,
            "pos_embed_jitter": null, "out_features": ["stage12"]}"#;
        let c = HfConfig::from_json(json, "dir/config.json").unwrap();
        let mut cfg = Variant::B16.config();
        c.apply(&mut cfg, &facts()).unwrap();
        assert_eq!((cfg.heads, cfg.head_dim(), cfg.eps, cfg.rope_base), (24, 32, 1e-6, 50.0));
        assert!(HfConfig::missing(Some(&c), &cfg, &facts()).is_empty());

        let bad = HfConfig { num_hidden_layers: Some(13), ..c.clone() };
        let e = bad.apply(&mut Variant::B16.config(), &facts()).unwrap_err().to_string();
        assert_eq!(e, "dir/config.json: `num_hidden_layers`: is 13 but the weights' tensors have 12");
        let asked = TensorFacts { heads_option: Some(12), ..facts() };
        let e = c.apply(&mut Variant::B16.config(), &asked).unwrap_err().to_string();
        assert!(e.contains("num_attention_heads") && e.contains("24") && e.contains("12"), "{e}");
        let tanh = HfConfig { hidden_act: Some("gelu_pytorch_tanh".into()), ..c.clone() };
        let e = tanh.apply(&mut Variant::B16.config(), &facts()).unwrap_err().to_string();
        assert!(e.contains("hidden_act") && e.contains("gelu_pytorch_tanh"), "{e}");
        let e = HfConfig::from_json("{\"hidden_size\": \"wide\"}", "x/config.json").unwrap_err().to_string();
        assert!(e.starts_with("x/config.json: `config.json`: not a valid transformers config"), "{e}");
    }

    #[test]
    fn without_a_config_every_guess_is_listed() {
        let cfg = Variant::B16.config();
        let a = HfConfig::missing(None, &cfg, &facts());
        assert_eq!(a.len(), 4, "{a:?}");
        assert!(a[0].starts_with("num_attention_heads: 12 assumed (64-wide heads"), "{a:?}");
        assert!(a[0].contains("config.json"), "{a:?}");
        let meta = TensorFacts { heads_from_periods: Some(12), stored_periods: true, ..facts() };
        let a = HfConfig::missing(None, &cfg, &meta);
        assert!(a.iter().all(|s| !s.starts_with("num_attention_heads") && !s.starts_with("rope_theta")), "{a:?}");
    }
}
