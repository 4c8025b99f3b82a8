//! Sets `crossway_dsp` on targets with the Arm DSP extension, where `nn::int8::dsp` uses
//! SMLAD/SXTB16: every Armv7E-M, and Armv8-M mainline where the CPU has it (the Cortex-M33,
//! `-C target-cpu=cortex-m33` or `-C target-feature=+dsp`). Stable Rust offers no
//! `target_feature = "dsp"` cfg and prints no Arm features to build scripts, so this reads the
//! target's rustflags (`CARGO_ENCODED_RUSTFLAGS`).
fn main() {
    println!("cargo::rustc-check-cfg=cfg(crossway_dsp)");
    println!("cargo::rerun-if-changed=build.rs");
    let target = std::env::var("TARGET").unwrap_or_default();
    println!("cargo::rerun-if-env-changed=CARGO_ENCODED_RUSTFLAGS");
    let flags = std::env::var("CARGO_ENCODED_RUSTFLAGS").unwrap_or_default();
    let dsp = armv8m_dsp(flags.split('\x1f'));
    if target.starts_with("thumbv7em") || (target.starts_with("thumbv8m.main") && dsp) {
        println!("cargo::rustc-cfg=crossway_dsp");
    }
}

/// Whether the rustflags give an Armv8-M mainline CPU with the DSP extension: a `target-cpu`
/// that has it, or `+dsp` among the target features (the last mention wins, as in LLVM).
fn armv8m_dsp<'a>(flags: impl Iterator<Item = &'a str>) -> bool {
    let (mut cpu, mut feature) = (false, None);
    let mut flags = flags.peekable();
    while let Some(f) = flags.next() {
        // `-C x=y`, `-Cx=y` or `--codegen x=y`.
        let arg = match f {
            "-C" | "--codegen" => flags.next().unwrap_or(""),
            _ => f.strip_prefix("-C").unwrap_or(""),
        };
        if let Some(c) = arg.strip_prefix("target-cpu=") {
            cpu = matches!(
                c,
                "cortex-m33" | "cortex-m35p" | "cortex-m55" | "cortex-m85"
            );
        } else if let Some(list) = arg.strip_prefix("target-feature=") {
            for x in list.split(',') {
                match x {
                    "+dsp" => feature = Some(true),
                    "-dsp" => feature = Some(false),
                    _ => {}
                }
            }
        }
    }
    feature.unwrap_or(cpu)
}
