//! Progress bars for long work. Libraries report progress through plain callbacks; only the
//! binary knows about terminals.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `total` steps with a message, drawn on stderr (hidden when stderr is not a TTY).
pub fn bar(total: u64, message: impl Into<String>) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:>12} [{elapsed_precise}] {wide_bar} {pos}/{len} ({eta} left)",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(message.into());
    bar
}
