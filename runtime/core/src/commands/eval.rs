//! `invs-runtime eval` (not built yet: issue 3).

#[allow(unused_imports)]
use std::path::Path;

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`invs-runtime eval` is not implemented yet (issue 3)")
}
