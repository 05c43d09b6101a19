//! The offline `fxtrack params` command: list, read, set, reset and export parameters in the
//! parameter file, without a vehicle.
//!
//! It works on the parameter file alone and knows no configuration file, so values are shown
//! and checked over the built-in flight defaults; the running fxtrack applies the same
//! overrides over its configuration's settings. `set` checks like PARAM_SET (type, range,
//! whole-settings validation; structural parameters are allowed since nothing is flying) and
//! always writes the override, even when it equals the default, so that it also holds over a
//! configuration with another value. A corrupt file is reported and left as it is (only a
//! flight start sets it aside). Parameters are named by id (any case) or configuration key.

use std::io::{self, Write};
use std::path::Path;

use super::Settings;
use super::settings::SettingsError;
use super::store::{ParamStore, StoreError};
use super::table::{self, PARAMS, ParamDef, ParamKind, reference_markdown};

/// `fxtrack params ...`.
#[derive(Debug, Clone, PartialEq, Eq, clap::Subcommand)]
pub enum ParamsCommand {
    /// List every parameter with its value; `*` marks values set in the file.
    List,
    /// Show one parameter: value, default, range, unit, description.
    Get {
        /// Parameter id (`FXT_OBS_K1`, any case) or configuration key (`observer.k1`).
        id: String,
    },
    /// Set a parameter in the file, checked like a PARAM_SET.
    Set {
        /// Parameter id or configuration key.
        id: String,
        /// New value: a number, an enum name (`gaussian`) or true/false.
        #[arg(allow_hyphen_values = true)]
        value: String,
    },
    /// Drop a parameter's override (every override when no id is given).
    Reset {
        /// Parameter id or configuration key; all parameters when absent.
        id: Option<String>,
    },
    /// Print every parameter in a file format.
    Export {
        /// `toml`: a configuration file with every key; `qgc`: a QGroundControl parameter
        /// file; `markdown`: the reference table (defaults).
        #[arg(long, value_enum, default_value_t = ExportFormat::Toml)]
        format: ExportFormat,
        /// System id written in the QGroundControl file.
        #[arg(long, default_value_t = 1)]
        system_id: u8,
        /// Component id written in the QGroundControl file.
        #[arg(long, default_value_t = 191)]
        component_id: u8,
    },
    /// Print the parameters reference page, `docs/parameters.md` (defaults, ranges, units).
    Doc,
}

/// Output formats of `fxtrack params export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// A configuration file (`preset = "flight"` and every parameter key, documented).
    Toml,
    /// QGroundControl's `.params` format (tab-separated, MAVLink type numbers).
    Qgc,
    /// The parameter reference table (defaults), as in `docs/parameters.md`.
    Markdown,
}

/// Why `fxtrack params` failed.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// The parameter file cannot be read, is corrupt, or cannot be saved.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// No such parameter.
    #[error("unknown parameter `{0}` (ids look like FXT_OBS_K1, keys like observer.k1)")]
    Unknown(String),
    /// The value text cannot be read for this parameter.
    #[error("{id}: `{text}` is not a valid value; allowed {allowed}")]
    Parse {
        /// The parameter.
        id: &'static str,
        /// The text given.
        text: String,
        /// What it takes.
        allowed: String,
    },
    /// The value is outside the parameter's type or range.
    #[error("{id} rejected: {reason}; allowed {allowed}")]
    Rejected {
        /// The parameter.
        id: &'static str,
        /// What is wrong.
        reason: String,
        /// What it takes.
        allowed: String,
    },
    /// The value does not combine with the other settings.
    #[error("{id} rejected: {error}")]
    Invalid {
        /// The parameter.
        id: &'static str,
        /// The validation failure.
        error: SettingsError,
    },
    /// Writing the output failed.
    #[error("cannot write the output")]
    Output(#[from] io::Error),
}

