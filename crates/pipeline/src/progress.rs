//! How long work reports how far it got. The library only calls back; the binary draws
//! terminal bars and the Python package forwards to a user's callback.

/// A receiver of progress, shared by the threads of a stage.
pub trait Progress: Sync {
    /// `done` of `total` units (once known) of the work named `what`: a training's steps, a
    /// recording's frames; `loss` where the work is a training.
    fn update(&self, what: &str, done: u64, total: Option<u64>, loss: Option<f64>);
    /// The work named `what` is finished (its bar can go).
    fn finish(&self, what: &str);
}

/// Progress that goes nowhere: tests, and callers that print their own.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {
    fn update(&self, _: &str, _: u64, _: Option<u64>, _: Option<f64>) {}
    fn finish(&self, _: &str) {}
}
