//! Physical units used across pushq, so that a length is never a bare `f64`.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A length on the glass slide.
#[derive(Clone, Copy, Debug, Default, PartialEq, PartialOrd, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Millimetres(pub f64);

impl Millimetres {
    pub const fn get(self) -> f64 {
        self.0
    }
}

impl fmt::Display for Millimetres {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} mm", self.0)
    }
}
