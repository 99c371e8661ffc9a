//! `dreamitate sim`: not built yet.

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum SimCommand {}

pub fn run(command: SimCommand) -> anyhow::Result<()> {
    match command {}
}
