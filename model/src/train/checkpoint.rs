//! Training checkpoints (docs/train.md#checkpoints): the head's parameters under their head-file
//! names, both Adam moments, the data order and the generator state, in one safetensors file
//! written atomically. Resuming with the same settings reproduces the next step exactly.

use std::path::Path;

use b3d_engine::rng::Rng;
use b3d_engine::{Gpu, Tensor};

use super::{TrainConfig, TrainError, Trainer};
use crate::biomech_head::{HeadConfig, HeadWeights};
use crate::weights::{WeightsFile, WeightsWriter};

const FORMAT: &str = "b3d-train-checkpoint";

/// The settings a resumed run must share with the checkpoint (the step budget may change: the
/// schedule is then recomputed for the new total).
fn fingerprint(cfg: &TrainConfig) -> String {
    format!("{:?}", TrainConfig { steps: 0, ..cfg.clone() })
}

impl Trainer {
    /// Writes the run's state to `path` (temporary file, sync, rename).
    pub fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        let mut w = WeightsWriter::new();
        w.metadata("format", FORMAT)
            .metadata("version", "1")
            .metadata("step", self.step.to_string())
            .metadata("rng", self.rng.state().to_string())
            .metadata("cursor", self.cursor.to_string())
            .metadata("rows", self.rows.to_string())
            .metadata("token", self.head_cfg.token.to_string())
            .metadata("hidden", self.head_cfg.hidden.to_string())
            .metadata("config", fingerprint(&self.cfg));
        for p in &self.params {
            w.f32(&p.name, &p.shape, &p.w.read_f32()?)?;
            w.f32(&format!("adam.m.{}", p.name), &p.shape, &p.m.read_f32()?)?;
            w.f32(&format!("adam.v.{}", p.name), &p.shape, &p.v.read_f32()?)?;
        }
        let order: Vec<i64> = self.order.iter().map(|&i| i as i64).collect();
        w.i64("order", &[order.len()], &order)?;
        w.write(path)?;
        Ok(())
    }

    /// Continues the run saved at `path` with `cfg` over `rows` data rows; refuses a checkpoint
    /// of other settings, another data size or a damaged file, naming what differs.
    pub fn resume(gpu: &Gpu, path: &Path, cfg: TrainConfig, rows: usize) -> Result<Trainer, TrainError> {
        Self::resume_with_model(gpu, path, cfg, rows, b3d_ik::lm::cpu::IkModel::b3d99())
    }

    /// [`Trainer::resume`] on `ik` (see [`Trainer::with_model`]).
    pub fn resume_with_model(
        gpu: &Gpu,
        path: &Path,
        cfg: TrainConfig,
        rows: usize,
        ik: b3d_ik::lm::cpu::IkModel,
    ) -> Result<Trainer, TrainError> {
        let file = path.display().to_string();
        let bad = |detail: String| TrainError::Checkpoint { file: file.clone(), detail };
        let f = WeightsFile::open(path)?;
        let meta = f.metadata().cloned().unwrap_or_default();
        let get = |k: &str| meta.get(k).cloned().ok_or_else(|| bad(format!("metadata `{k}` is missing")));
        if get("format")? != FORMAT {
            return Err(bad(format!("metadata `format` is `{}`, expected `{FORMAT}`", get("format")?)));
        }
        let num = |k: &str| -> Result<u64, TrainError> {
            let v = get(k)?;
            v.parse().map_err(|_| bad(format!("metadata `{k}` = `{v}` is not a whole number")))
        };
        if get("config")? != fingerprint(&cfg) {
            return Err(bad(format!(
                "it was written with other settings:\n  checkpoint: {}\n  now:        {}",
                get("config")?,
                fingerprint(&cfg)
            )));
        }
        if num("rows")? as usize != rows {
            return Err(bad(format!("it was written for {} data rows, the data has {rows}", num("rows")?)));
        }
        let head_cfg = HeadConfig { token: num("token")? as usize, hidden: num("hidden")? as usize };
        // Start from a head of the right shapes, then overwrite every tensor from the file.
        let mut t = Trainer::with_model(gpu, &HeadWeights::random(head_cfg, 0), cfg, rows, ik)?;
        for p in &mut t.params {
            let shape: &[usize] = &p.shape;
            p.w = Tensor::from_f32(gpu, shape, &f.values::<f32>(&p.name, shape)?)?;
            p.m = Tensor::from_f32(gpu, shape, &f.values::<f32>(&format!("adam.m.{}", p.name), shape)?)?;
            p.v = Tensor::from_f32(gpu, shape, &f.values::<f32>(&format!("adam.v.{}", p.name), shape)?)?;
        }
        let order = f.indices("order", &f.values::<i64>("order", &[rows][..])?, rows, "data row")?;
        let cursor = num("cursor")? as usize;
        if cursor > rows {
            return Err(bad(format!("cursor {cursor} is past the {rows} rows")));
        }
        t.order = order;
        t.cursor = cursor;
        t.step = num("step")?;
        t.rng = Rng::new(num("rng")?);
        // The weights must still make a valid head (finite, the head's shapes).
        t.weights()?;
        Ok(t)
    }
}
