//! `cfg(ceusp_arm_dsp)` on Armv7E-M targets (Cortex-M4/M7), whose DSP extension the
//! table scan's kernel uses: Rust's `target_feature = "dsp"` cfg is unstable, so stable
//! builds never see it.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(ceusp_arm_dsp)");
    println!("cargo::rerun-if-changed=build.rs");
    let target = std::env::var("TARGET").unwrap_or_default();
    let features = std::env::var("CARGO_CFG_TARGET_FEATURE").unwrap_or_default();
    let dsp = target.starts_with("thumbv7em-") || features.split(',').any(|f| f == "dsp");
    if std::env::var("CARGO_CFG_TARGET_ARCH").as_deref() == Ok("arm") && dsp {
        println!("cargo::rustc-cfg=ceusp_arm_dsp");
    }
}
