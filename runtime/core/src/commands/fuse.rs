//! `invs-runtime fuse` (not built yet: issue 3).

#[allow(unused_imports)]
use std::path::Path;

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_config: &Path, _args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`invs-runtime fuse` is not implemented yet (issue 3)")
}
