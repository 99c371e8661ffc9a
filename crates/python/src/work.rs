//! Long work from Python: a stage runs on a worker thread while the calling thread waits with
//! the interpreter detached, waking every [`POLL`] to hand progress to the user's callback and
//! to let Python's signal handlers run (`Python::check_signals` acts only on the main thread,
//! which is why the work does not run there).
//!
//! A callback that raises, a Ctrl-C (`KeyboardInterrupt`) or an exception raised by Python code
//! the work itself calls (a robot's method) sets the [`Hook`]'s stop flag; the work checks it
//! between iterations (a training step, a rollout), fails, drops its staging folder, and the
//! caller gets that first exception back unchanged. A stopped stage therefore leaves no output.

use crate::err;
use pyo3::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// How often the waiting thread wakes to check for signals: short enough that Ctrl-C feels
/// immediate, long enough to cost nothing next to the work.
const POLL: Duration = Duration::from_millis(50);

/// One progress report: `done` of `total` units of the work named `stage`.
struct Update {
    stage: String,
    done: u64,
    total: Option<u64>,
}

/// What the work sees of its caller: the stop flag, where to report progress and where to
/// leave an exception raised by Python code it called. Cheap to clone into a robot factory.
#[derive(Clone)]
pub(crate) struct Hook {
    stop: Arc<AtomicBool>,
    error: Arc<Mutex<Option<PyErr>>>,
    updates: mpsc::Sender<Update>,
}

impl Hook {
    /// Whether the caller asked the work to stop.
    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// The stop flag itself, for library work that checks it between its own steps.
    pub fn stop_flag(&self) -> &AtomicBool {
        &self.stop
    }

    /// Reports progress (dropped silently once the caller has gone).
    pub fn progress(&self, stage: &str, done: u64, total: Option<u64>) {
        let _ = self.updates.send(Update {
            stage: stage.to_string(),
            done,
            total,
        });
    }

    /// Keeps `e` (the first exception wins) to be raised to the caller, and stops the work.
    pub fn fail(&self, e: PyErr) {
        if let Ok(mut slot) = self.error.lock()
            && slot.is_none()
        {
            *slot = Some(e);
        }
        self.stop.store(true, Ordering::SeqCst);
    }
}

/// The error a work returns once it noticed the stop flag; the caller replaces it by the
/// exception that set the flag.
#[derive(Debug)]
pub(crate) struct Stopped;

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("stopped by the caller")
    }
}

impl std::error::Error for Stopped {}

/// Runs `work` on a worker thread, calling `callback(stage, done, total)` on this thread for
/// each progress report and checking for signals meanwhile. Returns the work's result, or the
/// exception that stopped it, or the work's error as a `DreamitateError`.
pub(crate) fn run<T, E>(
    py: Python<'_>,
    callback: Option<&Bound<'_, PyAny>>,
    work: impl FnOnce(&Hook) -> Result<T, E> + Send,
) -> PyResult<T>
where
    T: Send,
    E: std::fmt::Display + Send,
{
    let (tx, rx) = mpsc::channel();
    let hook = Hook {
        stop: Arc::new(AtomicBool::new(false)),
        error: Arc::new(Mutex::new(None)),
        updates: tx,
    };
    // A `Receiver` is not `Sync`; the detached wait borrows it through a mutex.
    let rx = Mutex::new(rx);
    let deliver = |u: Update| {
        if let Some(cb) = callback
            && !hook.stopped()
            && let Err(e) = cb.call1((u.stage, u.done, u.total))
        {
            hook.fail(e);
        }
    };
    let joined = std::thread::scope(|s| {
        let worker = s.spawn(|| work(&hook));
        loop {
            let next = py.detach(|| match rx.lock() {
                Ok(r) => r.recv_timeout(POLL),
                Err(_) => Err(RecvTimeoutError::Disconnected),
            });
            match next {
                Ok(u) => deliver(u),
                Err(RecvTimeoutError::Timeout) if !worker.is_finished() => {}
                Err(_) => break,
            }
            if let Err(e) = py.check_signals() {
                hook.fail(e);
            }
            if worker.is_finished() {
                break;
            }
        }
        let result = py.detach(|| worker.join());
        // The reports sent after the last wake-up (the final step's).
        if let Ok(r) = rx.lock() {
            while let Ok(u) = r.try_recv() {
                deliver(u);
            }
        }
        result
    });
    let stored = hook.error.lock().ok().and_then(|mut e| e.take());
    if let Some(e) = stored {
        return Err(e);
    }
    match joined {
        Ok(result) => result.map_err(err),
        Err(_) => Err(err("the work panicked (a bug: please report it)")),
    }
}