/// Runs one command on `params_file`, printing to `out`.
pub fn run(
    cmd: &ParamsCommand,
    params_file: &Path,
    out: &mut impl Write,
) -> Result<(), ParamsError> {
    let mut store = ParamStore::open(params_file)?;
    let base = Settings::flight();
    let current = store.overlay(&base);
    match cmd {
        ParamsCommand::List => list(&store, &current, out)?,
        ParamsCommand::Get { id } => {
            let (index, def) = find(id)?;
            let v = (def.read)(&current);
            let origin = match store.value(index) {
                Some(_) => format!("set in {}", store.path().display()),
                None => "default".to_owned(),
            };
            writeln!(out, "{} = {} ({origin})", def.id, def.display(v))?;
            writeln!(
                out,
                "  key {}, {}, default {}, allowed {}{}",
                def.key,
                def.kind.name(),
                def.display(def.default),
                def.allowed(),
                if def.structural { ", structural" } else { "" }
            )?;
            writeln!(out, "  {}", def.description)?;
        }
        ParamsCommand::Set { id, value } => {
            let (index, def) = find(id)?;
            let v = def.parse_text(value).ok_or_else(|| ParamsError::Parse {
                id: def.id,
                text: value.clone(),
                allowed: def.allowed(),
            })?;
            def.check(v).map_err(|e| ParamsError::Rejected {
                id: def.id,
                reason: e.to_string(),
                allowed: def.allowed(),
            })?;
            let mut next = current;
            (def.write)(&mut next, v);
            next.validate()
                .map_err(|error| ParamsError::Invalid { id: def.id, error })?;
            let old = (def.read)(&current);
            store
                .set(index, v)
                .map_err(|error| ParamsError::Invalid { id: def.id, error })?;
            store.save()?;
            writeln!(
                out,
                "{} = {} (was {})",
                def.id,
                def.display(v),
                def.display(old)
            )?;
        }
        ParamsCommand::Reset { id: Some(id) } => {
            let (index, def) = find(id)?;
            match store.remove(index) {
                Some(old) => {
                    store.save()?;
                    writeln!(
                        out,
                        "{} = {} (default; was {})",
                        def.id,
                        def.display(def.default),
                        def.display(old)
                    )?;
                }
                None => writeln!(out, "{} was not set; nothing to reset", def.id)?,
            }
        }
        ParamsCommand::Reset { id: None } => {
            let n = store.overrides().count();
            if n > 0 {
                store.clear();
                store.save()?;
            }
            writeln!(out, "{n} parameter(s) reset to their defaults")?;
        }
        ParamsCommand::Export {
            format,
            system_id,
            component_id,
        } => match format {
            ExportFormat::Toml => {
                writeln!(
                    out,
                    "# fxtrack parameters exported from {} (over the flight defaults).\n\
                     preset = \"flight\"",
                    store.path().display()
                )?;
                write!(out, "{}", super::doc::documented_toml(&current))?;
            }
            ExportFormat::Qgc => {
                writeln!(out, "# Onboard parameters for fxtrack")?;
                writeln!(out, "#")?;
                writeln!(out, "# Vehicle-Id Component-Id Name Value Type")?;
                for def in &PARAMS {
                    writeln!(
                        out,
                        "{system_id}\t{component_id}\t{}\t{}\t{}",
                        def.id,
                        qgc_value(def, (def.read)(&current)),
                        if def.kind == ParamKind::Real { 9 } else { 6 }
                    )?;
                }
            }
            ExportFormat::Markdown => write!(out, "{}", reference_markdown())?,
        },
        ParamsCommand::Doc => write!(out, "{}", super::doc::reference_page())?,
    }
    Ok(())
}

/// A parameter by id or key.
fn find(name: &str) -> Result<(usize, &'static ParamDef), ParamsError> {
    table::lookup(name).ok_or_else(|| ParamsError::Unknown(name.to_owned()))
}

/// A value as QGroundControl writes it: the integer itself, or the float as sent (`f32`).
fn qgc_value(def: &ParamDef, v: f64) -> String {
    match def.kind {
        ParamKind::Real => format!("{}", v as f32),
        _ => format!("{}", v as i64),
    }
}

