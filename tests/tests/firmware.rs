//! The firmware under QEMU against the host core: a small image-encoder model is built into the
//! Cortex-M firmware (`firmware-sim/firmware`), run on mps2-an500 (Cortex-M7) and mps2-an386
//! (Cortex-M4) with `-icount shift=0`, and its f32 outputs compared with the host's.
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target (`.ci/run` installs both);
//! without them the test fails, it is not skipped.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use crossway_core::config::{EncoderConfig, ImageEncoderConfig, PolicyConfig, Trunk, UnetConfig};
use crossway_core::model_file::Model;
use crossway_firmware_sim::parts::Machine;
use crossway_firmware_sim::{build, check_fits, model_facts, run, BuildOptions, Part};

/// A small model with an image encoder: 24x24 frames cropped to 20, a two-stage plain trunk,
/// U-Net down_dims [16, 32], horizon 8.
fn small_model() -> PathBuf {
    let encoder = EncoderConfig {
        low_dim: 2,
        image: Some(ImageEncoderConfig {
            frame_size: 24,
            crop_size: 20,
            trunk: Trunk::Plain {
                widths: heapless::Vec::from_slice(&[16, 16]).unwrap(),
                strides: heapless::Vec::from_slice(&[2, 2]).unwrap(),
                kernel_size: 3,
            },
            keypoints: 8,
            feature_dim: 12,
        }),
    };
    let unet = UnetConfig {
        action_dim: 2,
        horizon: 8,
        down_dims: heapless::Vec::from_slice(&[16, 32]).unwrap(),
        kernel_size: 3,
        n_groups: 8,
        step_embed_dim: 16,
        global_cond_dim: 2 * 14,
        film_scale: true,
    };
    let bytes =
        crossway_firmware_sim::synthetic_model(&unet, &encoder, &PolicyConfig::default(), 11)
            .unwrap();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("firmware");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("small.crwy");
    if std::fs::read(&path).ok().as_deref() != Some(&bytes[..]) {
        std::fs::write(&path, &bytes).unwrap();
    }
    path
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
    for machine in Machine::ALL {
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
        assert!(
            (ipt - 40.0).abs() < 0.1,
            "{}: {ipt} instructions per tick",
            machine.name()
        );
        assert_eq!(report.output.ticks.len(), 2);
        for t in &report.output.ticks {
            assert!(t.encode > 0 && t.act > t.encode && t.steps_rest_n == 2);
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
    opts.target_dir = Some(PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("firmware-cramped"));
    let err = format!("{:#}", build(&opts).unwrap_err());
    println!("{err}");
    assert!(
        err.contains("does not fit the cramped") && err.contains("FLASH"),
        "{err}"
    );
}

/// An edge-sized policy (the `edge` preset's image encoder, 96x96 frames cropped to 84, and a
/// two-level U-Net 32/64 so that the f32 model fits the STM32H743's 2 MiB): the figures quoted in
/// `firmware-sim/README.md`. Slower (about a billion instructions per machine), so not run by
/// default: `cargo test --release -p crossway-tests --test firmware -- --ignored --nocapture`.
#[test]
#[ignore]
fn edge_sized_model_on_both_machines() {
    require_qemu();
    let encoder = EncoderConfig {
        low_dim: 2,
        image: Some(ImageEncoderConfig {
            frame_size: 96,
            crop_size: 84,
            trunk: Trunk::Plain {
                widths: heapless::Vec::from_slice(&[16, 32, 32, 64]).unwrap(),
                strides: heapless::Vec::from_slice(&[2, 2, 1, 2]).unwrap(),
                kernel_size: 3,
            },
            keypoints: 32,
            feature_dim: 64,
        }),
    };
    let unet = UnetConfig {
        action_dim: 2,
        horizon: 16,
        down_dims: heapless::Vec::from_slice(&[32, 64]).unwrap(),
        kernel_size: 5,
        n_groups: 8,
        step_embed_dim: 64,
        global_cond_dim: 2 * 66,
        film_scale: true,
    };
    let bytes =
        crossway_firmware_sim::synthetic_model(&unet, &encoder, &PolicyConfig::default(), 5)
            .unwrap();
    let path = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("firmware/edge_small.crwy");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    if std::fs::read(&path).ok().as_deref() != Some(&bytes[..]) {
        std::fs::write(&path, &bytes).unwrap();
    }
    let mut opts = BuildOptions::new(path);
    opts.inputs = 1;
    opts.steps = 10;
    let fw = build(&opts).unwrap_or_else(|e| panic!("{e:#}"));
    for machine in Machine::ALL {
        let report = run(&fw, machine, Duration::from_secs(600), None, 1.0)
            .unwrap_or_else(|e| panic!("{}: {e:#}", machine.name()));
        println!("{}", report.table());
        assert!(report.parity_ok());
    }
}
