//! `dreamitate detector`: not built yet.

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum DetectorCommand {}

pub fn run(command: DetectorCommand) -> anyhow::Result<()> {
    match command {}
}
