//! The runtime's one SIGINT/SIGTERM handler, for the processes that poll a stop flag in their
//! own loops (the orchestrator, the bridge). Nodes do not need it: their WaitSets end on
//! iceoryx2's own handler ([`crate::should_stop`]).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, PoisonError};

/// Raises `flag` whenever the process receives SIGINT or SIGTERM (signal-hook: the action only
/// stores to the atomic, and a handler installed before it still runs).
///
/// Installs once per flag: a later call with the same flag does nothing, so a caller that runs
/// many times in one process (the orchestrator, once per K of a scale sweep) does not stack
/// handlers. Clearing the flag between runs is the caller's business.
pub fn raise_on_stop_signals(flag: &'static AtomicBool) -> std::io::Result<()> {
    static INSTALLED: Mutex<Vec<usize>> = Mutex::new(Vec::new());
    let mut installed = INSTALLED.lock().unwrap_or_else(PoisonError::into_inner);
    let key = std::ptr::from_ref(flag) as usize;
    if installed.contains(&key) {
        return Ok(());
    }
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // SAFETY: the action is an atomic store, which is async-signal-safe; it allocates
        // nothing and takes no lock.
        unsafe {
            signal_hook::low_level::register(signal, move || flag.store(true, Ordering::SeqCst))
        }?;
    }
    installed.push(key);
    Ok(())
}
