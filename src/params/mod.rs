//! Parameters: the table of every tunable (ids, types, ranges, units), the validated
//! [`Settings`] snapshot it describes, persistence of changed values, the sans-IO MAVLink
//! parameter-protocol server and the offline `fxtrack params` command.
//!
//! # Layout
//!
//! - [`table`]: the declarative table [`PARAMS`] (the single source of defaults) and the
//!   markdown reference table generated from it.
//! - [`doc`]: the documents generated from the table: the commented configuration file and
//!   the parameters reference page `docs/parameters.md`.
//! - [`settings`]: [`Settings`] (controller configuration + flight settings), presets and
//!   whole-snapshot validation.
//! - [`store`]: the parameter file (overrides over the configuration), written atomically,
//!   with corrupt files set aside.
//! - [`server`]: the parameter-protocol server: requests in, paced PARAM_VALUE and
//!   STATUSTEXT out, time as an argument.
//! - [`client`]: the parameter-protocol client that pushes values to a running fxtrack
//!   (`fxtrack tune --push`): a sans-IO core and a thin `mavlink` connection loop.
//! - [`cli`]: `fxtrack params list|get|set|reset|export|doc` on the parameter file.

pub mod cli;
pub mod client;
pub mod doc;
pub mod profile;
pub mod server;
pub mod settings;
pub mod store;
pub mod table;

pub use settings::{Preset, Settings, SettingsError};
pub use table::{PARAMS, ParamDef, ParamKind, reference_markdown};
