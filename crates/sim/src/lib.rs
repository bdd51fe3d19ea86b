//! # adanav-sim: an embedded VLN-CE simulator
//!
//! A pure-Rust, CPU, deterministic stand-in for Habitat's VLN-CE task.
//!
//! Main types: [`Pose`], [`Action`], [`Episode`] / [`EpisodeFile`] (R2R-CE schema) and
//! [`GtEntry`].
#![deny(missing_docs)]

pub mod collision;
pub mod config;
pub mod dataset;
pub mod env;
pub mod episode;
pub mod error;
pub mod follower;
mod furnish;
pub mod geodesic;
pub mod hash;
pub mod house;
pub mod house_config;
pub mod housegen;
pub mod instruction;
pub mod jsonl;
pub mod map;
pub mod pose;
pub mod render;
pub mod scene;
pub mod task;

pub use episode::{
    atomic_temp_path, read_episodes, read_gt, write_atomic, write_atomic_with, write_episodes,
    write_gt, AlignedClause, Episode, EpisodeFile, GtEntry, GtFile, Id, Instruction,
};
pub use error::{Result, SimError};
pub use house::{
    ColorName, Door, Footprint, House, Landmark, LandmarkCategory, Rect, Room, RoomKind, Wall,
};
pub use pose::{heading_from_quaternion, quaternion_from_heading, Action, Pose};
