//! The trajectory as a configuration describes it (`[trajectory]`, or a command-line
//! spelling over the defaults): raw fields, no validation. [`crate::config`] parses it from
//! TOML and [`crate::trajectory::Trajectory::from_config`] builds it; it sits below both so
//! neither has to import the other for it.

use std::path::PathBuf;

/// The trajectory families (`trajectory.kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrajectoryKind {
    /// The paper's reference (Table 2).
    Paper,
    /// Hold the start position at `altitude`.
    Hover,
    /// A horizontal circle of `radius`, one lap per `period`.
    Circle,
    /// A horizontal figure eight of `radius`, one figure per `period`.
    Figure8,
    /// Samples from the CSV `file`.
    Csv,
}

impl TrajectoryKind {
    /// Every kind.
    pub const ALL: [TrajectoryKind; 5] = [
        TrajectoryKind::Paper,
        TrajectoryKind::Hover,
        TrajectoryKind::Circle,
        TrajectoryKind::Figure8,
        TrajectoryKind::Csv,
    ];

    /// The configuration name.
    pub fn name(self) -> &'static str {
        match self {
            TrajectoryKind::Paper => "paper",
            TrajectoryKind::Hover => "hover",
            TrajectoryKind::Circle => "circle",
            TrajectoryKind::Figure8 => "figure8",
            TrajectoryKind::Csv => "csv",
        }
    }

    /// Parses a configuration name.
    pub fn from_name(name: &str) -> Option<TrajectoryKind> {
        TrajectoryKind::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// The trajectory settings as written (`[trajectory]`).
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryConfig {
    /// Which trajectory (default `hover`).
    pub kind: TrajectoryKind,
    /// CSV file for `kind = "csv"` (required then, ignored otherwise).
    pub file: Option<PathBuf>,
    /// Radius of `circle` and `figure8`, m (default 2).
    pub radius: f64,
    /// Period of one lap or figure, s (default 20).
    pub period: f64,
    /// Flight altitude above the start point, m, positive up (default 2.5).
    pub altitude: f64,
    /// Length of the flight, s; 0 (default) = the trajectory's natural length, or until
    /// stopped for periodic ones.
    pub duration: f64,
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        Self {
            kind: TrajectoryKind::Hover,
            file: None,
            radius: 2.0,
            period: 20.0,
            altitude: 2.5,
            duration: 0.0,
        }
    }
}
