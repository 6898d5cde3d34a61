-- The API key (by name) that submitted each job: the per-key limit on active jobs counts these.
ALTER TABLE jobs ADD COLUMN submitted_by TEXT;
CREATE INDEX jobs_by_submitter ON jobs (submitted_by, state);
