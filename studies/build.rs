//! Lets the test and bench binaries find libtorch by themselves; see scripts/torch-rpath.rs.
include!("../scripts/torch-rpath.rs");
