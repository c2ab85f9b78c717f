//! Car controls and the paper's 32 control classes: the `rally-controls` crate, re-exported so
//! that the game's users find them here too.

pub use rally_controls::*;
