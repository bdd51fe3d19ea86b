//! How procedural houses are generated ([`HouseConfig`]): read by the layout
//! ([`crate::housegen`]) and the furniture ([`crate::furnish`]).

use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};

/// How houses are generated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HouseConfig {
    /// Fewest rooms (default: 4).
    pub min_rooms: usize,
    /// Most rooms (default: 10).
    pub max_rooms: usize,
    /// Mean floor area per room in m^2; the footprint is `rooms * U(0.8, 1.2) * this`
    /// (default: 15.0).
    pub room_area: f64,
    /// Smallest side of a room in metres (default: 2.4).
    pub min_room_side: f64,
    /// Chance of a central hallway when it fits (default: 0.5).
    pub hallway_prob: f64,
    /// Hallway width range in metres (default: [1.4, 1.8]).
    pub hallway_width: [f64; 2],
    /// Wall thickness range in metres (default: [0.1, 0.15]).
    pub wall_thickness: [f64; 2],
    /// Wall height in metres (default: 2.6).
    pub wall_height: f64,
    /// Doorway width range in metres (default: [0.9, 1.2]).
    pub door_width: [f64; 2],
    /// Chance that a wall shared by two rooms, not on the spanning tree, gets a door too
    /// (default: 0.25).
    pub extra_door_prob: f64,
    /// Radius in metres the furniture must leave passable between doors (connectivity is
    /// checked for a disc of this radius; default: 0.25, larger than the 0.1 m agent).
    pub clearance_radius: f64,
}

impl Default for HouseConfig {
    fn default() -> Self {
        HouseConfig {
            min_rooms: 4,
            max_rooms: 10,
            room_area: 15.0,
            min_room_side: 2.4,
            hallway_prob: 0.5,
            hallway_width: [1.4, 1.8],
            wall_thickness: [0.1, 0.15],
            wall_height: 2.6,
            door_width: [0.9, 1.2],
            extra_door_prob: 0.25,
            clearance_radius: 0.25,
        }
    }
}

impl HouseConfig {
    /// Check ranges; the error names the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, problem: String| Err(SimError::Config { field, problem });
        if self.min_rooms < 2 || self.min_rooms > self.max_rooms || self.max_rooms > 20 {
            return bad(
                "house.min_rooms",
                format!(
                    "need 2 <= min_rooms ({}) <= max_rooms ({}) <= 20",
                    self.min_rooms, self.max_rooms
                ),
            );
        }
        if !(self.min_room_side >= 2.0 && self.min_room_side <= 6.0) {
            return bad("house.min_room_side", "must be in [2, 6] m".into());
        }
        if self.room_area.is_nan() || self.room_area < 2.0 * self.min_room_side * self.min_room_side
        {
            return bad(
                "house.room_area",
                "must be at least 2 * min_room_side^2".into(),
            );
        }
        let ordered = |r: [f64; 2], lo: f64, hi: f64| r[0] >= lo && r[0] <= r[1] && r[1] <= hi;
        if !ordered(self.wall_thickness, 0.02, 0.5) {
            return bad(
                "house.wall_thickness",
                "need 0.02 <= min <= max <= 0.5 m".into(),
            );
        }
        if !ordered(self.door_width, 0.5, 2.0) {
            return bad("house.door_width", "need 0.5 <= min <= max <= 2 m".into());
        }
        if !ordered(self.hallway_width, 1.0, 4.0) {
            return bad("house.hallway_width", "need 1 <= min <= max <= 4 m".into());
        }
        if self.wall_height.is_nan() || self.wall_height <= 0.5 {
            return bad("house.wall_height", "must be > 0.5 m".into());
        }
        if !(0.0..=1.0).contains(&self.hallway_prob) || !(0.0..=1.0).contains(&self.extra_door_prob)
        {
            return bad(
                "house.hallway_prob",
                "probabilities must be in [0, 1]".into(),
            );
        }
        if !(self.clearance_radius > 0.0 && self.clearance_radius < 0.5) {
            return bad("house.clearance_radius", "must be in (0, 0.5) m".into());
        }
        Ok(())
    }
}
