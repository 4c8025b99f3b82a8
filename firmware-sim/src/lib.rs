//! `crossway-firmware-sim`: builds the Cortex-M firmware in `firmware/` around a model file and
//! test inputs, runs it under `qemu-system-arm` (`-icount shift=0`, semihosting), runs the same
//! inputs through the host core, and reports parity, instructions and memory.
//!
//! Both model formats run the core's `Policy`: an f32 model with parity with the host within
//! [`PARITY_BOUND`], an int8 one (`unet_weights = Int8`) bit for bit with the host's `Policy`
//! (given the f32 model it was quantized from, the int8-vs-f32 action error is reported too).
//!
//! Instruction counts come from QEMU's icount (one instruction = 1 ns of virtual time; the mps2
//! SysTick counts the 25 MHz core clock, one tick per 40 instructions): they are instructions
//! retired, not cycles. Milliseconds are an estimate at a stated clock and CPI.

pub mod boards;
pub mod inputs;
pub mod parts;

mod elf;
mod firmware;
mod host;
mod output;
mod qemu;
mod report;
mod synthetic;

use std::time::Duration;

use anyhow::{bail, Result};

pub use inputs::{Precision, TestInput};
pub use parts::{Arch, Machine, Part};

pub use elf::{elf_sizes, Sizes};
pub use firmware::{
    build, check_fits, ensure_target, ensure_target_triple, model_facts, BuildOptions, Firmware,
    ModelFacts, ScratchLen,
};
pub use host::{host_outputs, int8_accuracy, Accuracy};
pub use output::{parse_output, FirmwareOutput, InputTicks, OpTicks, Profile};
pub use qemu::run_qemu;
pub use report::Report;
pub use synthetic::synthetic_model;

/// The f32 parity bound between firmware and host outputs (the int8 path must be bit-identical).
pub const PARITY_BOUND: f32 = 1e-5;
/// Stack the firmware must have left after its statics.
pub const MIN_STACK: usize = 8 * 1024;

