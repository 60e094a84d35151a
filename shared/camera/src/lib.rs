//! Camera geometry and simulated camera frames for pushq: `CameraModel` maps plane millimetres to
//! image pixels and back; `Renderer` draws the tool and balls into a caller's Grey8 buffer (for the sim).

mod model;
mod render;

pub use model::{CalibrationError, CameraModel, Projection};
pub use render::{Disc, FrameLayout, Grey, RenderConfig, RenderError, Renderer, Scene};
