//! `crossway-firmware-sim`: build the firmware around a model, run it under QEMU, compare with
//! the host core, print instructions and memory.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use crossway_core::schedule::SchedulerKind;
use crossway_firmware_sim::{build, run, BuildOptions, Machine, Part, Precision};

#[derive(Parser, Debug)]
#[command(
    name = "crossway-firmware-sim",
    about = "Run a Crossway policy on a simulated Cortex-M (QEMU mps2, -icount shift=0) and check it against the host core"
)]
struct Args {
    /// Model file (crossway export); must have an observation encoder. An int8 model
    /// (`export --quantize int8`) runs Int8Policy and must match the host bit for bit.
    #[arg(long)]
    model: PathBuf,
    /// With an int8 --model: the f32 model it was quantized from, run on the host for the
    /// int8-vs-f32 action error (normalized units).
    #[arg(long)]
    f32_model: Option<PathBuf>,
    /// QEMU machine: mps2-an500 (Cortex-M7) or mps2-an386 (Cortex-M4).
    #[arg(long, default_value = "mps2-an500")]
    machine: String,
    /// Number of test observations (synthetic, noise seeds 0..N).
    #[arg(long, default_value_t = 2)]
    inputs: usize,
    /// Sampler steps per action chunk.
    #[arg(long, default_value_t = 10)]
    steps: u32,
    /// Sampler: ddim or ddpm.
    #[arg(long, default_value = "ddim")]
    scheduler: String,
    /// Part whose flash and RAM the linker regions are sized to (stm32h743, stm32f746,
    /// stm32f407, nrf52840, mps2).
    #[arg(long, default_value = "stm32h743")]
    part: String,
    /// Clock for the millisecond estimate (default: the part's maximum).
    #[arg(long)]
    clock_mhz: Option<f64>,
    /// Cycles per instruction assumed for the millisecond estimate.
    #[arg(long, default_value_t = 1.0)]
    cpi: f64,
    /// Wall-clock limit for the QEMU run, seconds.
    #[arg(long, default_value_t = 600)]
    timeout: u64,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Print the firmware's raw semihosting output too.
    #[arg(long)]
    raw: bool,
}

fn main() -> ExitCode {
    match real_main() {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn real_main() -> Result<bool> {
    let args = Args::parse();
    let machine = Machine::by_name(&args.machine)?;
    let mut opts = BuildOptions::new(&args.model);
    opts.part = Part::by_name(&args.part)?;
    opts.inputs = args.inputs;
    opts.steps = args.steps;
    opts.f32_reference = args.f32_model.clone();
    opts.kind = match args.scheduler.to_ascii_lowercase().as_str() {
        "ddim" => SchedulerKind::Ddim,
        "ddpm" => SchedulerKind::Ddpm,
        s => anyhow::bail!("unknown scheduler {s:?}: ddim or ddpm"),
    };
    eprintln!("building the firmware for {} ...", opts.part.name);
    let fw = build(&opts)?;
    if args.f32_model.is_some() && fw.facts.precision == Precision::F32 {
        eprintln!("note: --f32-model is for an int8 --model; ignored");
    }
    eprintln!("running on {} ...", machine.name());
    let report = run(
        &fw,
        machine,
        Duration::from_secs(args.timeout),
        args.clock_mhz,
        args.cpi,
    )?;
    if args.raw {
        println!("{}", report.output.raw);
    }
    print!("{}", report.table());
    if let Some(path) = &args.json {
        let s = serde_json::to_string_pretty(&report.to_json())?;
        std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(report.parity_ok())
}
