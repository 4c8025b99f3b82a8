//! The firmware under QEMU against the host core: a small image-encoder model is built into the
//! Cortex-M firmware (`firmware/qemu` over the runtime `firmware/runtime`), run on mps2-an500
//! (Cortex-M7) and mps2-an386 (Cortex-M4) with `-icount shift=0`, and its f32 outputs compared
//! with the host's; the same model quantized (`crossway_quantize::quantize_model`) runs the
//! core's `Policy` over its int8 U-Net and must match the host's `Policy` bit for bit. The
//! Armv8-M build runs on mps2-an505 (Cortex-M33) the same way, with a board's boot self-check.
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` and `thumbv8m.main-none-eabihf`
//! targets (`.ci/run` installs them); without them the test fails, it is not skipped.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crossway_core::config::{EncoderConfig, PolicyConfig, UnetConfig};
use crossway_core::model_file::Model;
use crossway_core::policy::{Observation, Policy};
use crossway_firmware_sim::parts::{Arch, Machine};
use crossway_firmware_sim::{
    build, check_fits, model_facts, run, BuildOptions, Part, Precision, Report,
};

/// A small model with an image encoder: 24x24 frames cropped to 20, a two-stage plain trunk,
/// U-Net down_dims [16, 32], horizon 8.
fn small_model() -> PathBuf {
    let (unet, encoder) = preset_configs(
        "edge",
        24,
        &[
            "model.crop_size=20",
            "model.trunk_widths=[16, 16]",
            "model.trunk_strides=[2, 2]",
            "model.keypoints=8",
            "model.feature_dim=12",
            "model.horizon=8",
            // The trainer checks the executed actions fit the horizon; the firmware only samples.
            "model.n_action_steps=7",
            "model.down_dims=[16, 32]",
            "model.kernel_size=3",
            "model.step_embed_dim=16",
        ],
    );
    let bytes =
        crossway_firmware_sim::synthetic_model(&unet, &encoder, &PolicyConfig::default(), 11)
            .unwrap();
    write_model("small.crwy", &bytes)
}

/// The U-Net and encoder of a trainer preset with `overrides`, for Push-T's 2-D actions and
/// agent position and frames of side `frame`.
fn preset_configs(preset: &str, frame: usize, overrides: &[&str]) -> (UnetConfig, EncoderConfig) {
    let mut o = vec![format!("preset={preset:?}")];
    o.extend(overrides.iter().map(|s| s.to_string()));
    let cfg = crossway_train::train::Config::load(None, &o).unwrap();
    cfg.core_configs(2, 2, frame).unwrap()
}

/// Writes `bytes` to the tests' model directory unless it already holds them (keeps the mtime,
/// so the firmware is not rebuilt).
fn write_model(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("firmware");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    if std::fs::read(&path).ok().as_deref() != Some(bytes) {
        write_atomic(&path, bytes);
    }
    path
}

/// Tests run in parallel and read the same model files: each is written through a temporary
/// name unique to the call, then renamed, so none is ever seen half-written.
fn write_atomic(path: &Path, bytes: &[u8]) {
    crossway_host_common::files::write_atomic(path, bytes).unwrap();
}

/// The int8 model of the f32 model at `f32_path` (`quantize_model`), calibrated on the
/// conditions (`Policy::encode`) of `n` synthetic observations other than the firmware's test
/// inputs (those are the runner's first ones, noise seeds 0, 1, ...).
fn quantized(f32_path: &Path, name: &str, n: usize) -> PathBuf {
    quantize_with(f32_path, name, n, false)
}

/// As [`quantized`], with the encoder in int8 too (`quantize_policy`, calibrated on the same
/// observations' frames).
fn quantized_with_int8_encoder(f32_path: &Path, name: &str, n: usize) -> PathBuf {
    quantize_with(f32_path, name, n, true)
}

fn quantize_with(f32_path: &Path, name: &str, n: usize, encoder: bool) -> PathBuf {
    let bytes = std::fs::read(f32_path).unwrap();
    let model = Model::parse(&bytes).unwrap();
    let policy = Policy::new(&model).unwrap();
    let low_dim = policy.encoder().config().low_dim as usize;
    let obs = crossway_firmware_sim::inputs::synthetic(
        policy.n_obs(),
        policy.frame_len(),
        low_dim,
        n + 4,
    );
    if encoder {
        let windows: Vec<crossway_quantize::Window> = obs[4..]
            .iter()
            .map(|o| crossway_quantize::Window {
                frames: o.frames.clone(),
                low_dim: o.low_dim.clone(),
            })
            .collect();
        let q = crossway_quantize::quantize_policy(&bytes, &windows).unwrap();
        return write_model(name, &q);
    }
    let mut scratch = crossway_host_common::owned::ScratchBuf::new(policy.scratch_len());
    let conds: Vec<Vec<f32>> = obs[4..]
        .iter()
        .map(|o| {
            let mut c = vec![0.0; policy.cond_len()];
            policy
                .encode(
                    &Observation {
                        frames: &o.frames,
                        low_dim: &o.low_dim,
                    },
                    &mut c,
                    scratch.get(),
                )
                .unwrap();
            c
        })
        .collect();
    let q = crossway_quantize::quantize_model(&bytes, &conds).unwrap();
    write_model(name, &q)
}

fn require_qemu() {
    let ok = Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    assert!(
        ok,
        "qemu-system-arm is not installed: install it (apt-get install -y qemu-system-arm; \
         .ci/run does) to run the firmware tests"
    );
}

#[test]
fn firmware_matches_host_on_both_machines() {
    require_qemu();
    let mut opts = BuildOptions::new(small_model());
    opts.inputs = 2;
    opts.steps = 3;
    let fw = build(&opts).unwrap_or_else(|e| panic!("{e:#}"));
    // The embedded model, padded to its 16-byte alignment.
    let model = fw.sizes.model as usize;
    assert!(model >= fw.facts.file_len && model < fw.facts.file_len + 16);
    assert!(fw.sizes.test_inputs > 0);
    assert!(fw.sizes.flash_code() > 0 && fw.sizes.static_ram() >= fw.sizes.scratch);
    for machine in fw.options.arch.machines() {
        let report = run(&fw, machine, Duration::from_secs(300), None, 1.0)
            .unwrap_or_else(|e| panic!("{}: {e:#}", machine.name()));
        let table = report.table();
        println!("{table}");
        let raw = &report.output.raw;
        for line in [
            "CROSSWAY-FW 1",
            "calib loop_instructions=",
            "meas 0 encode=",
            "meas 1 encode=",
            "out 0 ",
            "out 1 ",
            "mem stack_used=",
            "done",
        ] {
            assert!(
                raw.contains(line),
                "{}: no {line:?} in\n{raw}",
                machine.name()
            );
        }
        assert!(
            report.parity_ok(),
            "{}: parity {} > {}",
            machine.name(),
            report.max_abs_diff,
            crossway_firmware_sim::PARITY_BOUND
        );
        // Under -icount shift=0 the 25 MHz SysTick ticks once per 40 instructions.
        let ipt = report.instructions_per_tick();
        assert_eq!(machine.instructions_per_tick(), 40.0);
        assert!(
            (ipt - 40.0).abs() < 0.1,
            "{}: {ipt} instructions per tick",
            machine.name()
        );
        assert_eq!(report.output.ticks.len(), 2);
        for t in &report.output.ticks {
            let e = t.encode.expect("the f32 firmware times the encoder");
            assert!(e > 0 && t.act > e && t.steps_rest_n == 2);
        }
        assert!(report.output.stack_used > 0);
        assert!(report.output.stack_used < report.output.stack_total);
        for row in [
            "encoder (Policy::encode",
            "U-Net step",
            "action chunk",
            "stack high-water",
        ] {
            assert!(table.contains(row), "no {row:?} in the table");
        }
    }
}

/// Checks an int8 run: bit-exact parity with the host's `Policy`, the protocol, the memory
/// figures.
fn check_int8(report: &Report, steps: u32) {
    let name = report.machine.name();
    let raw = &report.output.raw;
    assert!(raw.contains("precision=int8"), "{name}: {raw}");
    assert!(raw.contains("meas 0 encode="), "{name}: {raw}");
    // The Arm assembly was checked against its portable twin at boot.
    assert_eq!(report.output.dsp_selftest, Some(1000), "{name}: {raw}");
    assert!(
        report.bit_identical && report.parity_ok(),
        "{name}: int8 firmware vs host Policy differ (max |diff| {})",
        report.max_abs_diff
    );
    let (ipt, nominal) = (
        report.instructions_per_tick(),
        report.machine.instructions_per_tick(),
    );
    assert!(
        (ipt - nominal).abs() < 0.1,
        "{name}: {ipt} instructions per tick, {nominal} nominal"
    );
    for t in &report.output.ticks {
        let e = t.encode.expect("the int8 firmware times the encoder");
        assert!(e > 0 && t.act > e && t.steps_rest_n == u64::from(steps) - 1);
    }
    assert!(report.encoder_instructions() > 0.0);
    let s = &report.firmware.sizes;
    assert!(s.scratch_f32 > 0 && s.scratch_i8 > 0 && s.scratch_i32 > 0);
    assert_eq!(s.scratch, s.scratch_f32 + s.scratch_i8 + s.scratch_i32);
    assert!(s.static_ram() >= s.scratch);
    assert!(report.output.stack_used > 0 && report.output.stack_used < report.output.stack_total);
    let table = report.table();
    for row in [
        "precision int8",
        "Policy::act",
        "RAM: scratch i8",
        "RAM: scratch i32",
        "parity   firmware int8 vs host int8",
        "accuracy int8",
    ] {
        assert!(table.contains(row), "no {row:?} in the table\n{table}");
    }
}

/// f32 vs int8 instructions of the same model on the same machine, and their ratio.
fn print_comparison(r32: &Report, r8: &Report) {
    let (fw32, fw8) = (&r32.firmware, &r8.firmware);
    println!(
        "{}: instructions f32 / int8: encoder {:.0} / {:.0} (f32 derived as int8 is: {:.0}), \
         U-Net step {:.0} / {:.0} = {:.2}x, action chunk {:.0} / {:.0} = {:.2}x; \
         MACs per instruction, U-Net step: {:.3} / {:.3}",
        r8.machine.name(),
        r32.encoder_instructions(),
        r8.encoder_instructions(),
        r32.encoder_instructions_derived(),
        r32.unet_step_instructions(),
        r8.unet_step_instructions(),
        r32.unet_step_instructions() / r8.unet_step_instructions(),
        r32.chunk_instructions(),
        r8.chunk_instructions(),
        r32.chunk_instructions() / r8.chunk_instructions(),
        fw32.facts.unet_macs as f64 / r32.unet_step_instructions(),
        fw8.facts.unet_macs as f64 / r8.unet_step_instructions(),
    );
}

#[test]
fn int8_firmware_is_bit_exact_on_both_machines() {
    require_qemu();
    let f32_path = small_model();
    let int8_path = quantized(&f32_path, "small_int8.crwy", 8);
    let mut opts = BuildOptions::new(&int8_path);
    opts.inputs = 2;
    opts.steps = 3;
    opts.f32_reference = Some(f32_path.clone());
    let fw8 = build(&opts).unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(fw8.facts.precision, Precision::Int8);
    // The f32 firmware of the same model and inputs, for the instruction ratio.
    let mut opts32 = BuildOptions::new(&f32_path);
    opts32.inputs = 2;
    opts32.steps = 3;
    let fw32 = build(&opts32).unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(fw32.facts.precision, Precision::F32);
    assert_eq!(fw32.test_inputs, fw8.test_inputs);
    for machine in fw8.options.arch.machines() {
        let r8 = run(&fw8, machine, Duration::from_secs(300), None, 1.0)
            .unwrap_or_else(|e| panic!("{}: {e:#}", machine.name()));
        println!("{}", r8.table());
        check_int8(&r8, opts.steps);
        let r32 = run(&fw32, machine, Duration::from_secs(300), None, 1.0)
            .unwrap_or_else(|e| panic!("{}: {e:#}", machine.name()));
        assert!(r32.parity_ok());
        let acc = r8.accuracy.as_ref().expect("an f32 reference was given");
        assert_eq!(acc.values, 2 * fw8.facts.action_len);
        assert!(
            acc.max_abs.is_finite() && acc.mean_abs < 0.2,
            "{}: int8 vs f32 max {} mean {}",
            machine.name(),
            acc.max_abs,
            acc.mean_abs
        );
        println!(
            "{}: int8 vs f32 (normalized actions, {} values): max |diff| {:.5}, mean |diff| {:.5}",
            machine.name(),
            acc.values,
            acc.max_abs,
            acc.mean_abs
        );
        print_comparison(&r32, &r8);
        println!(
            "{}: flash model f32 / int8 {} / {}, code {} / {}; RAM static {} / {}, scratch {} / {} \
             (int8: f32 {} + i8 {} + i32 {}), stack {} / {}",
            machine.name(),
            fw32.sizes.model,
            fw8.sizes.model,
            fw32.sizes.flash_code(),
            fw8.sizes.flash_code(),
            fw32.sizes.static_ram(),
            fw8.sizes.static_ram(),
            fw32.sizes.scratch,
            fw8.sizes.scratch,
            fw8.sizes.scratch_f32,
            fw8.sizes.scratch_i8,
            fw8.sizes.scratch_i32,
            r32.output.stack_used,
            r8.output.stack_used
        );
    }
}

/// The small model with its encoder in int8 too (`quantize_policy`): the same firmware path
/// (the core's `Policy` over an int8 U-Net), bit-exact with the host.
#[test]
fn int8_encoder_firmware_is_bit_exact_on_both_machines() {
    require_qemu();
    let f32_path = small_model();
    let int8_path = quantized_with_int8_encoder(&f32_path, "small_int8_enc.crwy", 8);
    let mut opts = BuildOptions::new(&int8_path);
    opts.inputs = 2;
    opts.steps = 3;
    opts.f32_reference = Some(f32_path.clone());
    let fw8 = build(&opts).unwrap_or_else(|e| panic!("{e:#}"));
    let mut opts32 = BuildOptions::new(&f32_path);
    opts32.inputs = 2;
    opts32.steps = 3;
    let fw32 = build(&opts32).unwrap_or_else(|e| panic!("{e:#}"));
    for machine in fw8.options.arch.machines() {
        let r8 = run(&fw8, machine, Duration::from_secs(300), None, 1.0)
            .unwrap_or_else(|e| panic!("{}: {e:#}", machine.name()));
        println!("{}", r8.table());
        check_int8(&r8, opts.steps);
        let r32 = run(&fw32, machine, Duration::from_secs(300), None, 1.0)
            .unwrap_or_else(|e| panic!("{}: {e:#}", machine.name()));
        let acc = r8.accuracy.as_ref().expect("an f32 reference was given");
        assert!(acc.max_abs.is_finite() && acc.mean_abs < 0.2, "{acc:?}");
        print_comparison(&r32, &r8);
    }
}

/// The Armv8-M mainline build (`thumbv8m.main-none-eabihf`, `target-cpu=cortex-m33`, so the
/// DSP extension and the core's SMLAD/SXTB16 kernels) on mps2-an505 (Cortex-M33): the f32
/// model within the parity bound, the int8 one (encoder too) bit for bit, and a board's boot
/// self-check (the test observation's actions, computed by the host core at build time).
#[test]
fn armv8m_firmware_is_bit_exact_on_the_cortex_m33() {
    require_qemu();
    let f32_path = small_model();
    let int8_path = quantized_with_int8_encoder(&f32_path, "small_int8_enc_m33.crwy", 8);
    for (path, self_check) in [(&f32_path, false), (&int8_path, true)] {
        let mut opts = BuildOptions::new(path);
        opts.arch = Arch::Armv8mMain;
        opts.part = Part::by_name("rp2350").unwrap();
        opts.inputs = 2;
        opts.steps = 3;
        opts.self_check = self_check;
        opts.f32_reference = self_check.then(|| f32_path.clone());
        let fw = build(&opts).unwrap_or_else(|e| panic!("{e:#}"));
        let machines: Vec<Machine> = fw.options.arch.machines().collect();
        assert_eq!(machines, [Machine::Mps2An505]);
        // An Armv7E-M machine refuses this build.
        let e = run(&fw, Machine::Mps2An500, Duration::from_secs(60), None, 1.0).unwrap_err();
        assert!(e.to_string().contains("thumbv8m.main-none-eabihf"), "{e}");
        let report = run(&fw, Machine::Mps2An505, Duration::from_secs(300), None, 1.0)
            .unwrap_or_else(|e| panic!("{e:#}"));
        println!("{}", report.table());
        // Under -icount shift=0 the AN505's 20 MHz SysTick ticks once per 50 instructions.
        assert!((report.instructions_per_tick() - 50.0).abs() < 0.1);
        assert_eq!(report.output.dsp_selftest, Some(1000));
        match fw.facts.precision {
            Precision::F32 => assert!(report.parity_ok(), "{}", report.max_abs_diff),
            Precision::Int8 => {
                check_int8(&report, opts.steps);
                let n = fw.facts.action_len as u64;
                assert_eq!(report.output.self_check, Some(n));
                assert!(report.table().contains("boot self-check"));
            }
        }
    }
}

/// The Armv8.1-M build (`target-cpu=cortex-m55`: the same triple, its own target directory) on
/// mps3-an547 (Cortex-M55): code in the ITCM, the model in the board's SRAM, data in the DTCM;
/// the int8 model (encoder too) bit for bit with the host, and a board's boot self-check. The
/// kernels are the DSP ones (Helium kernels are not written yet).
#[test]
fn armv81m_firmware_is_bit_exact_on_the_cortex_m55() {
    require_qemu();
    let f32_path = small_model();
    let int8_path = quantized_with_int8_encoder(&f32_path, "small_int8_enc_m55.crwy", 8);
    let mut opts = BuildOptions::new(&int8_path);
    opts.arch = Arch::Armv81mMain;
    opts.part = Part::by_name("mps3-an547").unwrap();
    opts.inputs = 2;
    opts.steps = 3;
    opts.self_check = true;
    opts.f32_reference = Some(f32_path.clone());
    let fw = build(&opts).unwrap_or_else(|e| panic!("{e:#}"));
    let machines: Vec<Machine> = fw.options.arch.machines().collect();
    assert_eq!(machines, [Machine::Mps3An547]);
    let report = run(&fw, Machine::Mps3An547, Duration::from_secs(300), None, 1.0)
        .unwrap_or_else(|e| panic!("{e:#}"));
    println!("{}", report.table());
    // Under -icount shift=0 the AN547's 32 MHz SysTick ticks once per 31.25 instructions.
    assert!((report.instructions_per_tick() - 31.25).abs() < 0.1);
    check_int8(&report, opts.steps);
    assert_eq!(report.output.self_check, Some(fw.facts.action_len as u64));
}

#[test]
fn a_model_too_large_for_the_part_is_refused() {
    let path = small_model();
    let bytes = std::fs::read(&path).unwrap();
    let facts = model_facts(&Model::parse(&bytes).unwrap()).unwrap();
    let tiny = Part {
        name: "tiny",
        flash: 16 * 1024,
        ..Part::default()
    };
    let err = check_fits(&facts, 100, &tiny).unwrap_err().to_string();
    assert!(
        err.contains("tiny") && err.contains("FLASH") && err.contains(&facts.file_len.to_string()),
        "{err}"
    );
}

#[test]
fn a_linker_overflow_is_explained() {
    // Room for the model and inputs but not the code: the linker's overflow, rephrased.
    let path = small_model();
    let bytes = std::fs::read(&path).unwrap();
    let mut opts = BuildOptions::new(path);
    opts.inputs = 1;
    opts.steps = 2;
    opts.part = Part {
        name: "cramped",
        flash: bytes.len() + 4096,
        ..Part::default()
    };
    let err = format!("{:#}", build(&opts).unwrap_err());
    println!("{err}");
    assert!(
        err.contains("does not fit the cramped") && err.contains("FLASH"),
        "{err}"
    );
}

/// An edge-sized policy (the `edge` preset's image encoder, 96x96 frames cropped to 84, and a
/// two-level U-Net 32/64 so that the f32 model fits the STM32H743's 2 MiB), in f32 and
/// quantized to int8: the figures quoted in `firmware-sim/README.md`. Slower (about a billion
/// instructions per run), so not run by default:
/// `cargo test --release -p crossway-tests --test firmware -- --ignored --nocapture`.
#[test]
#[ignore]
fn edge_sized_model_on_both_machines() {
    require_qemu();
    let (unet, encoder) = preset_configs("edge", 96, &["model.down_dims=[32, 64]"]);
    let bytes =
        crossway_firmware_sim::synthetic_model(&unet, &encoder, &PolicyConfig::default(), 5)
            .unwrap();
    let path = write_model("edge_small.crwy", &bytes);
    let int8_path = quantized(&path, "edge_small_int8.crwy", 4);
    let mut opts = BuildOptions::new(&path);
    opts.inputs = 1;
    opts.steps = 10;
    let fw = build(&opts).unwrap_or_else(|e| panic!("{e:#}"));
    let mut opts8 = BuildOptions::new(&int8_path);
    opts8.inputs = 1;
    opts8.steps = 10;
    opts8.f32_reference = Some(path.clone());
    let fw8 = build(&opts8).unwrap_or_else(|e| panic!("{e:#}"));
    for machine in fw.options.arch.machines() {
        let report = run(&fw, machine, Duration::from_secs(600), None, 1.0)
            .unwrap_or_else(|e| panic!("{}: {e:#}", machine.name()));
        println!("{}", report.table());
        assert!(report.parity_ok());
        let r8 = run(&fw8, machine, Duration::from_secs(600), None, 1.0)
            .unwrap_or_else(|e| panic!("{}: {e:#}", machine.name()));
        println!("{}", r8.table());
        check_int8(&r8, opts8.steps);
        print_comparison(&report, &r8);
    }
}

/// The `edge` preset (its encoder as above, U-Net 32/64/128, k5, horizon 16, step embedding 64)
/// with random weights, quantized: 5.5 MB in f32 (does not fit), about 1.9 MB with an int8
/// U-Net, run on the STM32H743's 2 MiB: the int8 figures quoted in `firmware-sim/README.md`.
/// The f32 policy runs on the host only, for the int8-vs-f32 error. Not run by default:
/// `cargo test --release -p crossway-tests --test firmware -- --ignored --nocapture`.
#[test]
#[ignore]
fn edge_preset_int8_on_both_machines() {
    require_qemu();
    let (unet, encoder) = preset_configs("edge", 96, &[]);
    let bytes =
        crossway_firmware_sim::synthetic_model(&unet, &encoder, &PolicyConfig::default(), 7)
            .unwrap();
    let f32_path = write_model("edge.crwy", &bytes);
    // The U-Net in int8, then the encoder too.
    for int8_path in [
        quantized(&f32_path, "edge_int8.crwy", 4),
        quantized_with_int8_encoder(&f32_path, "edge_int8_enc.crwy", 4),
    ] {
        let mut opts = BuildOptions::new(&int8_path);
        opts.inputs = 1;
        opts.steps = 10;
        opts.f32_reference = Some(f32_path.clone());
        let fw = build(&opts).unwrap_or_else(|e| panic!("{e:#}"));
        for machine in fw.options.arch.machines() {
            let report = run(&fw, machine, Duration::from_secs(600), None, 1.0)
                .unwrap_or_else(|e| panic!("{}: {e:#}", machine.name()));
            println!("{}", report.table());
            check_int8(&report, opts.steps);
        }
    }
}
