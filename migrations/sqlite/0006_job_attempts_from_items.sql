-- A job's attempts are the sum of its work items' attempts (src/store/jobs.rs COLUMNS): a claim
-- writes the item only, so claimers of one job never wait on its row (issue 17). The column the
-- claim used to increment goes.
ALTER TABLE jobs DROP COLUMN attempts;