/// Runs a built firmware on `machine` and compares it with the host core (and, for an int8
/// model with an f32 reference, reports the int8-vs-f32 error).
pub fn run(
    fw: &Firmware,
    machine: Machine,
    timeout: Duration,
    clock_mhz: Option<f64>,
    cpi: f64,
) -> Result<Report> {
    if machine.arch() != fw.options.arch {
        bail!(
            "{} ({}) runs {} firmware; this one was built for {} ({})",
            machine.name(),
            machine.cpu(),
            machine.arch().name(),
            fw.options.arch.name(),
            fw.options.arch.target()
        );
    }
    let raw = run_qemu(&fw.elf, machine, timeout)?;
    let output = parse_output(&raw)?;
    let ipt = output.calib_instructions as f64 / output.calib_ticks.max(1) as f64;
    if (ipt / machine.instructions_per_tick() - 1.0).abs() > 0.01 {
        bail!(
            "SysTick calibration on {}: {} instructions took {} ticks ({ipt:.3} per tick, \
             expected {}): is QEMU running with -icount shift=0?",
            machine.name(),
            output.calib_instructions,
            output.calib_ticks,
            machine.instructions_per_tick()
        );
    }
    if fw.options.self_check && output.self_check != Some(fw.facts.action_len as u64) {
        bail!(
            "the firmware was built with the self-check but reported {:?} checked action values, \
             expected {}\n{raw}",
            output.self_check,
            fw.facts.action_len
        );
    }
    let host = host_outputs(fw)?;
    if output.outputs.len() != host.len() {
        bail!(
            "the firmware reported {} outputs, {} inputs were embedded\n{raw}",
            output.outputs.len(),
            host.len()
        );
    }
    let mut max_abs_diff = 0.0f32;
    let mut bit_identical = true;
    for (a, b) in output.outputs.iter().zip(&host) {
        if a.len() != b.len() {
            bail!(
                "the firmware reported {} action values, expected {}",
                a.len(),
                b.len()
            );
        }
        for (x, y) in a.iter().zip(b) {
            bit_identical &= x.to_bits() == y.to_bits();
            let d = (x - y).abs();
            max_abs_diff = if d.is_nan() {
                f32::INFINITY
            } else {
                max_abs_diff.max(d)
            };
        }
    }
    let accuracy = match (&fw.facts.precision, &fw.options.f32_reference) {
        (Precision::Int8, Some(reference)) => Some(int8_accuracy(fw, &output.outputs, reference)?),
        _ => None,
    };
    Ok(Report {
        machine,
        firmware: fw.clone(),
        output,
        max_abs_diff,
        bit_identical,
        accuracy,
        clock_mhz: clock_mhz.unwrap_or(f64::from(fw.options.part.clock_mhz)),
        cpi,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crossway_core::schedule::SchedulerKind;

    #[test]
    fn parses_the_protocol() {
        let raw = "CROSSWAY-FW 1 part=stm32h743 flash=1 ram=1 precision=f32\n\
                   calib loop_instructions=20000000 ticks=500001\n\
                   meas 0 encode=10 act=100 step0=40 steps_rest=50 steps_rest_n=2\n\
                   out 0 3f800000 bf800000\n\
                   mem stack_used=1024 stack_total=4096\n\
                   done\n";
        let o = parse_output(raw).unwrap();
        assert_eq!(o.calib_ticks, 500_001);
        assert_eq!(o.ticks[0].steps_rest_n, 2);
        assert_eq!(o.ticks[0].encode, Some(10));
        assert_eq!(o.outputs, vec![vec![1.0, -1.0]]);
        assert_eq!((o.stack_used, o.stack_total), (1024, 4096));
        assert_eq!(o.dsp_selftest, None);
        assert!(o.profile.is_none());
    }

    #[test]
    fn parses_the_int8_profile_and_selftest() {
        let raw = "CROSSWAY-FW 1 part=stm32h743 flash=1 ram=1 precision=int8\n\
                   calib loop_instructions=20000000 ticks=500000\n\
                   selftest dsp cases=1000\n\
                   meas 0 encode=10 act=100 step0=40 steps_rest=50 steps_rest_n=2\n\
                   out 0 3f800000\n\
                   prof encoder total=30\n\
                   op encoder conv2d ticks=20 macs=800 calls=5\n\
                   prof unet total=12\n\
                   op unet conv_k ticks=8 macs=300 calls=3\n\
                   mem stack_used=1 stack_total=2\n\
                   done\n";
        let o = parse_output(raw).unwrap();
        assert_eq!(o.dsp_selftest, Some(1000));
        let p = o.profile.unwrap();
        assert_eq!((p.encoder_total, p.unet_total), (30, 12));
        assert_eq!(
            p.ops[1],
            OpTicks {
                part: "unet".into(),
                op: "conv_k".into(),
                ticks: 8,
                macs: 300,
                calls: 3
            }
        );
        let e = parse_output(&format!("{BANNER}op unet conv_k ticks=1\ndone\n")).unwrap_err();
        assert!(e.to_string().contains("macs"), "{e}");
        // The int8 firmware times no encoder call of its own.
        let raw = raw
            .replace("precision=f32", "precision=int8")
            .replace("encode=10 ", "");
        assert_eq!(parse_output(&raw).unwrap().ticks[0].encode, None);
    }

    const BANNER: &str = "CROSSWAY-FW 1 part=stm32h743 flash=1 ram=1 precision=f32\n";

    #[test]
    fn a_panic_or_a_missing_done_is_an_error() {
        let calib = "calib loop_instructions=2 ticks=1\n";
        let e = parse_output(&format!("{BANNER}{calib}PANIC panic: boom\n")).unwrap_err();
        assert!(e.to_string().contains("panicked"), "{e}");
        // A panic before the banner (a fault at boot) is reported as one too.
        let e = parse_output("PANIC hard fault at pc 0x00000000\n").unwrap_err();
        assert!(e.to_string().contains("panicked"), "{e}");
        let e = parse_output(&format!("{BANNER}{calib}")).unwrap_err();
        assert!(e.to_string().contains("did not finish"), "{e}");
    }

    #[test]
    fn output_of_another_protocol_version_or_without_its_banner_is_refused() {
        let rest = "calib loop_instructions=2 ticks=1\ndone\n";
        let e = parse_output(&(BANNER.replace(" 1 ", " 2 ") + rest)).unwrap_err();
        assert!(
            e.to_string().contains("protocol 2, this runner reads 1"),
            "{e}"
        );
        let e = parse_output(rest).unwrap_err();
        assert!(
            e.to_string()
                .contains("does not start with its CROSSWAY-FW line"),
            "{e}"
        );
        // QEMU's own messages may come first.
        assert!(parse_output(&format!("qemu-system-arm: note\n{BANNER}{rest}")).is_ok());
    }

    #[test]
    fn input_blob_layout() {
        let inp = TestInput {
            seed: 7,
            frames: vec![1, 2, 3],
            low_dim: vec![0.5],
        };
        let b = inputs::encode(Precision::F32, SchedulerKind::Ddim, 4, 3, 1, &[inp]).unwrap();
        assert_eq!(&b[0..4], b"CWIN");
        assert_eq!((b[4], b[5]), (1, 0));
        assert_eq!(b.len(), 32 + 8 + 4 + 4);
        assert_eq!(u64::from_le_bytes(b[32..40].try_into().unwrap()), 7);
        assert_eq!(&b[44..47], &[1, 2, 3]);
    }

    #[test]
    fn parts_and_machines_by_name() {
        assert_eq!(Part::default().name, "stm32h743");
        assert_eq!(Part::by_name("STM32F407").unwrap().ram, 128 * 1024);
        assert!(Part::by_name("z80").is_err());
        assert_eq!(Machine::by_name("mps2-an386").unwrap().cpu(), "Cortex-M4");
        assert_eq!(Machine::Mps2An500.instructions_per_tick(), 40.0);
        assert_eq!(Machine::Mps2An505.arch(), Arch::Armv8mMain);
        let v7: Vec<Machine> = Arch::Armv7em.machines().collect();
        assert_eq!(v7, [Machine::Mps2An500, Machine::Mps2An386]);
        assert_eq!(Part::by_name("rp2350").unwrap().core, "Cortex-M33");
    }
}
