//! Sets `crossway_dsp` on targets with the Arm DSP extension, where `nn::int8::dsp` uses
//! SMLAD/SXTB16: every Armv7E-M, and Armv8-M mainline where the CPU has it (the Cortex-M33,
//! `-C target-cpu=cortex-m33` or `-C target-feature=+dsp`). Stable Rust offers no
//! `target_feature = "dsp"` cfg and prints no Arm features to build scripts, so this reads the
//! target's rustflags (`CARGO_ENCODED_RUSTFLAGS`). Where the CPU also has Helium (MVE: the
//! Cortex-M55 and M85, or `+mve`), it sets `crossway_mve` too.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(crossway_dsp)");
    println!("cargo::rustc-check-cfg=cfg(crossway_mve)");
    println!("cargo::rerun-if-changed=build.rs");
    let target = std::env::var("TARGET").unwrap_or_default();
    println!("cargo::rerun-if-env-changed=CARGO_ENCODED_RUSTFLAGS");
    let flags = std::env::var("CARGO_ENCODED_RUSTFLAGS").unwrap_or_default();
    let (dsp, mve) = armv8m_extensions(flags.split('\x1f'));
    if target.starts_with("thumbv7em") || (target.starts_with("thumbv8m.main") && dsp) {
        println!("cargo::rustc-cfg=crossway_dsp");
    }
    // Helium (MVE, Armv8.1-M): the int8 products' blocked loop (`nn::int8::dsp::mve`).
    if target.starts_with("thumbv8m.main") && dsp && mve {
        println!("cargo::rustc-cfg=crossway_mve");
    }
}

/// Whether the rustflags give an Armv8-M mainline CPU with the DSP extension, and with Helium
/// (MVE): a `target-cpu` that has them, or `+dsp` / `+mve` among the target features (the last
/// mention wins, as in LLVM).
fn armv8m_extensions<'a>(flags: impl Iterator<Item = &'a str>) -> (bool, bool) {
    let (mut cpu, mut dsp, mut mve) = ((false, false), None, None);
    let mut flags = flags.peekable();
    while let Some(f) = flags.next() {
        // `-C x=y`, `-Cx=y` or `--codegen x=y`.
        let arg = match f {
            "-C" | "--codegen" => flags.next().unwrap_or(""),
            _ => f.strip_prefix("-C").unwrap_or(""),
        };
        if let Some(c) = arg.strip_prefix("target-cpu=") {
            cpu = match c {
                "cortex-m33" | "cortex-m35p" => (true, false),
                "cortex-m55" | "cortex-m85" => (true, true),
                _ => (false, false),
            };
        } else if let Some(list) = arg.strip_prefix("target-feature=") {
            for x in list.split(',') {
                match x {
                    "+dsp" => dsp = Some(true),
                    "-dsp" => dsp = Some(false),
                    "+mve" => mve = Some(true),
                    "-mve" => mve = Some(false),
                    _ => {}
                }
            }
        }
    }
    (dsp.unwrap_or(cpu.0), mve.unwrap_or(cpu.1))
}
