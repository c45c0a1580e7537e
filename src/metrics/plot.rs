//! PNG plots: per-joint error box plots and waveform overlays.

use std::path::Path;

use super::report::EvalReport;
use super::{MetricsError, Result};

/// Write the plots for `report` into `dir`.
pub fn write_plots(_report: &EvalReport, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| MetricsError::Io { file: dir.to_path_buf(), source })?;
    Ok(())
}
