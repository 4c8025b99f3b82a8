//! `crossway-firmware-sim`: build the firmware around a model, run it under QEMU, compare with
//! the host core, print instructions and memory.
//!
//! Exit status (firmware-sim/README.md): 0 parity holds, 1 parity fails, 2 the command line does
//! not parse (clap's own status), 3 the run could not be done (the model, the build, the fit,
//! QEMU, the firmware itself).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use crossway_core::schedule::SchedulerKind;
use crossway_firmware_sim::{build, run, Arch, BuildOptions, Machine, Part, Precision};

#[derive(Parser, Debug)]
#[command(
    name = "crossway-firmware-sim",
    about = "Run a Crossway policy on a simulated Cortex-M (QEMU mps2, -icount shift=0) and check it against the host core"
)]
struct Args {
    /// Model file (crossway export); must have an observation encoder. An int8 model
    /// (`export --quantize int8`) must match the host bit for bit.
    #[arg(long)]
    model: PathBuf,
    /// With an int8 --model: the f32 model it was quantized from, run on the host for the
    /// int8-vs-f32 action error (normalized units).
    #[arg(long)]
    f32_model: Option<PathBuf>,
    /// QEMU machine: mps2-an500 (Cortex-M7), mps2-an386 (Cortex-M4), mps2-an505 (Cortex-M33;
    /// built for thumbv8m.main-none-eabihf) or mps3-an547 (Cortex-M55; the same triple with
    /// target-cpu=cortex-m55).
    #[arg(long, default_value = "mps2-an500", value_parser = |s: &str| Machine::by_name(s))]
    machine: Machine,
    /// Number of test observations (synthetic, noise seeds 0..N), 1 to 64.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u16).range(1..=64))]
    inputs: u16,
    /// Sampler steps per action chunk, 1 to 1000.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=1000))]
    steps: u32,
    /// Sampler: ddim or ddpm.
    #[arg(long, default_value = "ddim", value_parser = parse_scheduler)]
    scheduler: SchedulerKind,
    /// Part whose flash and RAM the linker regions are sized to (stm32h743, stm32f746,
    /// stm32f407, nrf52840, rp2350, stm32u585, mps3-an547, mps2); default stm32h743, rp2350 on
    /// the Cortex-M33, mps3-an547 on the Cortex-M55.
    #[arg(long, value_parser = |s: &str| Part::by_name(s))]
    part: Option<Part>,
    /// Clock for the millisecond estimate (default: the part's maximum).
    #[arg(long, value_parser = parse_positive)]
    clock_mhz: Option<f64>,
    /// Cycles per instruction assumed for the millisecond estimate.
    #[arg(long, default_value_t = 1.0, value_parser = parse_positive)]
    cpi: f64,
    /// Wall-clock limit for the QEMU run, seconds (1 to 86400).
    #[arg(long, default_value_t = 600, value_parser = clap::value_parser!(u64).range(1..=86400))]
    timeout: u64,
    /// Also run a board's boot self-check: the test observation's actions, computed by the
    /// host core at build time, reproduced bit for bit by the firmware.
    #[arg(long)]
    self_check: bool,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Print the firmware's raw semihosting output too.
    #[arg(long)]
    raw: bool,
}

fn parse_positive(s: &str) -> Result<f64> {
    let v: f64 = s.parse()?;
    anyhow::ensure!(v.is_finite() && v > 0.0, "{s} is not a positive number");
    Ok(v)
}

fn parse_scheduler(s: &str) -> Result<SchedulerKind> {
    match s.to_ascii_lowercase().as_str() {
        "ddim" => Ok(SchedulerKind::Ddim),
        "ddpm" => Ok(SchedulerKind::Ddpm),
        _ => anyhow::bail!("unknown scheduler {s:?}: ddim or ddpm"),
    }
}

/// Parity failed: the firmware ran, its actions differ from the host core's.
const PARITY_FAILS: u8 = 1;
/// The run could not be done; status 2 is clap's, for a command line that does not parse.
const RUN_FAILED: u8 = 3;

fn main() -> ExitCode {
    let args = Args::parse();
    match real_main(args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(PARITY_FAILS),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(RUN_FAILED)
        }
    }
}

fn real_main(args: Args) -> Result<bool> {
    let machine = args.machine;
    anyhow::ensure!(
        args.model.is_file(),
        "{}: no such model file",
        args.model.display()
    );
    if let Some(f) = &args.f32_model {
        anyhow::ensure!(f.is_file(), "{}: no such model file", f.display());
    }
    let mut opts = BuildOptions::new(&args.model);
    opts.arch = machine.arch();
    opts.part = args.part.unwrap_or(match machine.arch() {
        Arch::Armv7em => Part::default(),
        Arch::Armv8mMain => Part::by_name("rp2350")?,
        Arch::Armv81mMain => Part::by_name("mps3-an547")?,
    });
    opts.inputs = usize::from(args.inputs);
    opts.steps = args.steps;
    opts.f32_reference = args.f32_model.clone();
    opts.kind = args.scheduler;
    opts.self_check = args.self_check;
    eprintln!(
        "building the firmware for {} ({}) ...",
        opts.part.name,
        opts.arch.target()
    );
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
        write_atomic(path, s.as_bytes())?;
    }
    Ok(report.parity_ok())
}

/// Writes `path` through a temporary file beside it (`tempfile`: a unique name, removed on
/// failure), synced and renamed over it, so an interrupted run leaves no half report and no
/// other file is touched.
fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write as _;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    let write = || -> std::io::Result<()> {
        let mut b = tempfile::Builder::new();
        // The mode `File::create` gives (tempfile's default is owner-only).
        #[cfg(unix)]
        b.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
        let mut tmp = b.tempfile_in(dir)?;
        tmp.write_all(bytes)?;
        tmp.as_file().sync_all()?;
        tmp.persist(path).map_err(|e| e.error)?;
        Ok(())
    };
    write().with_context(|| format!("writing {}", path.display()))
}
