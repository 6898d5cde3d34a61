-- Lease heartbeats (issue 14): how many a work item's current attempt has sent and when the last
-- one landed, so an operator (and the queue tests) can see a long item's lease being kept alive.
-- Times are Unix milliseconds.

ALTER TABLE work_items ADD COLUMN heartbeats INTEGER NOT NULL DEFAULT 0;
ALTER TABLE work_items ADD COLUMN heartbeat_at INTEGER;
