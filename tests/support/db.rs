//! A fresh database per test on each backend: a SQLite file in a temporary directory, or a new
//! database on the PostgreSQL server `SCANCOV_TEST_PG` names (`make test` sets it to the local
//! server, `postgres://root@127.0.0.1:5432`), dropped when the test ends. [`both_backends!`]
//! writes a test body once and runs it on both. Each test binary uses part of it.
#![allow(dead_code)]

use std::sync::atomic::{AtomicUsize, Ordering};

use scancov::store::Store;
use sqlx::{Connection, Executor};

/// Keeps a test's database alive; dropping it removes it.
pub enum TestDb {
    Sqlite(tempfile::TempDir),
    Postgres { server: String, name: String },
}

impl TestDb {
    /// The PostgreSQL database's URL (`None` for SQLite).
    pub fn postgres_url(&self) -> Option<String> {
        match self {
            TestDb::Postgres { server, name } => Some(format!("{server}/{name}")),
            TestDb::Sqlite(_) => None,
        }
    }
}

impl Drop for TestDb {
    fn drop(&mut self) {
        let TestDb::Postgres { server, name } = self else {
            return;
        };
        let (admin, drop) = (
            format!("{server}/postgres"),
            format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)"),
        );
        // Drop runs inside the test's runtime, which cannot be blocked on: a thread of its own.
        let _ = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async {
                if let Ok(mut conn) = sqlx::PgConnection::connect(&admin).await {
                    let _ = conn.execute(drop.as_str()).await;
                }
            });
        })
        .join();
    }
}

pub async fn sqlite() -> (TestDb, Store) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&dir.path().join("sub/queue.db")).await.unwrap();
    (TestDb::Sqlite(dir), store)
}

/// A new, empty, migrated PostgreSQL database; `None` (the test passes without checking, with
/// a note) when `SCANCOV_TEST_PG` is not set, as `cargo test` alone leaves it.
pub async fn postgres() -> Option<(TestDb, Store)> {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let Ok(server) = std::env::var("SCANCOV_TEST_PG") else {
        eprintln!("note: SCANCOV_TEST_PG is not set: the PostgreSQL run of this test is skipped");
        return None;
    };
    let server = server.trim_end_matches('/').to_string();
    let name = format!(
        "scancov_test_{}_{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    );
    let mut admin = sqlx::PgConnection::connect(&format!("{server}/postgres"))
        .await
        .unwrap_or_else(|e| panic!("SCANCOV_TEST_PG={server}: {e}"));
    admin
        .execute(format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)").as_str())
        .await
        .unwrap();
    admin
        .execute(format!("CREATE DATABASE {name}").as_str())
        .await
        .unwrap();
    admin.close().await.unwrap();
    let db = TestDb::Postgres {
        server: server.clone(),
        name: name.clone(),
    };
    let store = Store::open(std::path::Path::new(&format!("{server}/{name}")))
        .await
        .unwrap();
    Some((db, store))
}

/// `both_backends! { #[tokio::test] async fn name(store) { body } }`: the body once, as two tests,
/// `name::sqlite` and `name::postgres`, `store` bound to a fresh store of each.
#[macro_export]
macro_rules! both_backends {
    ($(#[$attr:meta])* async fn $name:ident($store:ident) $body:block) => {
        mod $name {
            #[allow(unused_imports)]
            use super::*;

            $(#[$attr])*
            async fn sqlite() {
                let (_db, $store) = db::sqlite().await;
                $body
            }

            $(#[$attr])*
            async fn postgres() {
                let Some((_db, $store)) = db::postgres().await else {
                    return;
                };
                $body
            }
        }
    };
}
