//! Clean shutdown on SIGINT/SIGTERM.
//!
//! The runtime owns these two signals: [`install`] sets a sticky flag when either arrives
//! and the process's loop checks [`requested`]. Nodes and WaitSets are created with
//! iceoryx2's own signal handling off (its flag is consumed by whichever call reads it
//! first, which loses requests in a process with several waits); a signal still wakes a
//! blocked WaitSet or sleep (they return early), and the loop then sees the flag, leaves,
//! and drops its ports, which releases their shared memory.

use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();

fn flag() -> &'static Arc<AtomicBool> {
    FLAG.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Installs the SIGINT/SIGTERM handlers (idempotent).
pub fn install() -> std::io::Result<()> {
    static INSTALLED: OnceLock<()> = OnceLock::new();
    if INSTALLED.get().is_some() {
        return Ok(());
    }
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(flag()))?;
    }
    let _ = INSTALLED.set(());
    Ok(())
}

/// Whether SIGINT or SIGTERM has arrived (or [`request`] was called).
pub fn requested() -> bool {
    flag().load(Ordering::Relaxed)
}

/// Asks this process's loops to stop, as a signal would.
pub fn request() {
    flag().store(true, Ordering::Relaxed);
}
