//! The eight magnet moves of the paper: four along the axes and four diagonals.

use nalgebra::Vector2;
use std::fmt;

/// One magnet move. Plane coordinates follow the camera image: `x` grows to the
/// right, `y` grows downwards, so `North` moves towards the top of the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Action {
    East = 0,
    NorthEast = 1,
    North = 2,
    NorthWest = 3,
    West = 4,
    SouthWest = 5,
    South = 6,
    SouthEast = 7,
}

impl Action {
    /// Number of actions, the width of a Q table row.
    pub const COUNT: usize = 8;

    pub const ALL: [Action; Self::COUNT] = [
        Action::East,
        Action::NorthEast,
        Action::North,
        Action::NorthWest,
        Action::West,
        Action::SouthWest,
        Action::South,
        Action::SouthEast,
    ];

    pub const fn index(self) -> usize {
        self as usize
    }

    /// The action with this table column, if any.
    pub fn from_index(i: usize) -> Option<Action> {
        Self::ALL.get(i).copied()
    }

    /// Per-axis direction in {-1, 0, 1}. A diagonal drives both motors at once, as on
    /// an XY table, so it moves one step along each axis.
    pub fn direction(self) -> Vector2<f64> {
        let (x, y) = match self {
            Action::East => (1.0, 0.0),
            Action::NorthEast => (1.0, -1.0),
            Action::North => (0.0, -1.0),
            Action::NorthWest => (-1.0, -1.0),
            Action::West => (-1.0, 0.0),
            Action::SouthWest => (-1.0, 1.0),
            Action::South => (0.0, 1.0),
            Action::SouthEast => (1.0, 1.0),
        };
        Vector2::new(x, y)
    }

    pub const fn name(self) -> &'static str {
        match self {
            Action::East => "E",
            Action::NorthEast => "NE",
            Action::North => "N",
            Action::NorthWest => "NW",
            Action::West => "W",
            Action::SouthWest => "SW",
            Action::South => "S",
            Action::SouthEast => "SE",
        }
    }
}

impl fmt::Display for Action {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}
