//! Sets `crossway_dsp` on targets with the Armv7E-M DSP extension, where `nn::int8::dsp` uses
//! SMLAD/SXTB16 (stable Rust offers no `target_feature = "dsp"` cfg).
fn main() {
    println!("cargo::rustc-check-cfg=cfg(crossway_dsp)");
    println!("cargo::rerun-if-changed=build.rs");
    let target = std::env::var("TARGET").unwrap_or_default();
    if target.starts_with("thumbv7em") {
        println!("cargo::rustc-cfg=crossway_dsp");
    }
}
