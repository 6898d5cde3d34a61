-- Evaluation results (issue 7): one row per `evaluation` job, written in the same transaction
-- that marks its work item done. `result` is the JSON summary clients fetch (per-window
-- tables, summary, improvement %); `series` the per-frame data the plots are drawn from.
-- Times are Unix milliseconds.

CREATE TABLE evaluations (
    job_id     INTEGER PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    sequence   TEXT    NOT NULL,
    result     TEXT    NOT NULL,
    series     TEXT    NOT NULL,
    created_at INTEGER NOT NULL
);

-- What a running job is doing now ("odometry 120/281"), for work items that take minutes.
ALTER TABLE jobs ADD COLUMN detail TEXT;
