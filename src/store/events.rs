//! Queue events between hosts (issue 17): on PostgreSQL every statement that makes work claimable
//! sends `NOTIFY scancov_work`, and every cancel or delete `NOTIFY scancov_cancel, '<job id>'`,
//! in its own transaction (delivered on commit); [`Store::listen`] receives them. SQLite has one
//! host, whose in-process flags and wake-up need none of this: there every call is a no-op.
//!
//! A notification is a hint, not the record: one lost while a listener reconnects costs only
//! latency — idle workers still poll, and a cancelled item's next heartbeat is refused.

use sqlx::AnyConnection;
use sqlx::postgres::PgListener;

use super::{Backend, Store, StoreError};

const WORK: &str = "scancov_work";
const CANCEL: &str = "scancov_cancel";

/// What another host did to the queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QueueEvent {
    /// Items became claimable (a submission, a retry, a hand-back).
    Work,
    /// A job was cancelled or deleted: stop its running items.
    Cancel(i64),
}

/// A PostgreSQL connection listening for [`QueueEvent`]s.
pub struct QueueEvents {
    listener: PgListener,
}

impl QueueEvents {
    /// The next event; reconnects by itself after a lost connection (events sent meanwhile
    /// are lost). Unknown payloads are skipped.
    pub async fn next(&mut self) -> Result<QueueEvent, StoreError> {
        loop {
            let n = self.listener.recv().await?;
            match n.channel() {
                WORK => return Ok(QueueEvent::Work),
                CANCEL => {
                    if let Ok(id) = n.payload().parse() {
                        return Ok(QueueEvent::Cancel(id));
                    }
                }
                _ => {}
            }
        }
    }
}

impl Store {
    /// A listener for other hosts' queue events; `None` on SQLite.
    pub async fn listen(&self) -> Result<Option<QueueEvents>, StoreError> {
        let Some(url) = &self.url else {
            return Ok(None);
        };
        let mut listener = PgListener::connect(url).await?;
        listener.listen_all([WORK, CANCEL]).await?;
        Ok(Some(QueueEvents { listener }))
    }
}

/// Sends `NOTIFY scancov_work` in `tx` (PostgreSQL only).
pub(crate) async fn notify_work(
    tx: &mut AnyConnection,
    backend: Backend,
) -> Result<(), StoreError> {
    notify(tx, backend, WORK, "").await
}

/// Sends `NOTIFY scancov_cancel, '<job_id>'` in `tx` (PostgreSQL only).
pub(crate) async fn notify_cancel(
    tx: &mut AnyConnection,
    backend: Backend,
    job_id: i64,
) -> Result<(), StoreError> {
    notify(tx, backend, CANCEL, &job_id.to_string()).await
}

async fn notify(
    tx: &mut AnyConnection,
    backend: Backend,
    channel: &str,
    payload: &str,
) -> Result<(), StoreError> {
    if backend == Backend::Postgres {
        sqlx::query("SELECT pg_notify($1, $2)")
            .bind(channel)
            .bind(payload)
            .execute(&mut *tx)
            .await?;
    }
    Ok(())
}
