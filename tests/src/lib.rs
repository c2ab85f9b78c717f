//! End-to-end tests of rally: real processes, real TCP, real zenoh sessions.
//! Helpers to find the built binary and wait for things; the tests live in tests/.
