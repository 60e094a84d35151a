//! Laurent & Piat's parallel Q-learning: every ball's position relative to the tool is a
//! state of one shared table, actions are chosen on `Q(S,a) = max_i q(s_i,a)`, and each
//! step backs up every ball's own transition. Also Dyna-Q and prioritised sweeping over
//! a model of those transitions, the table files and headless training.

pub mod agent;
pub mod config;
pub mod curve;
pub mod grid;
pub mod method;
pub mod npy;
pub mod online;
pub mod policy;
pub mod reward;
pub mod table_file;
pub mod train;

pub use agent::{Agent, AgentParams, QTable, QValue};
pub use config::{Config, ConfigFileError};
pub use curve::{CurvePoint, PLATEAU_TAIL, RewardWindow, plateau};
pub use grid::{Grid, GridConfig, RelativeCell, StateIndex};
pub use method::{BallTransition, Learner, MethodConfig, ModelParams, SweepParams};
pub use online::{
    Collapse, CollapseGuard, OnlineConfig, OnlineLearner, SeenBall, Transition, Zeroing,
    ZeroingGuard, left_over_edge, positive_share,
};
pub use reward::RewardRule;
pub use table_file::{TableError, TableMeta};
pub use train::Trainer;
