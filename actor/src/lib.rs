//! The actor service: N workers, each with a local copy of the network and its own game,
//! that take the newest weights, drive rollouts and publish A3C gradients.
