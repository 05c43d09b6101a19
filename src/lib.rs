//! fxtrack: a MAVLink offboard flight controller (skeleton).
