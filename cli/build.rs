//! Lets the `rally` binary find libtorch by itself; see scripts/torch-rpath.rs.
include!("../scripts/torch-rpath.rs");
