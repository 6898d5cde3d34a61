//! The server's two CPU pools (STYLE.md "named pools"): predictions preprocess on one, labelling
//! and evaluations run on the other, whose threads have the lowest scheduling priority. Separate
//! pools alone would not protect serving: on two cores the OS shares time evenly between
//! runnable threads, so a batch job with a thread per core would still take half the CPU from a
//! prediction. On Linux a batch thread runs under `SCHED_IDLE`, which any normal thread preempts
//! as soon as it wakes: with only a nice value of +10 a prediction still waited for the batch
//! thread on its core often enough to take its p99 from 16 to 35 ms while a labelling job ran
//! (`benches/predict_while_labelling.sh`; 14–21 ms under `SCHED_IDLE`, issue 19 target 4). Batch
//! work gets what predictions leave: under a saturating load it all but stops until the load
//! goes.

use std::sync::Arc;

/// Nice value of the batch pool's threads (Linux: +10 of 19; a normal thread gets ~10× the CPU
/// of one at +10 when both want it). It orders them only where `SCHED_IDLE` could not be set.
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

/// The pool labelling and evaluation items run on: one thread per core under `SCHED_IDLE` (Linux)
/// at nice [`BATCH_NICE`].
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
/// one thread's nice value) and its policy to `SCHED_IDLE` (which needs no privilege). A failure
/// is logged and the thread keeps what it had.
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
        // SAFETY: as above; the parameter is a plain struct the call only reads.
        let status = unsafe {
            let param = libc::sched_param { sched_priority: 0 };
            libc::sched_setscheduler(libc::gettid(), libc::SCHED_IDLE, &param)
        };
        if status != 0 {
            tracing::warn!(error = %std::io::Error::last_os_error(),
                           "could not move a batch thread to SCHED_IDLE");
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}

/// Whether the calling thread runs under `SCHED_IDLE` (Linux), for tests.
pub fn current_is_idle_class() -> bool {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: sched_getscheduler(0) only reads the calling thread's policy.
        unsafe { libc::sched_getscheduler(0) == libc::SCHED_IDLE }
    }
    #[cfg(not(target_os = "linux"))]
    false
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
    fn batch_threads_are_niced_and_idle_class_and_prediction_threads_are_not() {
        let before = current_nice();
        let batch = batch_pool().install(|| (current_nice(), current_is_idle_class()));
        let predict = prediction_pool().install(|| (current_nice(), current_is_idle_class()));
        assert_eq!(batch, (BATCH_NICE, cfg!(target_os = "linux")));
        assert_eq!(predict, (before, false));
        assert_eq!(current_nice(), before, "the caller keeps its priority");
        assert!(!current_is_idle_class(), "the caller keeps its policy");
    }
}
