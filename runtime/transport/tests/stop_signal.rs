//! The stop-signal handler in a process of its own: a SIGTERM or SIGINT the handler did not
//! catch would end this test binary (the default action), so a missing handler fails loudly.
//! One test function, so no other test's signals interleave.

use invs_transport::stop_signal::raise_on_stop_signals;
use std::sync::atomic::{AtomicBool, Ordering};

static FIRST: AtomicBool = AtomicBool::new(false);
static SECOND: AtomicBool = AtomicBool::new(false);

#[test]
fn sigint_and_sigterm_raise_every_registered_flag_once_installed() {
    raise_on_stop_signals(&FIRST).unwrap();
    // Installing again is a no-op, not a second handler.
    raise_on_stop_signals(&FIRST).unwrap();
    raise_on_stop_signals(&SECOND).unwrap();
    assert!(!FIRST.load(Ordering::SeqCst) && !SECOND.load(Ordering::SeqCst));

    signal_hook::low_level::raise(signal_hook::consts::SIGTERM).unwrap();
    assert!(
        FIRST.load(Ordering::SeqCst),
        "SIGTERM raised the first flag"
    );
    assert!(
        SECOND.load(Ordering::SeqCst),
        "SIGTERM raised the second flag"
    );

    FIRST.store(false, Ordering::SeqCst);
    SECOND.store(false, Ordering::SeqCst);
    signal_hook::low_level::raise(signal_hook::consts::SIGINT).unwrap();
    assert!(FIRST.load(Ordering::SeqCst), "SIGINT raised the first flag");
    assert!(
        SECOND.load(Ordering::SeqCst),
        "SIGINT raised the second flag"
    );
}
