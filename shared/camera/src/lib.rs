//! Camera geometry and simulated camera frames for pushq: `CameraModel` maps plane millimetres to
//! image pixels and back; `Renderer` draws the tool and balls into a caller's Grey8 buffer (for the sim), through a
//! flat or a realistic camera model (`RenderConfig`).

mod fit;
mod model;
mod optics;
mod render;

pub use fit::{
    Correspondence, Fit, FitError, fit_homography, read_reference_points, write_calibration,
};
pub use model::{CalibrationError, CameraModel, Projection};
pub use render::{
    CameraConfigError, Disc, FrameLayout, Grey, RenderConfig, RenderError, Renderer, Scene,
};
