//! Persistence in the data directory: SQLite in WAL mode for results, metrics and models;
//! recordings as files written atomically beside it ([`files`]).
//!
//! Layout: `DIR/piezo-lab.sqlite` and `DIR/recordings/ID.bin`. At open, every experiment
//! left `queued` or `running` by a process that died is marked `failed` (RELIABILITY.md 8, 20).
//!
//! When the data directory cannot be written (disk full, a file size limit, an I/O error),
//! a result that cannot be stored is kept in memory, marked failed with the reason, and
//! served from there ([`Store::keep_unstored`]): the API never goes on reporting `running`
//! (or anything else) for what did not happen (RELIABILITY.md 21). A restart marks it
//! failed in the database, like any experiment left unfinished.

pub mod files;

use rusqlite::{params, Connection, OptionalExtension};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Why a store operation failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database refused.
    #[error("database: {0}")]
    Db(#[from] rusqlite::Error),
    /// A file could not be read or written.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// A stored document does not parse.
    #[error("stored document: {0}")]
    Json(#[from] serde_json::Error),
}

impl StoreError {
    /// The data directory cannot take more data (disk or database full, a file size limit)
    /// or cannot be written at all (an I/O error): a condition of the machine, not a bug.
    pub fn is_unwritable(&self) -> bool {
        use rusqlite::ErrorCode as C;
        match self {
            Self::Db(rusqlite::Error::SqliteFailure(e, _)) => matches!(
                e.code,
                C::DiskFull | C::SystemIoFailure | C::ReadOnly | C::CannotOpen
            ),
            Self::Io(e) => io_unwritable(e),
            _ => false,
        }
    }
}

/// Disk full, file too large (RLIMIT_FSIZE), read-only file system, quota, or an I/O error.
pub fn io_unwritable(e: &std::io::Error) -> bool {
    use std::io::ErrorKind as K;
    matches!(
        e.kind(),
        K::StorageFull | K::FileTooLarge | K::ReadOnlyFilesystem | K::QuotaExceeded
    ) || e.raw_os_error() == Some(libc::EIO)
}

/// The reason written into experiments found unfinished at start.
pub const INTERRUPTED: &str = "interrupted: the server stopped";

/// The data directory.
pub struct Store {
    db: Mutex<Connection>,
    dir: PathBuf,
    /// Results that could not be written (by id), served instead of the stored ones.
    unstored: Mutex<std::collections::HashMap<String, Value>>,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS experiments (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    created_at TEXT NOT NULL,
    state TEXT NOT NULL,
    result TEXT NOT NULL,
    recording TEXT
);
CREATE TABLE IF NOT EXISTS metrics (
    experiment_id TEXT NOT NULL REFERENCES experiments(id),
    name TEXT NOT NULL,
    value REAL,
    PRIMARY KEY (experiment_id, name)
);
CREATE TABLE IF NOT EXISTS models (
    experiment_id TEXT PRIMARY KEY REFERENCES experiments(id),
    models TEXT NOT NULL
);
";

impl Store {
    /// Open (or create) the store in `dir` and fail what was left unfinished. Returns the
    /// store and how many experiments were marked interrupted.
    pub fn open(dir: &Path) -> Result<(Self, usize), StoreError> {
        std::fs::create_dir_all(dir.join("recordings"))?;
        let db = Connection::open(dir.join("piezo-lab.sqlite"))?;
        db.pragma_update(None, "journal_mode", "WAL")?;
        db.pragma_update(None, "synchronous", "FULL")?;
        db.busy_timeout(std::time::Duration::from_secs(5))?;
        db.execute_batch(SCHEMA)?;
        let store = Self {
            db: Mutex::new(db),
            dir: dir.to_path_buf(),
            unstored: Mutex::new(std::collections::HashMap::new()),
        };
        let n = store.fail_unfinished(INTERRUPTED)?;
        Ok((store, n))
    }

    fn db(&self) -> std::sync::MutexGuard<'_, Connection> {
        // A panic while holding the lock leaves SQLite consistent (transactions roll back).
        self.db.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn unstored(&self) -> std::sync::MutexGuard<'_, std::collections::HashMap<String, Value>> {
        self.unstored.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Serve `result` for `id` from memory: it could not be written (the caller has marked
    /// it failed with the reason). A later successful [`Store::update`] of `id` replaces it.
    pub fn keep_unstored(&self, id: &str, result: Value) {
        self.unstored().insert(id.to_string(), result);
    }

    /// Where the paper reports live (one folder per report id).
    pub fn reports_dir(&self) -> PathBuf {
        self.dir.join("reports")
    }

    /// Where the recording of experiment `id` lives.
    pub fn recording_path(&self, id: &str) -> PathBuf {
        self.dir.join("recordings").join(format!("{id}.bin"))
    }

    /// Record a new queued experiment.
    pub fn insert(&self, id: &str, result: &Value) -> Result<(), StoreError> {
        let created = result["started_at"]
            .as_str()
            .unwrap_or_default()
            .to_string();
        self.db().execute(
            "INSERT INTO experiments (id, created_at, state, result) VALUES (?1, ?2, ?3, ?4)",
            params![id, created, state_of(result), result.to_string()],
        )?;
        Ok(())
    }

    /// Forget an experiment that was never accepted (e.g. refused by a full queue).
    pub fn remove(&self, id: &str) -> Result<(), StoreError> {
        self.db()
            .execute("DELETE FROM experiments WHERE id = ?1", params![id])?;
        Ok(())
    }

    /// Replace the result of `id` (and its metrics, models and recording file name).
    pub fn update(
        &self,
        id: &str,
        result: &Value,
        recording: Option<&str>,
    ) -> Result<(), StoreError> {
        let mut db = self.db();
        let tx = db.transaction()?;
        tx.execute(
            "UPDATE experiments SET state = ?2, result = ?3, recording = COALESCE(?4, recording)
             WHERE id = ?1",
            params![id, state_of(result), result.to_string(), recording],
        )?;
        tx.execute("DELETE FROM metrics WHERE experiment_id = ?1", params![id])?;
        if let Some(m) = result["metrics"].as_object() {
            for (name, v) in m {
                tx.execute(
                    "INSERT INTO metrics (experiment_id, name, value) VALUES (?1, ?2, ?3)",
                    params![id, name, v.as_f64()],
                )?;
            }
        }
        if !result["models"].is_null() {
            tx.execute(
                "INSERT OR REPLACE INTO models (experiment_id, models) VALUES (?1, ?2)",
                params![id, result["models"].to_string()],
            )?;
        }
        tx.commit()?;
        drop(db);
        self.unstored().remove(id);
        Ok(())
    }

    /// Set the state (and error) of `id` in its stored result, if it is still in one of
    /// `from`. Returns whether it changed.
    pub fn transition(
        &self,
        id: &str,
        from: &[&str],
        state: &str,
        error: Option<&str>,
    ) -> Result<bool, StoreError> {
        if self.unstored().contains_key(id) {
            return Ok(false); // ended, and kept in memory
        }
        let Some(mut r) = self.get(id)? else {
            return Ok(false);
        };
        if !from.contains(&state_of(&r)) {
            return Ok(false);
        }
        r["state"] = Value::from(state);
        if let Some(e) = error {
            r["error"] = Value::from(e);
        }
        self.update(id, &r, None)?;
        Ok(true)
    }

    /// Mark every queued or running experiment failed with `reason`.
    pub fn fail_unfinished(&self, reason: &str) -> Result<usize, StoreError> {
        let ids: Vec<String> = {
            let db = self.db();
            let mut st =
                db.prepare("SELECT id FROM experiments WHERE state IN ('queued', 'running')")?;
            let rows = st.query_map([], |r| r.get(0))?;
            rows.collect::<Result<_, _>>()?
        };
        for id in &ids {
            self.transition(id, &["queued", "running"], "failed", Some(reason))?;
        }
        Ok(ids.len())
    }

    /// The stored result of `id`.
    pub fn get(&self, id: &str) -> Result<Option<Value>, StoreError> {
        if let Some(r) = self.unstored().get(id) {
            return Ok(Some(r.clone()));
        }
        let text: Option<String> = self
            .db()
            .query_row(
                "SELECT result FROM experiments WHERE id = ?1",
                params![id],
                |r| r.get(0),
            )
            .optional()?;
        Ok(text.map(|t| serde_json::from_str(&t)).transpose()?)
    }

    /// The recording file of `id`, if one was written.
    pub fn recording_of(&self, id: &str) -> Result<Option<PathBuf>, StoreError> {
        let name: Option<Option<String>> = self
            .db()
            .query_row(
                "SELECT recording FROM experiments WHERE id = ?1",
                params![id],
                |r| r.get(0),
            )
            .optional()?;
        Ok(name.flatten().map(|n| self.dir.join("recordings").join(n)))
    }

    /// Every result, newest first.
    pub fn list(&self) -> Result<Vec<Value>, StoreError> {
        let db = self.db();
        let mut st = db.prepare("SELECT result FROM experiments ORDER BY seq DESC")?;
        let rows = st.query_map([], |r| r.get::<_, String>(0))?;
        let mut out = Vec::new();
        let unstored = self.unstored();
        for t in rows {
            let doc: Value = serde_json::from_str(&t?)?;
            match doc["id"].as_str().and_then(|id| unstored.get(id)) {
                Some(kept) => out.push(kept.clone()),
                None => out.push(doc),
            }
        }
        Ok(out)
    }

    /// `PRAGMA integrity_check` says ok.
    pub fn integrity_ok(&self) -> Result<bool, StoreError> {
        let s: String = self
            .db()
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))?;
        Ok(s == "ok")
    }
}

fn state_of(result: &Value) -> &str {
    result["state"].as_str().unwrap_or("failed")
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn temp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pz-store-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    /// SQLite's `max_page_count` makes the database full (SQLITE_FULL, what a full disk
    /// gives), here and now, whoever runs the test.
    #[test]
    fn a_result_that_cannot_be_stored_is_served_failed_from_memory() {
        let dir = temp_dir("full");
        let (s, _) = Store::open(&dir).unwrap();
        s.insert("a", &json!({"id": "a", "state": "queued"}))
            .unwrap();
        s.transition("a", &["queued"], "running", None).unwrap();
        let pages: i64 = s
            .db()
            .query_row("PRAGMA page_count", [], |r| r.get(0))
            .unwrap();
        s.db().pragma_update(None, "max_page_count", pages).unwrap();
        let big = "x".repeat(64 * 1024);
        let done = json!({"id": "a", "state": "done", "models": {"big": big}});
        let e = s.update("a", &done, None).unwrap_err();
        assert!(e.is_unwritable(), "{e}");
        let failed = json!({"id": "a", "state": "failed", "error": format!("storing the result failed: {e}")});
        s.keep_unstored("a", failed);
        assert_eq!(s.get("a").unwrap().unwrap()["state"], "failed");
        assert_eq!(s.list().unwrap()[0]["state"], "failed");
        assert!(!s.transition("a", &["running"], "cancelled", None).unwrap());
        drop(s);
        // After a restart the database says failed too (it was left running).
        let (s, n) = Store::open(&dir).unwrap();
        assert_eq!(n, 1);
        assert_eq!(s.get("a").unwrap().unwrap()["state"], "failed");
        assert!(s.integrity_ok().unwrap());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn unfinished_experiments_fail_at_reopen_and_finished_ones_stay() {
        let dir = temp_dir("reopen");
        {
            let (s, n) = Store::open(&dir).unwrap();
            assert_eq!(n, 0);
            s.insert("a", &json!({"id": "a", "state": "queued"}))
                .unwrap();
            s.insert("b", &json!({"id": "b", "state": "queued"}))
                .unwrap();
            let done = json!({"id": "b", "state": "done", "metrics": {"y_final": 1.5}, "models": {"k": 1}});
            s.update("b", &done, Some("b.bin")).unwrap();
            s.transition("a", &["queued"], "running", None).unwrap();
        }
        let (s, n) = Store::open(&dir).unwrap();
        assert_eq!(n, 1);
        let a = s.get("a").unwrap().unwrap();
        assert_eq!(a["state"], "failed");
        assert_eq!(a["error"], INTERRUPTED);
        assert_eq!(s.get("b").unwrap().unwrap()["metrics"]["y_final"], 1.5);
        assert_eq!(s.list().unwrap()[0]["id"], "b");
        assert!(s.integrity_ok().unwrap());
        assert!(s.recording_of("b").unwrap().unwrap().ends_with("b.bin"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
