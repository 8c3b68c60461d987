//! The independent watchdog (RELIABILITY 7): a thread of its own that forces the safe output
//! when the worker stops ticking (stalled or panicked) while a job is armed or running.
//!
//! Rule: while `busy`, the worker's heartbeat must advance at least every
//! [`WATCHDOG_TIMEOUT`] (checked every [`WATCHDOG_POLL`]); otherwise the watchdog forces the
//! safe value through the backend's [`super::backend::SafeOutput`] (for UDP: a safe packet
//! through a cloned socket; the target's own host-silence timeout backs it up), and flags the
//! stall, so the worker fails the job with a watchdog fault if it ever resumes.

use super::worker::WorkerShared;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Longest the worker may go without a tick while busy (VM hiccups reach several ms).
pub const WATCHDOG_TIMEOUT: Duration = Duration::from_millis(50);
/// How often the watchdog looks.
pub const WATCHDOG_POLL: Duration = Duration::from_millis(5);

/// Start the watchdog thread; it ends when `shared` is the last reference left.
pub fn spawn(shared: Arc<WorkerShared>) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("rt-watchdog".into())
        .spawn(move || watch(&shared))
}

fn watch(shared: &Arc<WorkerShared>) {
    let mut last = shared.heartbeat.load(Ordering::Relaxed);
    let mut since = Instant::now();
    let mut tripped = false;
    while Arc::strong_count(shared) > 1 {
        std::thread::sleep(WATCHDOG_POLL);
        let beat = shared.heartbeat.load(Ordering::Relaxed);
        let busy = shared.busy.load(Ordering::Acquire);
        if beat != last || !busy {
            last = beat;
            since = Instant::now();
            tripped = false;
            continue;
        }
        let stalled = since.elapsed();
        if stalled >= WATCHDOG_TIMEOUT && !tripped {
            tripped = true;
            if let Some(safe) = shared.safe.lock().expect("safe-output slot").as_ref() {
                safe.force_safe();
            }
            let ms = stalled.as_millis().clamp(1, u32::MAX as u128) as u32;
            shared.watchdog_ms.store(ms, Ordering::Release);
            tracing::error!(
                stalled_ms = ms,
                "watchdog: worker stalled, output forced safe"
            );
        }
    }
}
