//! The learning core shared by learner and actors: networks, control classes, rewards, the A3C
//! loss, RMSProp, weight/gradient codecs and checkpoints, on libtorch through tch.
