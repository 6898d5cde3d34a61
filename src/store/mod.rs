//! Storage through sqlx (DESIGN §5) on SQLite (a file: the embedded default; WAL mode, foreign
//! keys on) or PostgreSQL (a `postgres://` URL: many hosts on one queue, issue 17), one file per
//! table. Both run through sqlx's `Any` driver with the same query strings (`$N` parameters, which
//! SQLite binds by number too); what differs per backend is named where it happens: the migrations
//! (`migrations/sqlite/`, `migrations/postgres/`, applied on open), the claim
//! (`work_items.rs`), how a write transaction starts and the per-submitter count's lock
//! (`jobs.rs`). Queries are checked at run time, so a clean clone builds without a database.

pub mod evaluations;
pub mod events;
pub mod jobs;
pub mod labels;
pub mod stats;
pub mod work_items;

use std::path::{Path, PathBuf};
use std::str::FromStr;

use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::{AnyPool, Connection, Executor};

pub use evaluations::EvaluationRow;
pub use jobs::JobRow;
pub use labels::LabelRow;
pub use work_items::{Claim, ItemResult, WorkItemRow};

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database {path}: {source}")]
    Open {
        path: String,
        #[source]
        source: sqlx::Error,
    },
    #[error("database {path}: migrations failed: {source}")]
    Migrate {
        path: String,
        #[source]
        source: sqlx::migrate::MigrateError,
    },
    #[error("database: {0}")]
    Sql(#[from] sqlx::Error),
    #[error("database holds a malformed row: {0}")]
    Corrupt(String),
}

/// A handle to the database; cheap to clone.
#[derive(Debug, Clone)]
pub struct Store {
    pool: AnyPool,
    backend: Backend,
    /// PostgreSQL's URL, for the listener connection ([`Store::listen`]).
    url: Option<std::sync::Arc<str>>,
}

/// Which database a [`Store`] talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

static SQLITE_MIGRATIONS: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/sqlite");
static POSTGRES_MIGRATIONS: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/postgres");

/// Run on every new SQLite connection (the `Any` driver takes SQLite's options from the URL only):
/// WAL so readers never block the writer, NORMAL sync (durable at each WAL checkpoint; a crash
/// loses no committed transaction in WAL mode), foreign keys for the cascades, and a 30 s wait
/// for the write lock instead of failing at once.
const SQLITE_PRAGMAS: &str = "PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL; \
                              PRAGMA foreign_keys = ON; PRAGMA busy_timeout = 30000;";

/// Whether `db` (a `--db` value) names a PostgreSQL database rather than a SQLite file.
pub fn is_postgres_url(db: &str) -> bool {
    db.starts_with("postgres://") || db.starts_with("postgresql://")
}

impl Store {
    /// Opens the database `db` names and applies pending migrations: a `postgres://` or
    /// `postgresql://` URL, or else the path of a SQLite file (created, with its directory, if
    /// needed).
    pub async fn open(db: &Path) -> Result<Store, StoreError> {
        sqlx::any::install_default_drivers();
        let text = db.to_string_lossy();
        if is_postgres_url(&text) {
            Self::open_postgres(&text).await
        } else {
            Self::open_sqlite(db).await
        }
    }

    async fn open_sqlite(path: &Path) -> Result<Store, StoreError> {
        let shown = path.display().to_string();
        let open_error = |source| StoreError::Open {
            path: shown.clone(),
            source,
        };
        let absolute = absolute_sqlite_path(path).map_err(|e| open_error(sqlx::Error::Io(e)))?;
        let url = format!("sqlite://{}?mode=rwc", percent_encode_path(&absolute));
        let options = AnyConnectOptions::from_str(&url).map_err(open_error)?;
        let pool = AnyPoolOptions::new()
            .max_connections(4)
            .after_connect(|conn, _| {
                Box::pin(async move {
                    conn.execute(SQLITE_PRAGMAS).await?;
                    Ok(())
                })
            })
            .connect_with(options)
            .await
            .map_err(open_error)?;
        Self::migrate(pool, Backend::Sqlite, shown, None).await
    }

