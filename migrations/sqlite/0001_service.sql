-- The service's store (issue 4). One database file per server process.
--
-- `owner` on every resource is the API key that created it (issue 5); '' while the
-- service runs without keys. Times shown to clients are RFC 3339 UTC text; lease times
-- are Unix seconds (REAL) written by the workers.

-- Every request body that created or extended a resource, byte for byte.
CREATE TABLE uploads (
    id           TEXT PRIMARY KEY,
    owner        TEXT NOT NULL DEFAULT '',
    content_type TEXT NOT NULL,
    sha256       TEXT NOT NULL,
    size_bytes   INTEGER NOT NULL,
    bytes        BLOB NOT NULL,
    created_at   TEXT NOT NULL
);

CREATE TABLE meshes (
    seq            INTEGER PRIMARY KEY AUTOINCREMENT,
    id             TEXT NOT NULL UNIQUE,
    owner          TEXT NOT NULL DEFAULT '',
    name           TEXT,
    upload_id      TEXT NOT NULL REFERENCES uploads(id),
    vertex_count   INTEGER NOT NULL,
    triangle_count INTEGER NOT NULL,
    -- {"min": [x, y, z], "max": [x, y, z]}
    bbox           TEXT NOT NULL,
    created_at     TEXT NOT NULL
);
CREATE INDEX meshes_owner ON meshes(owner, seq);

CREATE TABLE sequences (
    seq         INTEGER PRIMARY KEY AUTOINCREMENT,
    id          TEXT NOT NULL UNIQUE,
    owner       TEXT NOT NULL DEFAULT '',
    name        TEXT,
    frame_count INTEGER NOT NULL DEFAULT 0,
    -- The JSON document that created it (NULL for multipart: each part is its frame's).
    upload_id   TEXT REFERENCES uploads(id),
    created_at  TEXT NOT NULL
);
CREATE INDEX sequences_owner ON sequences(owner, seq);

-- Parsed frames: `points` is little-endian f32 x, y, z per point, in upload order.
CREATE TABLE frames (
    sequence_id TEXT NOT NULL REFERENCES sequences(id) ON DELETE CASCADE,
    idx         INTEGER NOT NULL,
    time        REAL NOT NULL,
    point_count INTEGER NOT NULL,
    points      BLOB NOT NULL,
    upload_id   TEXT NOT NULL REFERENCES uploads(id),
    PRIMARY KEY (sequence_id, idx)
);

-- Both the API resource and the queue.
CREATE TABLE jobs (
    seq              INTEGER PRIMARY KEY AUTOINCREMENT,
    id               TEXT NOT NULL UNIQUE,
    owner            TEXT NOT NULL DEFAULT '',
    mesh_id          TEXT NOT NULL,
    sequence_id      TEXT NOT NULL,
    -- Frames of the sequence at submission: the job uses frames [0, frame_count).
    frame_count      INTEGER NOT NULL,
    -- The solver parameters, defaults filled in (JSON).
    params           TEXT NOT NULL,
    status           TEXT NOT NULL CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    attempts         INTEGER NOT NULL DEFAULT 0,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    lease_owner      TEXT,
    lease_expires_at REAL,
    frames_done      INTEGER NOT NULL DEFAULT 0,
    frames_total     INTEGER NOT NULL DEFAULT 0,
    iteration        INTEGER NOT NULL DEFAULT 0,
    -- A problem object (JSON) when failed or cancelled.
    error            TEXT,
    idempotency_key  TEXT,
    request_hash     TEXT,
    created_at       TEXT NOT NULL,
    started_at       TEXT,
    finished_at      TEXT,
    UNIQUE (owner, idempotency_key)
);
CREATE INDEX jobs_queue ON jobs(status, seq);
CREATE INDEX jobs_owner ON jobs(owner, seq);
CREATE INDEX jobs_mesh ON jobs(mesh_id, status);
CREATE INDEX jobs_sequence ON jobs(sequence_id, status);

-- One row per solver run started (a claim), whatever its outcome.
CREATE TABLE solver_runs (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id      TEXT NOT NULL,
    attempt     INTEGER NOT NULL,
    worker      TEXT NOT NULL,
    started_at  TEXT NOT NULL,
    finished_at TEXT,
    outcome     TEXT
);
CREATE INDEX solver_runs_job ON solver_runs(job_id);

-- Written in one transaction when a job succeeds.
CREATE TABLE results (
    job_id  TEXT PRIMARY KEY,
    -- The result document (JSON).
    summary TEXT NOT NULL,
    -- The skinned, animated GLB.
    glb     BLOB NOT NULL
);

-- Per processed frame: `vertices` little-endian f32 x, y, z per reference vertex;
-- `outlier_probability` f32 per observation; `vertex_of_observation` u32 per observation,
-- 0xFFFFFFFF for none.
CREATE TABLE result_frames (
    job_id                TEXT NOT NULL,
    idx                   INTEGER NOT NULL,
    time                  REAL NOT NULL,
    vertices              BLOB NOT NULL,
    outlier_probability   BLOB NOT NULL,
    vertex_of_observation BLOB NOT NULL,
    PRIMARY KEY (job_id, idx)
);
