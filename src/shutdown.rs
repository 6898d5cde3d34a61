//! One shutdown signal for the server, its job workers and `scancov label` (STYLE.md: "shutdown
//! is a type"). Whoever owns the process triggers it once (a signal, a test's drop); everything
//! holding a clone stops claiming, hands running work back and exits.

use tokio_util::sync::CancellationToken;

/// A cloneable stop signal: [`Shutdown::trigger`] on any clone resolves [`Shutdown::wait`] on
/// all of them, now and later.
#[derive(Debug, Clone, Default)]
pub struct Shutdown(CancellationToken);

impl Shutdown {
    pub fn new() -> Self {
        Self::default()
    }

    /// Starts the shutdown; later calls do nothing more.
    pub fn trigger(&self) {
        self.0.cancel();
    }

    pub fn is_triggered(&self) -> bool {
        self.0.is_cancelled()
    }

    /// Resolves once the shutdown is triggered (at once if it already was).
    pub async fn wait(&self) {
        self.0.cancelled().await
    }

    /// Triggers on Ctrl-C or SIGTERM. The handlers are installed before this returns (so a
    /// signal sent right after, say, the "serving" line is not fatal); the wait runs as a task on
    /// the current runtime.
    pub fn on_signals(&self) {
        let shutdown = self.clone();
        #[cfg(unix)]
        let term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate());
        tokio::spawn(async move {
            let ctrl_c = tokio::signal::ctrl_c();
            #[cfg(unix)]
            match term {
                Ok(mut term) => {
                    tokio::select! {
                        _ = ctrl_c => {}
                        _ = term.recv() => {}
                    }
                }
                Err(e) => {
                    tracing::warn!(error = %e, "no SIGTERM handler; only Ctrl-C stops the process");
                    let _ = ctrl_c.await;
                }
            }
            #[cfg(not(unix))]
            let _ = ctrl_c.await;
            shutdown.trigger();
        });
    }

    /// A guard that triggers this shutdown when dropped (a test's server stops with its scope).
    pub fn drop_guard(&self) -> ShutdownGuard {
        ShutdownGuard(self.clone())
    }
}

/// Triggers its [`Shutdown`] on drop.
#[derive(Debug)]
pub struct ShutdownGuard(Shutdown);

impl Drop for ShutdownGuard {
    fn drop(&mut self) {
        self.0.trigger();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn every_clone_sees_one_trigger_and_late_waiters_resolve_at_once() {
        let a = Shutdown::new();
        let b = a.clone();
        let waiter = tokio::spawn(async move { b.wait().await });
        assert!(!a.is_triggered());
        drop(a.drop_guard());
        waiter.await.unwrap();
        assert!(a.is_triggered());
        tokio::time::timeout(std::time::Duration::from_secs(1), a.clone().wait())
            .await
            .expect("a waiter after the trigger resolves at once");
    }
}
