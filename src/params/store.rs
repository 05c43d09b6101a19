//! The parameter file: the values changed at run time, kept across restarts.
//!
//! # What is stored
//!
//! The file holds *overrides*: the parameters changed through the protocol (PARAM_SET) or
//! with `fxtrack params set`, each with the value as it was set. At start they are written
//! over the settings of the configuration file, so editing the configuration still takes
//! effect for every parameter that was never changed at run time. The running fxtrack drops
//! an override when a value is set back to the configuration's ([`ParamStore::record`]);
//! `fxtrack params reset` drops them explicitly. Storing the value as set (not as read back
//! from the settings) makes a restart reproduce the settings bit for bit, degrees included.
//!
//! # Format
//!
//! TOML, one `ID = value` line per override in table order, written by fxtrack:
//!
//! ```toml
//! # fxtrack parameters changed at run time ...
//! FXT_OBS_K1 = 12.0
//! FXT_ADP_BASIS = "gaussian"
//! FXT_ARM = true
//! FXT_RETRY_N = 10
//! ```
//!
//! Values use the configuration-file types: floats (integers accepted), integers, booleans,
//! enum names as strings.
//!
//! # Durability
//!
//! Every save writes a temporary file in the same directory, fsyncs it, renames it over the
//! target and fsyncs the directory, so a crash leaves either the old or the new file, never a
//! mix. A file that does not parse, names an unknown id, holds a value of the wrong type or
//! out of range, does not combine with the configuration, or was cut short (empty, or no
//! final newline; fxtrack always ends the file with one) is *corrupt*: [`ParamStore::load`]
//! renames it aside to `<name>.corrupt-<unix-seconds>` (a free `-1`, `-2`... suffix is added
//! rather than overwrite an earlier one; nothing is ever deleted), starts from the
//! configuration and returns a [`StoreWarning`] for the caller to report. Two processes
//! saving the same file at once (the flight and the offline command) do not corrupt it;
//! the last one wins.

use std::collections::BTreeMap;
use std::fmt;
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use toml::de::{DeTable, DeValue};

use super::settings::{Settings, SettingsError};
use super::table::{self, PARAMS};
use crate::atomic_file::{Access, write_atomic};

/// The parameter file and the overrides it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamStore {
    path: PathBuf,
    /// Table index -> value as set, in the parameter's unit.
    overrides: BTreeMap<usize, f64>,
}

/// Why the parameter file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// Reading failed (other than the file not existing).
    #[error("{}: cannot read the parameter file", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The IO error.
        source: io::Error,
    },
    /// Writing failed; the previous file is intact.
    #[error("{}: cannot save the parameter file (the previous one is intact)", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The IO error.
        source: io::Error,
    },
    /// The content is not a valid parameter file.
    #[error("{}{}: corrupt parameter file: {problem}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The line at fault, 1-based, when one is.
        line: Option<usize>,
        /// What is wrong.
        problem: String,
    },
}

/// A corrupt parameter file found at start: what was wrong and where it went.
#[derive(Debug)]
pub struct StoreWarning {
    /// The problem ([`StoreError::Corrupt`]).
    pub error: StoreError,
    /// Where the file was moved, or why it could not be moved (then it is still in place
    /// and the next save replaces it).
    pub moved_to: Result<PathBuf, io::Error>,
}

impl fmt::Display for StoreWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}; ", self.error)?;
        match &self.moved_to {
            Ok(aside) => write!(f, "kept as {}", aside.display())?,
            Err(e) => write!(f, "could not rename it aside ({e})")?,
        }
        write!(f, "; starting from the configuration's values")
    }
}

/// The result of [`ParamStore::load`].
#[derive(Debug)]
pub struct Loaded {
    /// The store (empty after a corrupt file).
    pub store: ParamStore,
    /// The configuration's settings with the overrides applied.
    pub settings: Settings,
    /// Set when the file was corrupt.
    pub warning: Option<StoreWarning>,
}

