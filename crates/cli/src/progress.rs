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

/// A bar for a training loop: the steps done, and the latest loss as its message (refreshed
/// at most every 25 steps so the terminal is not flooded). Every trainer of the binary reports
/// through one of these.
pub struct TrainingBar(ProgressBar);

impl TrainingBar {
    pub fn new(name: &str) -> Self {
        Self(bar(0, name.to_string()))
    }

    /// `done` steps of `total` (once known), the latest loss.
    pub fn step(&self, done: u64, total: Option<u64>, loss: f64) {
        if let Some(t) = total {
            self.0.set_length(t);
        }
        self.0.set_position(done);
        if done % 25 == 1 || total == Some(done) {
            self.0.set_message(format!("loss {loss:.3}"));
        }
    }

    /// `done` units of `total` (once known) of work that has no loss.
    pub fn position(&self, done: u64, total: Option<u64>) {
        if let Some(t) = total {
            self.0.set_length(t);
        }
        self.0.set_position(done);
    }

    pub fn finish(&self) {
        self.0.finish_and_clear();
    }
}

/// The pipeline's progress as terminal bars, one per piece of work, made on its first update.
#[derive(Default)]
pub struct Bars(std::sync::Mutex<std::collections::BTreeMap<String, TrainingBar>>);

impl dreamitate_pipeline::Progress for Bars {
    fn update(&self, what: &str, done: u64, total: Option<u64>, loss: Option<f64>) {
        let Ok(mut bars) = self.0.lock() else { return };
        let bar = bars
            .entry(what.to_string())
            .or_insert_with(|| TrainingBar::new(what));
        match loss {
            Some(l) => bar.step(done, total, l),
            None => bar.position(done, total),
        }
    }

    fn finish(&self, what: &str) {
        if let Ok(mut bars) = self.0.lock()
            && let Some(bar) = bars.remove(what)
        {
            bar.finish();
        }
    }
}
