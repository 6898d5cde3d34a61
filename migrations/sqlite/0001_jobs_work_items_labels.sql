-- Jobs, their work items and the labels they produce (DESIGN §5 Storage).
-- Portable SQL: PostgreSQL will use BIGINT identity columns and BYTEA in its own migration.
-- Times are Unix milliseconds. Matrices are little-endian f64, row-major.

CREATE TABLE jobs (
    id              INTEGER PRIMARY KEY,
    kind            TEXT    NOT NULL,
    spec            TEXT    NOT NULL,                -- JSON, every default resolved
    state           TEXT    NOT NULL DEFAULT 'queued'
        CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    idempotency_key TEXT    UNIQUE,
    total_items     INTEGER NOT NULL,
    done_items      INTEGER NOT NULL DEFAULT 0,
    failed_items    INTEGER NOT NULL DEFAULT 0,
    attempts        INTEGER NOT NULL DEFAULT 0,      -- work-item attempts, retries included
    error           TEXT,
    created_at      INTEGER NOT NULL,
    started_at      INTEGER,
    finished_at     INTEGER,
    updated_at      INTEGER NOT NULL
);

CREATE TABLE work_items (
    id               INTEGER PRIMARY KEY,
    job_id           INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    item             INTEGER NOT NULL,               -- the frame, for labelling
    state            TEXT    NOT NULL DEFAULT 'pending'
        CHECK (state IN ('pending', 'leased', 'done', 'failed', 'cancelled')),
    lease_owner      TEXT,
    lease_expires_at INTEGER,
    attempts         INTEGER NOT NULL DEFAULT 0,
    error            TEXT,                           -- last error, kept across retries
    finished_at      INTEGER,
    UNIQUE (job_id, item)
);

CREATE INDEX work_items_by_state ON work_items (state, job_id, item);

CREATE TABLE labels (
    id                 INTEGER PRIMARY KEY,
    job_id             INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    sequence           TEXT    NOT NULL,
    frame              INTEGER NOT NULL,
    scenario           TEXT    NOT NULL,
    covariance         BLOB    NOT NULL,             -- Y_k: 36 f64
    hessian_covariance BLOB    NOT NULL,             -- σ̂²H⁻¹ at the reference: 36 f64
    sample_count       INTEGER NOT NULL,
    samples            BLOB    NOT NULL,             -- n × 6 f64, ξ_i in sample order
    mean               BLOB    NOT NULL,             -- 6 f64
    converged_fraction REAL    NOT NULL,
    stats              TEXT    NOT NULL,             -- JSON: runs, reference, window, points, timings
    label_spec         TEXT    NOT NULL,             -- JSON LabelSpec
    created_at         INTEGER NOT NULL,
    UNIQUE (job_id, sequence, frame)
);
