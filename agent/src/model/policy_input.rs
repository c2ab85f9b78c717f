//! What the policy sees at one step (the network's input, built by the actor from a game frame).

use crate::actions::Action;

/// What the policy sees at one step: the camera image, the speed and the previous action.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyInput {
    /// RGB8, height x width x 3, top row first.
    pub image: Vec<u8>,
    /// The car's speed, m/s.
    pub speed_mps: f32,
    /// The action taken at the previous step; `None` at the start of an episode.
    pub prev_action: Option<Action>,
}
