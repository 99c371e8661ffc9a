//! `dreamitate pilqr`: not built yet.

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum PilqrCommand {}

pub fn run(command: PilqrCommand) -> anyhow::Result<()> {
    match command {}
}
