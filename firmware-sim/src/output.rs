//! What the firmware prints, parsed: its protocol lines into ticks, profile and actions.

use anyhow::{anyhow, bail, ensure, Result};

/// One input's measurements, in SysTick ticks.
#[derive(Clone, Debug, Default)]
pub struct InputTicks {
    /// One encoder call (`Policy::encode`) timed on its own; a firmware
    /// without it (none now) has the encoder derived from `step0`.
    pub encode: Option<u64>,
    pub act: u64,
    pub step0: u64,
    pub steps_rest: u64,
    pub steps_rest_n: u64,
}

/// One operation class of the int8 firmware's profile (`crossway_core::profile::Op`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OpTicks {
    /// `encoder` (all frames of one observation) or `unet` (one forward).
    pub part: String,
    /// The class's name (`Op::name`).
    pub op: String,
    pub ticks: u64,
    pub macs: u64,
    pub calls: u64,
}

/// The int8 firmware's per-operation profile.
#[derive(Clone, Debug, Default)]
pub struct Profile {
    /// Ticks of the profiled encoder call (all frames) and of one U-Net forward.
    pub encoder_total: u64,
    pub unet_total: u64,
    pub ops: Vec<OpTicks>,
}

/// What one firmware run printed.
#[derive(Clone, Debug, Default)]
pub struct FirmwareOutput {
    pub calib_instructions: u64,
    pub calib_ticks: u64,
    pub ticks: Vec<InputTicks>,
    /// The int8 firmware's per-operation profile (`None` for f32).
    pub profile: Option<Profile>,
    /// Random cases on which the firmware checked the core's Arm DSP assembly against its
    /// portable twin at boot (it stops with a `PANIC` line on a difference).
    pub dsp_selftest: Option<u64>,
    /// Action values of a board's self-check that matched the host core's bits (the test
    /// observation, `crossway_firmware_protocol::pattern`; built with `self_check`).
    pub self_check: Option<u64>,
    pub outputs: Vec<Vec<f32>>,
    pub stack_used: u64,
    pub stack_total: u64,
    pub raw: String,
}

/// Parses the firmware's semihosting output (`crossway_firmware_protocol::output`): its
/// first protocol line must name this runner's protocol version.
pub fn parse_output(raw: &str) -> Result<FirmwareOutput> {
    use crossway_firmware_protocol::output::{self, Line};
    let mut o = FirmwareOutput {
        raw: raw.to_string(),
        ..Default::default()
    };
    let (mut version, mut done) = (None, false);
    for text in raw.lines() {
        let line = Line::parse(text).map_err(|e| anyhow!("{e}"))?;
        if version.is_none()
            && !matches!(line, Line::Banner { .. } | Line::Other(_) | Line::Panic(_))
        {
            bail!(
                "the firmware's output does not start with its {} line: {text:?}\n--- output ---\n{raw}",
                output::BANNER
            );
        }
        match line {
            Line::Banner { version: v, .. } => {
                ensure!(
                    v == output::VERSION,
                    "the firmware speaks output protocol {v}, this runner reads {}: rebuild \
                     both from one checkout",
                    output::VERSION
                );
                version = Some(v);
            }
            Line::Panic(_) => bail!("the firmware panicked: {text}\n--- output ---\n{raw}"),
            Line::Calib {
                loop_instructions,
                ticks,
            } => {
                o.calib_instructions = loop_instructions;
                o.calib_ticks = ticks;
            }
            Line::Meas(m) => o.ticks.push(InputTicks {
                encode: m.encode,
                act: m.act,
                step0: m.step0,
                steps_rest: m.steps_rest,
                steps_rest_n: m.steps_rest_n,
            }),
            Line::Out { values, .. } => {
                let vals = values
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| anyhow!("{e}"))?;
                o.outputs.push(vals);
            }
            Line::Selftest { cases } => o.dsp_selftest = Some(cases),
            Line::Prof { part, total } => {
                let p = o.profile.get_or_insert_with(Profile::default);
                match part {
                    "encoder" => p.encoder_total = total,
                    "unet" => p.unet_total = total,
                    _ => bail!("unknown profile part in firmware line {text:?}"),
                }
            }
            Line::Op(op) => o
                .profile
                .get_or_insert_with(Profile::default)
                .ops
                .push(OpTicks {
                    part: op.part.to_string(),
                    op: op.op.to_string(),
                    ticks: op.ticks,
                    macs: op.macs,
                    calls: op.calls,
                }),
            Line::Mem {
                stack_used,
                stack_total,
            } => {
                o.stack_used = stack_used;
                o.stack_total = stack_total;
            }
            Line::Done => done = true,
            Line::Check { actions } => o.self_check = Some(actions),
            // A board's counter; the QEMU firmware times with SysTick.
            Line::Clock { .. } | Line::Other(_) => {}
        }
    }
    if !done {
        bail!("the firmware did not finish (no \"done\" line)\n--- output ---\n{raw}");
    }
    Ok(o)
}
