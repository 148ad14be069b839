//! `ductmix figures DIR`: re-render a run's figures from its CSVs.

use crate::common::CliError;
use std::path::Path;

pub fn figures(dir: &Path) -> Result<(), CliError> {
    let n = ductmix_figures::rerender(dir).map_err(CliError::Input)?;
    println!("re-rendered {n} figure(s) in {}", dir.display());
    Ok(())
}
