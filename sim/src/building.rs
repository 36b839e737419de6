//! The scene's static boxes: buildings and, with `roadside_clutter_per_100m`, the objects
//! beside the roads (`clutter.rs`). Its own module so that the map and the clutter both use it.

use glam::Vec2;

/// An axis-aligned block standing on the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Building {
    pub center: Vec2,
    pub half: Vec2,
    pub height_m: f32,
}
