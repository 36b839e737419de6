//! The main job: `invs-runtime --config config/crossroad.toml`.

use std::path::Path;

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(config: &Path, _args: Args) -> anyhow::Result<()> {
    let (_cfg, _path) = super::load_config(config)?;
    anyhow::bail!("the main job is not implemented yet (issue 2)")
}
