//! `ductmix figures DIR`: re-render a run's figures from its CSVs; in a
//! sweep's folder (it holds `sweep.json`) the sweep's tables and figures are
//! redrawn from its cases' CSVs and summaries (the merge).

use crate::common::CliError;
use std::path::Path;

pub fn figures(dir: &Path) -> Result<(), CliError> {
    if dir.join("sweep.json").is_file() {
        say!("{}", ductmix_study::sweep::merge(dir)?);
        return Ok(());
    }
    let n = ductmix_figures::rerender(dir).map_err(CliError::Input)?;
    say!("re-rendered {n} figure(s) in {}", dir.display());
    Ok(())
}
