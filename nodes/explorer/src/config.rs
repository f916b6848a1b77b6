//! The explorer's settings and counters.

use serde::Deserialize;

/// Controller and behaviour settings.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExplorerConfig {
    /// Cruise speed, m/s.
    pub max_v: f64,
    /// Largest turn rate commanded, rad/s.
    pub max_omega: f64,
    /// Pure-pursuit look-ahead, m.
    pub lookahead_m: f64,
    /// Turn in place when the heading error is above this, rad.
    pub turn_in_place_rad: f64,
    /// A path end this close is reached, m.
    pub reached_m: f64,
    /// Stop when an obstacle ahead is this close to the footprint, m.
    pub stop_gap_m: f64,
    /// Slow down from this gap ahead, m.
    pub slow_gap_m: f64,
    /// A goal without 0.1 m of progress in this long is given up, s.
    pub stuck_s: f64,
    /// Radius around a given-up goal where frontiers are ignored, m.
    pub blacklist_m: f64,
    /// Laser pose in the base frame (x, y, yaw), to place the scan's points.
    pub laser_pose: [f64; 3],
    /// Pose of the base at the start, in `map` (used until the mapper's first pose).
    pub initial_pose: [f64; 3],
    /// Explore when no goal is given.
    pub explore: bool,
    /// With a scan wired, none newer than this (its stamp, simulation time) stops the base:
    /// the guard is blind, s (2.5 periods of the LDS-01's 5 Hz). A lidar killed for good in
    /// lockstep left the base driving on the map alone: 11 167 ticks against a wall.
    pub scan_timeout_s: f64,
}

impl Default for ExplorerConfig {
    fn default() -> Self {
        Self {
            max_v: 0.2,
            max_omega: 1.5,
            lookahead_m: 0.3,
            turn_in_place_rad: 0.7,
            reached_m: 0.12,
            stop_gap_m: 0.06,
            slow_gap_m: 0.45,
            stuck_s: 12.0,
            blacklist_m: 0.5,
            laser_pose: [-0.032, 0.0, 0.0],
            initial_pose: [0.0; 3],
            explore: true,
            scan_timeout_s: 0.5,
        }
    }
}

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ExplorerCounts {
    /// Plans made.
    pub plans: u64,
    /// Frontier goals reached.
    pub reached: u64,
    /// Goals given up (stuck or unseeable).
    pub given_up: u64,
    /// Goals given up when stuck, tried once more when nothing else was left.
    pub retried: u64,
    /// Ticks the scan guard stopped forward motion.
    pub guard_stops: u64,
    /// Ticks stopped for want of a recent scan (`scan_timeout_s`).
    pub blind_stops: u64,
}
