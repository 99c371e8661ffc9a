//! `dreamitate bank`: not built yet.

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum BankCommand {}

pub fn run(command: BankCommand) -> anyhow::Result<()> {
    match command {}
}