    async fn open_postgres(url: &str) -> Result<Store, StoreError> {
        let shown = redact_url(url);
        let open_error = |source| StoreError::Open {
            path: shown.clone(),
            source,
        };
        let options = AnyConnectOptions::from_str(url).map_err(open_error)?;
        // One direct connection first: a refused or misnamed server fails at once with its own
        // error, not after the pool's 30 s wait for a connection.
        sqlx::AnyConnection::connect_with(&options)
            .await
            .map_err(open_error)?
            .close()
            .await
            .map_err(open_error)?;
        let pool = AnyPoolOptions::new()
            .max_connections(8)
            .connect_with(options)
            .await
            .map_err(open_error)?;
        Self::migrate(pool, Backend::Postgres, shown, Some(url.into())).await
    }

    async fn migrate(
        pool: AnyPool,
        backend: Backend,
        shown: String,
        url: Option<std::sync::Arc<str>>,
    ) -> Result<Store, StoreError> {
        let migrator = match backend {
            Backend::Sqlite => &SQLITE_MIGRATIONS,
            Backend::Postgres => &POSTGRES_MIGRATIONS,
        };
        migrator
            .run(&pool)
            .await
            .map_err(|source| StoreError::Migrate {
                path: shown,
                source,
            })?;
        Ok(Store { pool, backend, url })
    }

    /// The raw pool, for tests that inspect or rearrange rows.
    pub fn pool(&self) -> &AnyPool {
        &self.pool
    }

    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// A round trip to the database (readiness).
    pub async fn ping(&self) -> Result<(), StoreError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    /// A write transaction. On SQLite it takes the write lock up front (`BEGIN IMMEDIATE`), so
    /// two writers never deadlock upgrading a read lock; on PostgreSQL it is a plain
    /// READ COMMITTED transaction, every statement guarding on the rows' state itself.
    pub(crate) async fn begin_write(
        &self,
    ) -> Result<sqlx::Transaction<'static, sqlx::Any>, StoreError> {
        Ok(match self.backend {
            Backend::Sqlite => self.pool.begin_with("BEGIN IMMEDIATE").await?,
            Backend::Postgres => self.pool.begin().await?,
        })
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }
}

pub use crate::time::now_ms;

/// The SQLite file's absolute path, its directory created: the URL the `Any` driver parses must
/// not read a relative first component as a host name.
fn absolute_sqlite_path(path: &Path) -> std::io::Result<PathBuf> {
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(parent) = parent {
        std::fs::create_dir_all(parent)?;
    }
    let dir = std::fs::canonicalize(parent.unwrap_or(Path::new(".")))?;
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file name"))?;
    Ok(dir.join(name))
}

/// `path` for a `sqlite://` URL: every byte but unreserved ones and `/` percent-encoded (the
/// driver decodes it), so `?`, `#`, `%` and spaces in a file name survive.
fn percent_encode_path(path: &Path) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    for &b in path.as_os_str().as_encoded_bytes() {
        if b.is_ascii_alphanumeric() || b"/-._~".contains(&b) {
            out.push(b as char);
        } else {
            let _ = write!(out, "%{b:02X}");
        }
    }
    out
}

/// A PostgreSQL URL with its password replaced, fit for errors and logs.
pub fn redact_url(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    let authority_end = rest.find(['/', '?']).unwrap_or(rest.len());
    match rest[..authority_end].rsplit_once('@') {
        Some((userinfo, host)) if userinfo.contains(':') => {
            let user = userinfo.split(':').next().unwrap_or_default();
            format!("{scheme}://{user}:***@{host}{}", &rest[authority_end..])
        }
        _ => url.to_string(),
    }
}

/// Little-endian f64s, the encoding of every matrix column.
pub(crate) fn encode_f64s(values: impl IntoIterator<Item = f64>) -> Vec<u8> {
    values.into_iter().flat_map(f64::to_le_bytes).collect()
}

pub(crate) fn decode_f64s(bytes: &[u8], what: &str) -> Result<Vec<f64>, StoreError> {
    if !bytes.len().is_multiple_of(8) {
        return Err(StoreError::Corrupt(format!(
            "{what}: {} bytes is not a whole number of f64",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_lose_their_password_and_paths_are_encoded() {
        assert_eq!(
            redact_url("postgres://scancov:s3cret@db:5432/queue?sslmode=require"),
            "postgres://scancov:***@db:5432/queue?sslmode=require"
        );
        assert_eq!(
            redact_url("postgres://root@127.0.0.1/test"),
            "postgres://root@127.0.0.1/test"
        );
        assert_eq!(
            percent_encode_path(Path::new("/a b/c?#%.db")),
            "/a%20b/c%3F%23%25.db"
        );
        assert!(is_postgres_url("postgresql://h/d") && !is_postgres_url("data/scancov.db"));
    }
}
