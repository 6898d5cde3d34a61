//! The server's two CPU pools (STYLE.md "named pools"): predictions preprocess on one, labelling
//! and evaluations run on the other, whose threads have a lower scheduling priority. Separate
//! pools alone would not protect serving: on two cores the OS shares time evenly between
//! runnable threads, so a batch job with a thread per core would still take half the CPU from a
//! prediction. A niced batch thread yields to a normal one.

use std::sync::Arc;

/// Nice value of the batch pool's threads (Linux: +10 of 19; a normal thread gets ~10× the CPU
/// of one at +10 when both want it).
pub const BATCH_NICE: i32 = 10;

/// The pool prediction preprocessing runs on: one thread per core, normal priority.
pub fn prediction_pool() -> Arc<rayon::ThreadPool> {
    Arc::new(
        rayon::ThreadPoolBuilder::new()
            .thread_name(|i| format!("predict-{i}"))
            .build()
            .expect("starting the prediction pool"),
    )
}

/// The pool labelling and evaluation items run on: one thread per core at nice
/// [`BATCH_NICE`].
pub fn batch_pool() -> Arc<rayon::ThreadPool> {
    Arc::new(
        rayon::ThreadPoolBuilder::new()
            .thread_name(|i| format!("batch-{i}"))
            .start_handler(|_| lower_priority(BATCH_NICE))
            .build()
            .expect("starting the batch pool"),
    )
}

/// Lowers the calling thread's priority to `nice` (on Linux `setpriority(PRIO_PROCESS, tid)` sets
/// one thread's nice value). A failure is logged and the thread keeps its priority.
fn lower_priority(nice: i32) {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: gettid and setpriority have no memory-safety preconditions.
        let status = unsafe {
            let tid = libc::gettid();
            libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, nice)
        };
        if status != 0 {
            tracing::warn!(nice, error = %std::io::Error::last_os_error(),
                           "could not lower a batch thread's priority");
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}

/// The nice value of the calling thread (Linux), for tests.
pub fn current_nice() -> i32 {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: as above; errno is cleared first because -1 is a valid priority.
        unsafe {
            *libc::__errno_location() = 0;
            libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t)
        }
    }
    #[cfg(not(target_os = "linux"))]
    0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batch_threads_are_niced_and_prediction_threads_are_not() {
        let before = current_nice();
        let batch = batch_pool().install(current_nice);
        let predict = prediction_pool().install(current_nice);
        assert_eq!(batch, BATCH_NICE);
        assert_eq!(predict, before);
        assert_eq!(current_nice(), before, "the caller keeps its priority");
    }
}
