-- Issue 5 (hardening): the per-key queue cap counts a key's queued jobs on every
-- submission; this index answers it without a scan.
CREATE INDEX IF NOT EXISTS jobs_owner_status ON jobs(owner, status);
