//! Flight behaviour settings ([`FlightSettings`], [`EndAction`]): plain data on the ground
//! floor of the module graph, imported by the parameter table, the vehicle machine, the
//! supervisor and the pilot, and importing nothing of fxtrack's own.
//!
//! There is deliberately no `Default`: the defaults (and ranges) of every field are declared
//! once, in the parameter table (`crate::params::table`), and the flight preset
//! (`crate::params::Settings::flight`) is built from it.

/// What to do when the trajectory ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndAction {
    /// Switch the vehicle to its own position hold (PX4 Hold, ArduPilot LOITER... BRAKE).
    Hold,
    /// Land.
    Land,
}

/// What the divergence guard does when it trips.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DivergenceAction {
    /// Stop streaming and switch the vehicle to its own position hold, like every failsafe.
    Hold,
    /// Keep flying with the PID baseline (the scheme that needs no model); a second trip
    /// holds.
    Pid,
}

/// Flight behaviour settings (timeouts, rates, failsafes); every one is a parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlightSettings {
    /// Estimate age that counts as stale and triggers the failsafe, s (default 0.2).
    pub stale_timeout: f64,
    /// Consecutive invalid estimates that trigger the failsafe (default 5).
    pub invalid_limit: u32,
    /// Largest plausible position magnitude, m.
    pub max_position: f64,
    /// Largest plausible speed, m/s.
    pub max_speed: f64,
    /// Largest plausible position jump between consecutive estimates, m.
    pub max_jump: f64,
    /// Hold setpoints streamed before requesting OFFBOARD, s (>= 1 s for PX4; ArduPilot gets
    /// no setpoint before GUIDED).
    pub prestream: f64,
    /// First retry delay of a rejected mode request, s; doubles per retry.
    pub retry_initial: f64,
    /// Largest retry delay, s.
    pub retry_max: f64,
    /// Mode request attempts before giving up.
    pub retry_attempts: u32,
    /// Arm the vehicle if it is disarmed.
    pub arm: bool,
    /// Takeoff altitude above the start point for a landed vehicle (ArduPilot), m.
    pub takeoff_altitude: f64,
    /// Blend-in time from the vehicle's position onto the trajectory, s.
    pub blend_time: f64,
    /// What to do at the end of the trajectory.
    pub end_action: EndAction,
    /// Estimate rate requested from the vehicle, Hz.
    pub estimate_rate: f64,
    /// Live telemetry rate to ground stations, Hz (0 = off).
    pub telemetry_rate: f64,
    /// Smallest `dt` handed to the controller, s (shorter steps are clamped up).
    pub dt_min: f64,
    /// Largest `dt` handed to the controller, s (longer gaps are clamped down).
    pub dt_max: f64,
    /// Tracking error (estimate against reference, in control) that trips the divergence
    /// guard at once, m (default 3).
    pub divergence_error: f64,
    /// How long the tracking error may keep growing above `divergence_floor` before the
    /// divergence guard trips, s (default 2).
    pub divergence_time: f64,
    /// Tracking error below which the error's growth is not watched, m (default 1).
    pub divergence_floor: f64,
    /// What the divergence guard does when it trips (default hold).
    pub divergence_action: DivergenceAction,
    /// Let fxtrack change the autopilot's configuration for the flight (ArduPilot:
    /// `GUID_OPTIONS |= 48`) and restore it when it releases the vehicle (default off: a
    /// configuration that does not fit is refused with the fix named).
    pub configure_autopilot: bool,
}
