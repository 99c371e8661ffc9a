//! `dreamitate dream`: not built yet.

#[derive(Debug, clap::Args)]
pub struct DreamArgs {}

pub fn run(_args: DreamArgs) -> anyhow::Result<()> {
    anyhow::bail!("dreaming is not built yet")
}
