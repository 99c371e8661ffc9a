//! `dreamitate reward`: not built yet.

#[derive(Debug, clap::Args)]
pub struct RewardArgs {}

pub fn run(_args: RewardArgs) -> anyhow::Result<()> {
    anyhow::bail!("the reward command is not built yet")
}
