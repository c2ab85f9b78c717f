//! The learner service: holds the shared network and RMSProp state, applies gradients from
//! all actors as they arrive, publishes versioned weights and status, checkpoints.