impl ParamStore {
    /// A store for `path` with no overrides; nothing is read or written.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            overrides: BTreeMap::new(),
        }
    }

    /// Loads the file at start: a missing file gives `base`; a corrupt one is renamed aside
    /// (see the module docs) and gives `base` plus a warning. Only an unreadable file
    /// (permissions, IO) is an error.
    pub fn load(path: impl Into<PathBuf>, base: &Settings) -> Result<Loaded, StoreError> {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        Self::load_at(path.into(), base, now)
    }

    /// [`ParamStore::load`] with the clock as an argument.
    fn load_at(path: PathBuf, base: &Settings, unix_secs: u64) -> Result<Loaded, StoreError> {
        let problem = match Self::open(&path) {
            Ok(store) => match store.apply(base) {
                Ok(settings) => {
                    return Ok(Loaded {
                        store,
                        settings,
                        warning: None,
                    });
                }
                Err(e) => StoreError::Corrupt {
                    path: path.clone(),
                    line: None,
                    problem: format!("the values do not combine with the configuration: {e}"),
                },
            },
            Err(e @ StoreError::Corrupt { .. }) => e,
            Err(e) => return Err(e),
        };
        let moved_to = set_aside(&path, unix_secs);
        Ok(Loaded {
            store: ParamStore::new(path),
            settings: *base,
            warning: Some(StoreWarning {
                error: problem,
                moved_to,
            }),
        })
    }

    /// Reads the file strictly (the offline command): a missing file gives no overrides, a
    /// corrupt one is an error and is left where it is.
    pub fn open(path: impl Into<PathBuf>) -> Result<ParamStore, StoreError> {
        let path = path.into();
        let text = match fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(ParamStore::new(path)),
            Err(e) if e.kind() == io::ErrorKind::InvalidData => {
                return Err(StoreError::Corrupt {
                    path,
                    line: None,
                    problem: "not UTF-8 text".to_owned(),
                });
            }
            Err(source) => return Err(StoreError::Read { path, source }),
        };
        let overrides = parse(&text).map_err(|(line, problem)| StoreError::Corrupt {
            path: path.clone(),
            line,
            problem,
        })?;
        Ok(ParamStore { path, overrides })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The overrides in table order: (table index, value as set).
    pub fn overrides(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.overrides.iter().map(|(&i, &v)| (i, v))
    }

    /// The override of parameter `index`, if any.
    pub fn value(&self, index: usize) -> Option<f64> {
        self.overrides.get(&index).copied()
    }

    /// `base` with every override written over it, validated.
    pub fn apply(&self, base: &Settings) -> Result<Settings, SettingsError> {
        let s = self.overlay(base);
        s.validate()?;
        Ok(s)
    }

    /// `base` with every override written over it, not validated as a whole (each override
    /// passed its own check); for showing values.
    pub fn overlay(&self, base: &Settings) -> Settings {
        let mut s = *base;
        for (&i, &v) in &self.overrides {
            if let Some(def) = PARAMS.get(i) {
                (def.write)(&mut s, v);
            }
        }
        s
    }

    /// Sets an override after checking the parameter's type and range (not saved).
    pub fn set(&mut self, index: usize, value: f64) -> Result<(), SettingsError> {
        let def = PARAMS.get(index).ok_or(SettingsError::NoSuchParam(index))?;
        def.check(value)
            .map_err(|error| SettingsError::Value { index, error })?;
        self.overrides.insert(index, value);
        Ok(())
    }

    /// Drops the override of `index` (not saved); returns its value.
    pub fn remove(&mut self, index: usize) -> Option<f64> {
        self.overrides.remove(&index)
    }

    /// Drops every override (not saved).
    pub fn clear(&mut self) {
        self.overrides.clear();
    }

    /// Records an accepted change at run time and saves: the override is dropped when
    /// `value` equals the configuration's (`base`) value, kept otherwise.
    pub fn record(&mut self, base: &Settings, index: usize, value: f64) -> Result<(), StoreError> {
        if base.value(index) == Some(value) {
            self.overrides.remove(&index);
        } else if self.set(index, value).is_err() {
            // Only checked values reach here (the server validated them); refusing to store
            // a bad one keeps the file loadable.
            return Ok(());
        }
        self.save()
    }

    /// The file's text.
    pub fn render(&self) -> String {
        let mut s = String::from(
            "# fxtrack parameters changed at run time (PARAM_SET or `fxtrack params set`),\n\
             # applied over the configuration file at start. Written by fxtrack; edit with\n\
             # `fxtrack params`. One `ID = value` per line, ids and values as in the README.\n",
        );
        for (&i, &v) in &self.overrides {
            if let Some(def) = PARAMS.get(i) {
                s.push_str(&format!("{} = {}\n", def.id, def.toml_literal(v)));
            }
        }
        s
    }

    /// Writes the file atomically (see the module docs), creating its directory first: the
    /// shipped SITL configurations keep the file under `out/`, which a fresh checkout lacks.
    pub fn save(&self) -> Result<(), StoreError> {
        let text = self.render();
        let write = || {
            if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty()) {
                fs::create_dir_all(dir)?;
            }
            write_atomic(&self.path, Access::Default, |f| {
                f.write_all(text.as_bytes())
            })
        };
        write().map_err(|source| StoreError::Write {
            path: self.path.clone(),
            source,
        })
    }
}

