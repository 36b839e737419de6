//! `invs-runtime detect` (not built yet: issue 4).

#[allow(unused_imports)]
use std::path::Path;

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_config: &Path, _args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`invs-runtime detect` is not implemented yet (issue 4)")
}
