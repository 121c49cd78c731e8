"""The SQLite schema of a catalog's metadata (``catalog.sqlite``)."""

SCHEMA_VERSION = 1

SCHEMA = """
CREATE TABLE IF NOT EXISTS config (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS datasets (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    description TEXT NOT NULL DEFAULT '',
    created TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS artifacts (
    id INTEGER PRIMARY KEY,
    dataset_id INTEGER NOT NULL REFERENCES datasets(id),
    name TEXT NOT NULL,
    version INTEGER NOT NULL,
    kind TEXT NOT NULL,
    media_type TEXT NOT NULL,
    size INTEGER NOT NULL,
    digest TEXT NOT NULL,
    member TEXT,
    parameters TEXT NOT NULL DEFAULT '{}',
    producer TEXT,
    code_version TEXT,
    run_id INTEGER,
    created TEXT NOT NULL,
    metadata TEXT NOT NULL DEFAULT '{}',
    identity TEXT NOT NULL,
    -- 1 on the highest version of each (dataset, name): derived, kept in the insert's transaction
    latest INTEGER NOT NULL DEFAULT 1,
    UNIQUE (dataset_id, name, version),
    UNIQUE (dataset_id, name, identity)
);
CREATE INDEX IF NOT EXISTS artifacts_kind ON artifacts (dataset_id, kind);
CREATE INDEX IF NOT EXISTS artifacts_digest ON artifacts (digest);
CREATE INDEX IF NOT EXISTS artifacts_latest ON artifacts (dataset_id, latest, name);
CREATE TABLE IF NOT EXISTS lineage (
    child_id INTEGER NOT NULL REFERENCES artifacts(id),
    parent_id INTEGER NOT NULL REFERENCES artifacts(id),
    role TEXT NOT NULL,
    PRIMARY KEY (child_id, parent_id, role)
);
CREATE INDEX IF NOT EXISTS lineage_parent ON lineage (parent_id);
CREATE TABLE IF NOT EXISTS tags (
    dataset_id INTEGER NOT NULL REFERENCES datasets(id),
    name TEXT NOT NULL,
    tag TEXT NOT NULL,
    version INTEGER NOT NULL,
    updated TEXT NOT NULL,
    PRIMARY KEY (dataset_id, name, tag)
);
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY,
    workflow TEXT NOT NULL,
    dataset TEXT NOT NULL,
    parameters TEXT NOT NULL DEFAULT '{}',
    scheduler TEXT NOT NULL DEFAULT '',
    status TEXT NOT NULL,
    started TEXT NOT NULL,
    ended TEXT,
    error TEXT,
    -- the driving process: a 'running' run whose process is gone, or whose heartbeat is
    -- stale, is shown as 'abandoned'
    host TEXT,
    pid INTEGER,
    heartbeat TEXT
);
CREATE TABLE IF NOT EXISTS tasks (
    id INTEGER PRIMARY KEY,
    run_id INTEGER NOT NULL REFERENCES runs(id),
    stage TEXT NOT NULL,
    member TEXT,
    task_key TEXT NOT NULL,
    status TEXT NOT NULL,
    cache_hit INTEGER NOT NULL DEFAULT 0,
    started TEXT,
    ended TEXT,
    seconds REAL,
    error TEXT,
    parameters TEXT,  -- the stage parameters the task ran (or found cached) with, JSON
    -- the dask worker that ran it (its address), NULL for a cache hit or a failure
    worker TEXT
);
CREATE INDEX IF NOT EXISTS tasks_run ON tasks (run_id);
CREATE TABLE IF NOT EXISTS task_outputs (
    task_key TEXT NOT NULL,
    output TEXT NOT NULL,
    artifact_id INTEGER NOT NULL REFERENCES artifacts(id),
    PRIMARY KEY (task_key, output)
);
CREATE TABLE IF NOT EXISTS gc_log (
    id INTEGER PRIMARY KEY,
    at TEXT NOT NULL,
    digest TEXT NOT NULL,
    size INTEGER,
    action TEXT NOT NULL
);
"""
