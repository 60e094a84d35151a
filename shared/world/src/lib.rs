//! The physical world of Laurent & Piat's block-pushing experiment, in millimetres.
//! A magnet moved by eight actions drags a tool through a dead zone; the tool pushes
//! balls, balls push balls, and a ball that reaches an edge of the plane is put back.

mod action;
mod config;
mod rig;
mod units;
mod world;

pub use action::Action;
pub use config::{ConfigError, EdgeRule, MAX_DEAD_ZONE_STEPS, WorldConfig};
pub use rig::{MAX_GAIN_ERROR, Randomise, RigDynamics};
pub use units::Millimetres;
pub use world::{Point, StepReport, Vector, World, clamp_to_magnet_range};
