include!("../scripts/torch-rpath.rs");
