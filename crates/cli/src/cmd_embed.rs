//! `dreamitate embed`: not built yet.

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum EmbedCommand {}

pub fn run(command: EmbedCommand) -> anyhow::Result<()> {
    match command {}
}