fn list(store: &ParamStore, current: &Settings, out: &mut impl Write) -> io::Result<()> {
    writeln!(
        out,
        "{:<16} {:>1} {:<12} {:<12} {:<7} KEY",
        "ID", "", "VALUE", "DEFAULT", "UNIT"
    )?;
    for (i, def) in PARAMS.iter().enumerate() {
        let mark = if store.value(i).is_some() { "*" } else { "" };
        writeln!(
            out,
            "{:<16} {:>1} {:<12} {:<12} {:<7} {}",
            def.id,
            mark,
            def.display((def.read)(current)),
            def.display(def.default),
            def.unit,
            def.key
        )?;
    }
    let n = store.overrides().count();
    writeln!(
        out,
        "{n} set in {} (*); the rest are flight defaults",
        store.path().display()
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::fs;

    use super::super::store::tests::TempDir;
    use super::*;

    fn run_ok(cmd: ParamsCommand, file: &Path) -> String {
        let mut out = Vec::new();
        run(&cmd, file, &mut out).unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
        String::from_utf8(out).expect("utf-8")
    }

    fn run_err(cmd: ParamsCommand, file: &Path) -> String {
        let mut out = Vec::new();
        run(&cmd, file, &mut out).expect_err("fails").to_string()
    }

    fn set(id: &str, value: &str) -> ParamsCommand {
        ParamsCommand::Set {
            id: id.to_owned(),
            value: value.to_owned(),
        }
    }

    fn get(id: &str) -> ParamsCommand {
        ParamsCommand::Get { id: id.to_owned() }
    }

    #[test]
    fn set_get_list_reset() {
        let dir = TempDir::new("cli");
        let file = dir.file("p.toml");

        let out = run_ok(get("FXT_OBS_K1"), &file);
        assert!(out.starts_with("FXT_OBS_K1 = 10 (default)\n"), "{out}");
        assert!(!file.exists(), "reading creates nothing");

        assert_eq!(
            run_ok(set("fxt_obs_k1", "12.5"), &file),
            "FXT_OBS_K1 = 12.5 (was 10)\n"
        );
        assert_eq!(
            run_ok(set("critic.basis", "gaussian"), &file),
            "FXT_ADP_BASIS = gaussian (was quadratic-axis)\n"
        );
        assert_eq!(
            run_ok(set("FXT_ARM", "on"), &file),
            "FXT_ARM = true (was false)\n"
        );
        let text = fs::read_to_string(&file).expect("saved");
        assert!(text.contains("FXT_OBS_K1 = 12.5\n"), "{text}");
        assert!(text.contains("FXT_ADP_BASIS = \"gaussian\"\n"), "{text}");

        let out = run_ok(get("observer.k1"), &file);
        assert!(out.contains("FXT_OBS_K1 = 12.5 (set in"), "{out}");
        assert!(out.contains("default 10, allowed 0 to 1000"), "{out}");

        let out = run_ok(ParamsCommand::List, &file);
        assert_eq!(out.lines().count(), PARAMS.len() + 2);
        let k1 = out
            .lines()
            .find(|l| l.starts_with("FXT_OBS_K1 "))
            .expect("row");
        assert!(k1.contains(" * 12.5"), "{k1}");
        let k2 = out
            .lines()
            .find(|l| l.starts_with("FXT_OBS_K2 "))
            .expect("row");
        assert!(!k2.contains('*'), "{k2}");
        assert!(out.contains("3 set in"), "{out}");

        assert_eq!(
            run_ok(
                ParamsCommand::Reset {
                    id: Some("FXT_OBS_K1".to_owned())
                },
                &file
            ),
            "FXT_OBS_K1 = 10 (default; was 12.5)\n"
        );
        assert!(
            run_ok(
                ParamsCommand::Reset {
                    id: Some("FXT_OBS_K1".to_owned())
                },
                &file
            )
            .contains("nothing to reset")
        );
        let store = ParamStore::open(&file).expect("open");
        assert_eq!(store.overrides().count(), 2);

        assert_eq!(
            run_ok(ParamsCommand::Reset { id: None }, &file),
            "2 parameter(s) reset to their defaults\n"
        );
        assert_eq!(
            ParamStore::open(&file).expect("open").overrides().count(),
            0
        );
    }

    #[test]
    fn set_checks_like_the_protocol() {
        let dir = TempDir::new("cli-check");
        let file = dir.file("p.toml");
        run_ok(set("FXT_OBS_K1", "12"), &file);
        let before = fs::read(&file).expect("saved");

        let e = run_err(set("FXT_OBS_K1", "5000"), &file);
        assert_eq!(e, "FXT_OBS_K1 rejected: 5000 > max 1000; allowed 0 to 1000");
        let e = run_err(set("FXT_OBS_K1", "ten"), &file);
        assert!(e.contains("`ten` is not a valid value"), "{e}");
        let e = run_err(set("FXT_OBS_K1", "inf"), &file);
        assert!(e.contains("not a finite number"), "{e}");
        let e = run_err(set("FXT_RETRY_N", "2.5"), &file);
        assert!(e.contains("2.5 is not an integer"), "{e}");
        let e = run_err(set("FXT_ADP_BASIS", "cubic"), &file);
        assert!(e.contains("one of gaussian, quadratic"), "{e}");
        let e = run_err(set("FXT_LIM_A_DOWN", "12"), &file);
        assert!(e.contains("gravity"), "{e}");
        let e = run_err(set("FXT_NOPE", "1"), &file);
        assert!(e.contains("unknown parameter `FXT_NOPE`"), "{e}");
        assert_eq!(fs::read(&file).expect("intact"), before, "nothing written");

        // Structural parameters are fine offline.
        run_ok(set("FXT_LAW", "pid"), &file);
    }

    #[test]
    fn corrupt_file_is_an_error_and_left_alone() {
        let dir = TempDir::new("cli-corrupt");
        let file = dir.file("p.toml");
        fs::write(&file, "FXT_OBS_K1 = [\n").expect("write");
        let e = run_err(ParamsCommand::List, &file);
        assert!(e.contains("p.toml:1"), "{e}");
        assert!(e.contains("corrupt"), "{e}");
        let e = run_err(set("FXT_OBS_K1", "1"), &file);
        assert!(e.contains("corrupt"), "{e}");
        assert_eq!(fs::read_to_string(&file).expect("kept"), "FXT_OBS_K1 = [\n");
    }

    #[test]
    fn exports() {
        let dir = TempDir::new("cli-export");
        let file = dir.file("p.toml");
        run_ok(set("FXT_OBS_K1", "12.5"), &file);
        run_ok(set("FXT_RETRY_N", "11"), &file);

        let toml = run_ok(
            ParamsCommand::Export {
                format: ExportFormat::Toml,
                system_id: 1,
                component_id: 191,
            },
            &file,
        );
        let cfg = crate::config::parse(&toml, Path::new("export.toml")).expect("a config");
        let mut expected = Settings::flight();
        expected.controller.observer.k1 = 12.5;
        expected.flight.retry_attempts = 11;
        assert_eq!(cfg.settings, expected);

        let qgc = run_ok(
            ParamsCommand::Export {
                format: ExportFormat::Qgc,
                system_id: 3,
                component_id: 191,
            },
            &file,
        );
        let rows: Vec<&str> = qgc.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(rows.len(), PARAMS.len());
        assert!(rows.contains(&"3\t191\tFXT_OBS_K1\t12.5\t9"), "{qgc}");
        assert!(rows.contains(&"3\t191\tFXT_RETRY_N\t11\t6"), "{qgc}");
        assert!(rows.contains(&"3\t191\tFXT_ADP_BASIS\t2\t6"), "{qgc}");

        let md = run_ok(
            ParamsCommand::Export {
                format: ExportFormat::Markdown,
                system_id: 1,
                component_id: 191,
            },
            &file,
        );
        assert_eq!(md, reference_markdown());

        // The reference page shows the defaults, not the file's overrides.
        let page = run_ok(ParamsCommand::Doc, &file);
        assert_eq!(page, super::super::doc::reference_page());
        assert!(
            !page.contains("| 12.5 |"),
            "an override leaked into the page"
        );
    }

    #[test]
    fn clap_parses_the_commands() {
        use clap::Parser;

        #[derive(Parser)]
        struct Cli {
            #[command(subcommand)]
            cmd: ParamsCommand,
        }
        let cli = Cli::try_parse_from(["params", "set", "FXT_OBS_K1", "12"]).expect("set");
        assert_eq!(cli.cmd, set("FXT_OBS_K1", "12"));
        let cli = Cli::try_parse_from(["params", "reset"]).expect("reset");
        assert_eq!(cli.cmd, ParamsCommand::Reset { id: None });
        let cli = Cli::try_parse_from(["params", "export", "--format", "qgc"]).expect("export");
        assert!(matches!(
            cli.cmd,
            ParamsCommand::Export {
                format: ExportFormat::Qgc,
                system_id: 1,
                component_id: 191
            }
        ));
        // Negative values are values, not flags.
        let cli = Cli::try_parse_from(["params", "set", "FXT_OBS_LAM_MAX", "-1"]);
        assert!(cli.is_ok(), "negative values must parse");
    }
}