/// Parses the file's text into overrides, or (line, problem).
fn parse(text: &str) -> Result<BTreeMap<usize, f64>, (Option<usize>, String)> {
    if text.is_empty() {
        return Err((None, "empty (truncated?)".to_owned()));
    }
    if !text.ends_with('\n') {
        return Err((
            Some(line_of(text, text.len())),
            "no final newline (truncated?)".to_owned(),
        ));
    }
    let root = DeTable::parse(text).map_err(|e| {
        (
            e.span().map(|s| line_of(text, s.start)),
            e.message().trim().to_owned(),
        )
    })?;
    let mut overrides = BTreeMap::new();
    for (key, value) in root.get_ref() {
        let line = Some(line_of(text, key.span().start));
        let id = key.get_ref().as_ref();
        let Some((index, def)) = table::by_id(id) else {
            return Err((line, format!("unknown parameter `{id}`")));
        };
        let v = match value.get_ref() {
            DeValue::Table(_) | DeValue::Array(_) => {
                return Err((line, format!("`{id}` must be a single value")));
            }
            v => def
                .from_toml(v)
                .map_err(|e| (line, format!("`{id}` {e}; allowed {}", def.allowed())))?,
        };
        overrides.insert(index, v);
    }
    Ok(overrides)
}

/// The 1-based line of byte `offset` in `text`.
pub(crate) fn line_of(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    1 + text.as_bytes()[..end]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

/// Renames a corrupt file to `<name>.corrupt-<unix_secs>`, adding `-1`, `-2`... to avoid an
/// existing one.
fn set_aside(path: &Path, unix_secs: u64) -> Result<PathBuf, io::Error> {
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "no file name"))?
        .to_string_lossy()
        .into_owned();
    for n in 0..1000u32 {
        let aside_name = if n == 0 {
            format!("{name}.corrupt-{unix_secs}")
        } else {
            format!("{name}.corrupt-{unix_secs}-{n}")
        };
        let aside = path.with_file_name(aside_name);
        // A hard link fails instead of replacing an existing name, so an earlier corrupt
        // copy is never overwritten even by a concurrent start.
        match fs::hard_link(path, &aside) {
            Ok(()) => {
                fs::remove_file(path)?;
                return Ok(aside);
            }
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            // No hard links on this filesystem: check, then rename.
            Err(_) if !aside.exists() => {
                fs::rename(path, &aside)?;
                return Ok(aside);
            }
            Err(_) => continue,
        }
    }
    Err(io::Error::new(
        io::ErrorKind::AlreadyExists,
        "too many corrupt copies with this timestamp",
    ))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A fresh empty directory under the system temp dir, removed on drop.
    pub(crate) struct TempDir(pub PathBuf);

    impl TempDir {
        pub(crate) fn new(tag: &str) -> Self {
            use std::sync::atomic::{AtomicU32, Ordering};
            static N: AtomicU32 = AtomicU32::new(0);
            let dir = std::env::temp_dir().join(format!(
                "fxtrack-params-{tag}-{}-{}",
                std::process::id(),
                N.fetch_add(1, Ordering::Relaxed)
            ));
            let _ = fs::remove_dir_all(&dir);
            fs::create_dir_all(&dir).expect("temp dir");
            Self(dir)
        }

        pub(crate) fn file(&self, name: &str) -> PathBuf {
            self.0.join(name)
        }

        fn names(&self) -> Vec<String> {
            let mut v: Vec<String> = fs::read_dir(&self.0)
                .expect("read dir")
                .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    fn idx(id: &str) -> usize {
        table::by_id(id).expect("known id").0
    }

    #[test]
    fn missing_file_gives_the_base() {
        let dir = TempDir::new("missing");
        let base = Settings::paper();
        let loaded = ParamStore::load(dir.file("p.toml"), &base).expect("load");
        assert_eq!(loaded.settings, base);
        assert!(loaded.warning.is_none());
        assert_eq!(loaded.store.overrides().count(), 0);
        assert!(dir.names().is_empty(), "loading creates nothing");
    }

    #[test]
    fn round_trip_across_a_restart() {
        let dir = TempDir::new("roundtrip");
        let path = dir.file("p.toml");
        let base = Settings::flight();
        let mut loaded = ParamStore::load(&path, &base).expect("load");
        let mut settings = loaded.settings;
        for (id, v) in [
            ("FXT_OBS_K1", 12.5),
            ("FXT_OBS_BETA", f64::from(0.3f32)),
            ("FXT_ADP_BASIS", 0.0),
            ("FXT_ARM", 1.0),
            ("FXT_RETRY_N", 11.0),
            ("FXT_LIM_TILT", 33.3),
            ("FXT_OBS_LAM_MAX", -1.0),
        ] {
            settings.set(idx(id), v).expect("valid");
            loaded.store.record(&base, idx(id), v).expect("saved");
        }
        // Set back to the configuration's value: the override goes away.
        settings.set(idx("FXT_RETRY_N"), 8.0).expect("valid");
        loaded
            .store
            .record(&base, idx("FXT_RETRY_N"), 8.0)
            .expect("saved");

        let again = ParamStore::load(&path, &base).expect("reload");
        assert!(again.warning.is_none());
        assert_eq!(again.settings, settings, "bit for bit, degrees included");
        assert_eq!(again.store.overrides().count(), 6);
        assert_eq!(again.store.value(idx("FXT_RETRY_N")), None);
        let text = fs::read_to_string(&path).expect("read");
        assert!(text.contains("FXT_ADP_BASIS = \"gaussian\"\n"), "{text}");
        assert!(text.contains("FXT_ARM = true\n"), "{text}");
        assert!(text.contains("FXT_OBS_LAM_MAX = -1.0\n"), "{text}");
        assert_eq!(dir.names(), ["p.toml"], "no temporary file remains");
    }

    #[test]
    fn overrides_apply_over_any_base() {
        let dir = TempDir::new("base");
        let path = dir.file("p.toml");
        fs::write(&path, "FXT_OBS_K1 = 20\n").expect("write");
        let loaded = ParamStore::load(&path, &Settings::paper()).expect("load");
        let mut expected = Settings::paper();
        expected.controller.observer.k1 = 20.0;
        assert_eq!(loaded.settings, expected);
    }

    fn assert_corrupt(content: &[u8], needle: &str, line: Option<usize>) {
        let dir = TempDir::new("corrupt");
        let path = dir.file("p.toml");
        fs::write(&path, content).expect("write");
        let base = Settings::flight();
        let loaded = ParamStore::load_at(path.clone(), &base, 1_700_000_000).expect("load");
        assert_eq!(loaded.settings, base, "defaults are used");
        assert_eq!(loaded.store.overrides().count(), 0);
        let warning = loaded.warning.expect("a warning");
        let text = warning.to_string();
        assert!(text.contains(&path.display().to_string()), "{text}");
        assert!(text.contains(needle), "{text}");
        if let Some(line) = line {
            assert!(text.contains(&format!("p.toml:{line}:")), "{text}");
        }
        let aside = dir.file("p.toml.corrupt-1700000000");
        assert_eq!(warning.moved_to.as_ref().ok(), Some(&aside));
        assert!(text.contains("p.toml.corrupt-1700000000"), "{text}");
        assert_eq!(fs::read(&aside).expect("kept"), content, "kept unchanged");
        assert!(!path.exists());
    }

    #[test]
    fn corrupt_files_are_reported_and_kept_aside() {
        assert_corrupt(
            b"FXT_OBS_K1 = 12.0\nFXT_OBS_K2 = [\n",
            "corrupt parameter file",
            Some(2),
        );
        assert_corrupt(
            b"FXT_OBS_K1 = 12.0\nFXT_NOPE = 1.0\n",
            "unknown parameter `FXT_NOPE`",
            Some(2),
        );
        assert_corrupt(b"FXT_OBS_K1 = 5000.0\n", "5000 > max 1000", Some(1));
        assert_corrupt(
            b"FXT_ARM = 1.5\n",
            "must be true or false, found float",
            Some(1),
        );
        assert_corrupt(b"FXT_OBS_K1 = 12.", "truncated", Some(1));
        assert_corrupt(b"", "empty", None);
        assert_corrupt(b"FXT_OBS_K1 = \xff\n", "UTF-8", None);
        // Each value in range, but the flight preset's gravity forbids this downward limit.
        assert_corrupt(b"FXT_LIM_A_DOWN = 12.0\n", "do not combine", None);
    }

    #[test]
    fn corrupt_copies_are_never_overwritten() {
        let dir = TempDir::new("aside");
        let path = dir.file("p.toml");
        let base = Settings::flight();
        for (n, content) in ["garbage 1", "garbage 2", "garbage 3"].iter().enumerate() {
            fs::write(&path, content).expect("write");
            let w = ParamStore::load_at(path.clone(), &base, 42)
                .expect("load")
                .warning
                .expect("warning");
            let expected = if n == 0 {
                "p.toml.corrupt-42".to_owned()
            } else {
                format!("p.toml.corrupt-42-{n}")
            };
            assert_eq!(w.moved_to.expect("moved"), dir.file(&expected));
        }
        assert_eq!(
            dir.names(),
            [
                "p.toml.corrupt-42",
                "p.toml.corrupt-42-1",
                "p.toml.corrupt-42-2"
            ]
        );
        assert_eq!(
            fs::read_to_string(dir.file("p.toml.corrupt-42")).expect("first"),
            "garbage 1"
        );
    }

    #[test]
    fn strict_open_leaves_a_corrupt_file_alone() {
        let dir = TempDir::new("strict");
        let path = dir.file("p.toml");
        fs::write(&path, "FXT_NOPE = 1\n").expect("write");
        let err = ParamStore::open(&path).expect_err("corrupt");
        assert!(err.to_string().contains("p.toml:1"), "{err}");
        assert_eq!(dir.names(), ["p.toml"]);
    }

    #[test]
    fn failed_writes_leave_the_old_file_and_no_temporary() {
        let dir = TempDir::new("atomic");
        let path = dir.file("p.toml");
        let mut store = ParamStore::new(&path);
        store.set(idx("FXT_OBS_K1"), 12.0).expect("valid");
        store.save().expect("first save");
        let before = fs::read(&path).expect("read");

        // A writer that fails half-way (disk full, IO error).
        let err = write_atomic(&path, Access::Default, |f| {
            f.write_all(b"FXT_OBS_K1 = 9")?;
            Err(io::Error::other("injected"))
        })
        .expect_err("fails");
        assert_eq!(err.to_string(), "injected");
        assert_eq!(fs::read(&path).expect("read"), before);
        assert_eq!(dir.names(), ["p.toml"]);

        // The rename itself fails: the target is a non-empty directory.
        let blocked = dir.file("blocked");
        fs::create_dir(&blocked).expect("dir");
        fs::write(blocked.join("x"), "x").expect("x");
        let mut other = ParamStore::new(&blocked);
        other.set(idx("FXT_OBS_K1"), 12.0).expect("valid");
        let err = other.save().expect_err("cannot replace a directory");
        assert!(err.to_string().contains("blocked"), "{err}");
        assert_eq!(dir.names(), ["blocked", "p.toml"]);
        assert_eq!(fs::read(&path).expect("read"), before);
    }

    #[test]
    fn save_creates_the_missing_directory() {
        let dir = TempDir::new("mkdir");
        let path = dir.file("out").join("sitl").join("p.toml");
        let mut store = ParamStore::new(&path);
        store.set(idx("FXT_OBS_K1"), 12.0).expect("valid");
        store
            .save()
            .expect("save into a directory that did not exist");
        let reread = ParamStore::open(&path).expect("open");
        assert_eq!(
            reread.overrides().collect::<Vec<_>>(),
            [(idx("FXT_OBS_K1"), 12.0)]
        );
    }

    #[test]
    fn save_replaces_the_content() {
        let dir = TempDir::new("replace");
        let path = dir.file("p.toml");
        let mut store = ParamStore::new(&path);
        store.set(idx("FXT_OBS_K1"), 12.0).expect("valid");
        store.save().expect("save");
        store.clear();
        store.set(idx("FXT_OBS_K2"), 3.0).expect("valid");
        store.save().expect("save");
        let reread = ParamStore::open(&path).expect("open");
        assert_eq!(
            reread.overrides().collect::<Vec<_>>(),
            [(idx("FXT_OBS_K2"), 3.0)]
        );
        assert!(store.set(idx("FXT_OBS_K2"), f64::NAN).is_err());
        assert!(store.set(PARAMS.len(), 1.0).is_err());
    }
}
