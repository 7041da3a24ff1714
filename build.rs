//! Generates include/shapemend.h from the C API in src/ffi with cbindgen, and gives the shared
//! library its SONAME. The header is committed; CI regenerates it and fails when it differs.

use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-changed=src/ffi");
    println!("cargo:rerun-if-changed=cbindgen.toml");
    println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,libshapemend.so.0");

    let crate_dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let config = match cbindgen::Config::from_file(crate_dir.join("cbindgen.toml")) {
        Ok(config) => config,
        Err(e) => {
            println!("cargo:warning=cbindgen.toml: {e}");
            return;
        }
    };
    // Only src/ffi is parsed, so the header holds the C API and nothing else of the crate.
    match cbindgen::Builder::new()
        .with_src(crate_dir.join("src/ffi/mod.rs"))
        .with_config(config)
        .generate()
    {
        // write_to_file leaves the file untouched when the content is unchanged.
        Ok(bindings) => {
            bindings.write_to_file(crate_dir.join("include/shapemend.h"));
        }
        Err(e) => println!("cargo:warning=cbindgen could not generate the header: {e}"),
    }
}
