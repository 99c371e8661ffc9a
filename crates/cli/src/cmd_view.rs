//! `dreamitate view`: where the page of a run or an episode is, opened in a browser on request.

use anyhow::bail;
use std::path::PathBuf;

/// Print the path of the report page (report.html) of a run folder or an episode folder.
///
/// A run folder's page is written by the command that made the run (quickstart, experiment,
/// learn and evaluate, detector eval --report);
/// an episode folder without a page gets one (an animation of every view).
///
/// Example: dreamitate view runs/quickstart --open
#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    /// A run folder (holding report.html) or an episode folder (holding episode.json).
    path: PathBuf,
    /// Also open the page in a browser (xdg-open, or a browser found on the PATH); without
    /// one, the path is printed and nothing else happens.
    #[arg(long)]
    open: bool,
}

/// Programs that open a page, tried in order.
const OPENERS: [&str; 5] = ["xdg-open", "open", "chromium", "firefox", "google-chrome"];

pub fn run(a: ViewArgs) -> anyhow::Result<()> {
    let page = a.path.join(dreamitate_report::PAGE);
    let page = if page.is_file() {
        page
    } else if a.path.join("episode.json").is_file() {
        dreamitate_report::episode::write_episode_page(&a.path)?
    } else {
        bail!(
            "{} has no {} and is not an episode folder (no episode.json): give a run folder \
             made by quickstart, experiment, learn, evaluate or detector eval --report, or an \
             episode",
            a.path.display(),
            dreamitate_report::PAGE
        );
    };
    println!("{}", page.display());
    if a.open {
        let opened = OPENERS.iter().any(|p| {
            std::process::Command::new(p)
                .arg(&page)
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .spawn()
                .is_ok()
        });
        if !opened {
            eprintln!(
                "no browser found (tried {}): open the path above by hand",
                OPENERS.join(", ")
            );
        }
    }
    Ok(())
}
