//! The zenoh bus of a rally run: how sessions are opened (peer mode, explicit endpoints)
//! and the keys under `rally/<run>/` that learner and actors use.
