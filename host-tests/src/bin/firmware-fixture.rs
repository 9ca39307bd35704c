//! Writes the firmware's table fixture: `OUT/table.bin` and a corrupt copy
//! `OUT/table-corrupt.bin` (one code bit flipped: the CRC check must catch it).
//!
//! `cargo run -p host-tests --bin firmware-fixture -- OUT`

fn main() -> std::io::Result<()> {
    let out = std::path::PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "target/firmware-fixture".into()),
    );
    std::fs::create_dir_all(&out)?;
    let image = host_tests::firmware::table_image();
    std::fs::write(out.join("table.bin"), &image)?;
    let mut corrupt = image.clone();
    corrupt[ceusp_edge::table::format::HEADER_LEN + 100] ^= 0x01;
    std::fs::write(out.join("table-corrupt.bin"), &corrupt)?;
    println!(
        "wrote {} ({} bytes) and table-corrupt.bin",
        out.join("table.bin").display(),
        image.len()
    );
    Ok(())
}
