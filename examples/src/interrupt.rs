//! Ctrl-C (and SIGTERM/SIGHUP) as a polite request to stop: the training loop checks
//! [`Interrupt::requested`] once per update, saves a checkpoint and returns normally.
//!
//! The signal handler itself only sets an [`AtomicBool`]; all the work (saving, flushing the logs)
//! happens on the training thread at a point where the state is consistent. A **second** Ctrl-C
//! while the first is being handled exits the process at once with status 130, so a user is never
//! stuck behind a slow save.
//!
//! The handler is process-wide: [`install`] registers it on first call and every later call
//! returns a handle to the same flag (it never panics and never fails for being called twice).
//!
//! ```no_run
//! # fn main() -> Result<(), av_examples::interrupt::InterruptError> {
//! let interrupt = av_examples::interrupt::install()?;
//! for update in 0.. {
//!     // ... collect a rollout and update the policy ...
//!     if interrupt.requested() {
//!         println!("interrupted after update {update}: saving a checkpoint");
//!         // save the checkpoint, flush the logs, then return normally
//!         break;
//!     }
//! }
//! # Ok(())
//! # }
//! ```

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock, PoisonError};

/// Exit status after a second interrupt: 128 + SIGINT, what shells report for Ctrl-C.
pub const FORCED_EXIT_CODE: i32 = 130;

/// The signal handler could not be installed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum InterruptError {
    /// Another part of the program already registered its own Ctrl-C handler with the `ctrlc`
    /// crate (not through [`install`]).
    #[error("cannot install the Ctrl-C handler: another handler is already registered")]
    AlreadyHandled,
    /// The operating system refused the signal handler.
    #[error("cannot install the Ctrl-C handler: {0}")]
    System(String),
}

/// A shared stop-request flag: set by Ctrl-C once [`install`]ed, or by [`request`](Self::request).
///
/// Cheap to clone; clones share the flag.
#[derive(Debug, Clone)]
pub struct Interrupt {
    flag: Arc<AtomicBool>,
}

impl Interrupt {
    /// A flag connected to no signal, for tests and for callers that stop a loop themselves.
    pub fn detached() -> Self {
        Self {
            flag: Arc::new(AtomicBool::new(false)),
        }
    }

    /// Whether a stop was requested (Ctrl-C was pressed, or [`request`](Self::request) called).
    pub fn requested(&self) -> bool {
        self.flag.load(Ordering::SeqCst)
    }

    /// Requests a stop, as Ctrl-C does.
    pub fn request(&self) {
        self.flag.store(true, Ordering::SeqCst);
    }
}

/// The process-wide flag and whether the handler has been registered.
static PROCESS_FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
static INSTALLED: Mutex<bool> = Mutex::new(false);

/// Installs the process-wide Ctrl-C / SIGTERM / SIGHUP handler (once) and returns a handle to its
/// flag. Later calls return a handle to the same flag.
///
/// The first signal sets the flag; a second one, while the flag is still set, exits the process
/// with [`FORCED_EXIT_CODE`].
pub fn install() -> Result<Interrupt, InterruptError> {
    let flag = Arc::clone(PROCESS_FLAG.get_or_init(|| Arc::new(AtomicBool::new(false))));
    let mut installed = INSTALLED.lock().unwrap_or_else(PoisonError::into_inner);
    if !*installed {
        let handler_flag = Arc::clone(&flag);
        ctrlc::set_handler(move || {
            if handler_flag.swap(true, Ordering::SeqCst) {
                eprintln!("\ninterrupted twice: exiting without saving");
                std::process::exit(FORCED_EXIT_CODE);
            }
            eprintln!("\ninterrupt: finishing this update and saving (Ctrl-C again to quit now)");
        })
        .map_err(|e| match e {
            ctrlc::Error::MultipleHandlers => InterruptError::AlreadyHandled,
            other => InterruptError::System(other.to_string()),
        })?;
        *installed = true;
    }
    Ok(Interrupt { flag })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detached_flags_are_independent_and_clones_share() {
        let a = Interrupt::detached();
        let b = Interrupt::detached();
        let a2 = a.clone();
        assert!(!a.requested());
        a.request();
        assert!(a2.requested());
        assert!(!b.requested());
    }
}
