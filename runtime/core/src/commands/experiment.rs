//! `invs-runtime experiment` (not built yet: issue 6).

#[allow(unused_imports)]
use std::path::Path;

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_config: &Path, _args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`invs-runtime experiment` is not implemented yet (issue 6)")
}
