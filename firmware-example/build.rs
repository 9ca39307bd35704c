//! Puts `memory.x` on the linker path and the satellite table into `OUT_DIR`.
//!
//! The table is the file named by `CEUSP_TABLE` (written by `ceusp build-table`, or by
//! `cargo run -p host-tests --bin firmware-fixture` for the QEMU test). It is checked at
//! boot, not here: a corrupt image must reach the firmware's own CRC check.
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").unwrap());
    fs::copy("memory.x", out.join("memory.x")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-env-changed=CEUSP_TABLE");

    let Some(table) = env::var_os("CEUSP_TABLE") else {
        panic!(
            "set CEUSP_TABLE to a table image, e.g.\n  \
             cargo run -p host-tests --bin firmware-fixture -- OUT_DIR && CEUSP_TABLE=OUT_DIR/table.bin cargo build --release"
        );
    };
    let table = PathBuf::from(table);
    println!("cargo:rerun-if-changed={}", table.display());
    fs::copy(&table, out.join("table.bin"))
        .unwrap_or_else(|e| panic!("cannot read CEUSP_TABLE={}: {e}", table.display()));
}
