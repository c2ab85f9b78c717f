// Shared build script of every crate that links libtorch (included by their build.rs).
//
// torch-sys tells crates that depend on it directly where libtorch's libraries are
// (DEP_TCH_LIBTORCH_LIB). We bake that folder into the binaries' rpath so that they run with no
// LD_LIBRARY_PATH, and link libtorch with --no-as-needed so that libtorch_cuda (which nothing
// references by symbol) is kept and CUDA is found at run time on machines with a GPU.
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg=-ltorch");
    }
}
