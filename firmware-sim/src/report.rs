//! A firmware run's report: derived instruction counts, the human-readable table and JSON.

use std::fmt::Write as _;

use crossway_core::schedule::SchedulerKind;

use crate::firmware::Firmware;
use crate::host::Accuracy;
use crate::inputs::Precision;
use crate::output::{FirmwareOutput, InputTicks, OpTicks};
use crate::parts::Machine;
use crate::PARITY_BOUND;

/// A firmware run with its host comparison and derived figures.
#[derive(Clone, Debug)]
pub struct Report {
    pub machine: Machine,
    pub firmware: Firmware,
    pub output: FirmwareOutput,
    /// Firmware vs the host core of the same precision.
    pub max_abs_diff: f32,
    pub bit_identical: bool,
    /// int8 vs f32 (an int8 model with [`BuildOptions::f32_reference`]).
    pub accuracy: Option<Accuracy>,
    pub clock_mhz: f64,
    pub cpi: f64,
}

impl Report {
    pub fn precision(&self) -> Precision {
        self.firmware.facts.precision
    }

    /// f32: within [`PARITY_BOUND`]; int8: bit-identical (the same integer arithmetic).
    pub fn parity_ok(&self) -> bool {
        match self.precision() {
            Precision::F32 => self.max_abs_diff <= PARITY_BOUND && self.max_abs_diff.is_finite(),
            Precision::Int8 => self.bit_identical,
        }
    }

    /// Instructions per SysTick tick, measured by the calibration loop (the conversion uses the
    /// machine's nominal figure, 40 on the 25 MHz mps2 boards; [`run`] fails when the
    /// measurement is more than 1% off).
    pub fn instructions_per_tick(&self) -> f64 {
        self.output.calib_instructions as f64 / self.output.calib_ticks.max(1) as f64
    }

    /// Mean over inputs of `f` (ticks), in instructions.
    fn mean(&self, f: impl Fn(&InputTicks) -> f64) -> f64 {
        let t = &self.output.ticks;
        t.iter().map(f).sum::<f64>() / t.len().max(1) as f64 * self.machine.instructions_per_tick()
    }

    /// Ticks of one U-Net step of input `t`: the mean observer interval after the first step.
    fn step_ticks(t: &InputTicks) -> f64 {
        if t.steps_rest_n > 0 {
            t.steps_rest as f64 / t.steps_rest_n as f64
        } else {
            // One step: act minus the encoder.
            t.act.saturating_sub(t.encode.unwrap_or(0)) as f64
        }
    }

    /// Ticks of the encoder of input `t`: measured on its own, or (a `meas` line without
    /// `encode=`) the first observer interval (encoder, initial noise, first step) minus one
    /// later step.
    fn encoder_ticks(t: &InputTicks) -> f64 {
        match t.encode {
            Some(e) => e as f64,
            None => t.step0 as f64 - Self::step_ticks(t),
        }
    }

    /// Whether the encoder figure is derived (`step0` minus one step) rather than timed alone.
    pub fn encoder_derived(&self) -> bool {
        self.output.ticks.iter().any(|t| t.encode.is_none())
    }

    /// Mean instructions per encoder call (all frames).
    pub fn encoder_instructions(&self) -> f64 {
        self.mean(Self::encoder_ticks)
    }
    /// Mean instructions per U-Net step: the observer's intervals after the first step (U-Net
    /// forward, step embedding and the scheduler update); with one step, act minus encode.
    pub fn unet_step_instructions(&self) -> f64 {
        self.mean(Self::step_ticks)
    }
    /// Mean instructions of the first observer interval minus one later step: the derived
    /// encoder figure (a check against the timed one).
    pub fn encoder_instructions_derived(&self) -> f64 {
        self.mean(|t| t.step0 as f64 - Self::step_ticks(t))
    }
    /// Mean instructions per action chunk (one `act`).
    pub fn chunk_instructions(&self) -> f64 {
        self.mean(|t| t.act as f64)
    }
    pub fn chunk_macs(&self) -> u64 {
        let f = &self.firmware.facts;
        f.encoder_macs + u64::from(self.firmware.options.steps) * f.unet_macs
    }
    /// Milliseconds `instructions` take at the report's clock and cycles per instruction.
    pub fn est_ms(&self, instructions: f64) -> f64 {
        instructions * self.cpi / (self.clock_mhz * 1e3)
    }

    /// Rows of the per-operation table: `(part, op, instructions, MACs, calls)`, per one
    /// encoder call (all frames), per U-Net forward, and per action chunk (the encoder once,
    /// the forward `steps` times), each part ending with its unattributed remainder
    /// (`other`: graph glue, the f32 step embedding, scratch splits).
    pub fn op_rows(&self) -> Vec<(String, String, f64, u64, u64)> {
        let Some(p) = &self.output.profile else {
            return Vec::new();
        };
        let ipt = self.machine.instructions_per_tick();
        let steps = u64::from(self.firmware.options.steps);
        let mut rows = Vec::new();
        for (part, total) in [("encoder", p.encoder_total), ("unet", p.unet_total)] {
            let ops: Vec<&OpTicks> = p.ops.iter().filter(|o| o.part == part).collect();
            for o in &ops {
                let label = if part == "unet" {
                    "U-Net step"
                } else {
                    "encoder"
                };
                rows.push((
                    label.to_string(),
                    o.op.clone(),
                    o.ticks as f64 * ipt,
                    o.macs,
                    o.calls,
                ));
            }
            let attributed: u64 = ops.iter().map(|o| o.ticks).sum();
            let label = if part == "unet" {
                "U-Net step"
            } else {
                "encoder"
            };
            rows.push((
                label.to_string(),
                "other".to_string(),
                total.saturating_sub(attributed) as f64 * ipt,
                0,
                0,
            ));
        }
        // Per chunk: the encoder's classes once plus the forward's `steps` times, by class.
        let mut chunk: Vec<(String, f64, u64, u64)> = Vec::new();
        for (part, op, ins, macs, calls) in &rows {
            let k = if part == "U-Net step" { steps } else { 1 };
            match chunk.iter_mut().find(|c| &c.0 == op) {
                Some(c) => {
                    c.1 += ins * k as f64;
                    c.2 += macs * k;
                    c.3 += calls * k;
                }
                None => chunk.push((op.clone(), ins * k as f64, macs * k, calls * k)),
            }
        }
        rows.extend(
            chunk
                .into_iter()
                .map(|(op, ins, macs, calls)| ("action chunk".to_string(), op, ins, macs, calls)),
        );
        rows
    }

    /// The per-operation table (int8), beside the ideal of one SMLAD per two MACs.
    pub fn op_table(&self) -> String {
        let mut t = String::new();
        let rows = self.op_rows();
        if rows.is_empty() {
            return t;
        }
        let _ = writeln!(
            t,
            "| part | operation | instructions | MACs | instructions / MAC (ideal 0.5) | calls |"
        );
        let _ = writeln!(t, "|---|---|---:|---:|---:|---:|");
        for (part, op, ins, macs, calls) in rows {
            let per_mac = if macs > 0 {
                format!("{:.2}", ins / macs as f64)
            } else {
                "-".to_string()
            };
            let _ = writeln!(
                t,
                "| {part} | {op} | {ins:.0} | {macs} | {per_mac} | {calls} |"
            );
        }
        t
    }

    /// The human-readable report.
    pub fn table(&self) -> String {
        let mut t = String::new();
        self.run_lines(&mut t);
        let _ = writeln!(t);
        self.cost_table(&mut t);
        let _ = writeln!(t);
        self.memory_table(&mut t);
        let _ = writeln!(t);
        self.parity_lines(&mut t);
        t
    }

    fn sampler_name(&self) -> &'static str {
        match self.firmware.options.kind {
            SchedulerKind::Ddim => "DDIM",
            SchedulerKind::Ddpm => "DDPM",
        }
    }

    /// What ran: the model, the machine and part, the tick calibration, the DSP self-test.
    fn run_lines(&self, t: &mut String) {
        let fw = &self.firmware;
        let (f, o) = (&fw.facts, &fw.options);
        let p = f.precision;
        let kind = self.sampler_name();
        let _ = writeln!(
            t,
            "model    {} ({} bytes, {}): {}",
            o.model.display(),
            f.file_len,
            match p {
                Precision::F32 => "f32",
                Precision::Int8 => "int8: unet_weights = Int8",
            },
            f.description
        );
        let _ = writeln!(
            t,
            "run      QEMU {} ({}), -icount shift=0; part {} ({}, {} KiB flash, {} KiB {}); precision {}; {kind}-{}, {} inputs",
            self.machine.name(), self.machine.cpu(), o.part.name, o.part.core,
            o.part.flash / 1024, o.part.ram / 1024, o.part.ram_note, p.name(), o.steps, o.inputs
        );
        let _ = writeln!(
            t,
            "calib    {}-instruction loop = {} SysTick ticks: {:.4} instructions per tick (nominal {ipt}: {} MHz SysTick, 1 ns per instruction; counts below use {ipt})",
            self.output.calib_instructions,
            self.output.calib_ticks,
            self.instructions_per_tick(),
            self.machine.clock_hz() / 1_000_000,
            ipt = self.machine.instructions_per_tick()
        );
        if let Some(n) = self.output.dsp_selftest {
            let _ = writeln!(
                t,
                "selftest the core's Arm DSP assembly (SXTB16, SMLAD, the conv and Linear loops) equals its portable twin on {n} random cases"
            );
        }
        if let Some(n) = self.output.self_check {
            let _ = writeln!(
                t,
                "check    a board's boot self-check: the test observation's {n} action values equal the host core's (computed at build time), bit for bit"
            );
        }
    }

    /// Instructions and MACs of the encoder, one U-Net step and one action chunk.
    fn cost_table(&self, t: &mut String) {
        let fw = &self.firmware;
        let (f, o) = (&fw.facts, &fw.options);
        let p = f.precision;
        let kind = self.sampler_name();
        let _ = writeln!(
            t,
            "| measure ({}) | instructions (QEMU icount) | MACs | MACs / instruction | estimate @ {} MHz, CPI {} |",
            p.name(), self.clock_mhz, self.cpi
        );
        let _ = writeln!(t, "|---|---:|---:|---:|---:|");
        let encoder = if self.encoder_derived() {
            format!(
                "encoder ({} frames; first observer interval minus one U-Net step)",
                f.n_obs
            )
        } else {
            format!("encoder (Policy::encode, {} frames)", f.n_obs)
        };
        let rows = [
            (encoder, self.encoder_instructions(), f.encoder_macs),
            (
                format!(
                    "U-Net step ({}: observer interval: forward + DDIM update)",
                    p.name()
                ),
                self.unet_step_instructions(),
                f.unet_macs,
            ),
            (
                format!("action chunk (Policy::act, {kind}-{})", o.steps),
                self.chunk_instructions(),
                self.chunk_macs(),
            ),
        ];
        for (name, ins, macs) in rows {
            let _ = writeln!(
                t,
                "| {name} | {:.0} | {macs} | {:.3} | {:.3} ms |",
                ins,
                macs as f64 / ins.max(1.0),
                self.est_ms(ins)
            );
        }
    }

    /// The per-operation profile, then flash and RAM.
    fn memory_table(&self, t: &mut String) {
        let fw = &self.firmware;
        let (f, o, s) = (&fw.facts, &fw.options, &fw.sizes);
        let p = f.precision;
        let ops = self.op_table();
        if !ops.is_empty() {
            let _ = writeln!(t, "{ops}");
        }
        let _ = writeln!(t, "| memory | bytes |");
        let _ = writeln!(t, "|---|---:|");
        let _ = writeln!(
            t,
            "| flash: code + constants (without model and test inputs) | {} |",
            s.flash_code()
        );
        let _ = writeln!(
            t,
            "| flash: model ({}) | {} |",
            match p {
                Precision::F32 => "f32",
                Precision::Int8 => "int8: unet_weights = Int8",
            },
            s.model
        );
        let _ = writeln!(
            t,
            "| flash: test inputs (simulation only) | {} |",
            s.test_inputs
        );
        let _ = writeln!(
            t,
            "| flash: total of {} | {} |",
            o.part.flash, s.flash_total
        );
        let _ = writeln!(
            t,
            "| RAM: static (.data {} + .bss {}) | {} |",
            s.data,
            s.bss,
            s.static_ram()
        );
        let _ = writeln!(
            t,
            "| RAM: of which scratch (Policy::scratch_len), all | {} |",
            s.scratch
        );
        for (ty, n, bytes) in [
            ("f32", f.scratch.f32, s.scratch_f32),
            ("i8", f.scratch.i8, s.scratch_i8),
            ("i32", f.scratch.i32, s.scratch_i32),
        ] {
            let _ = writeln!(t, "| RAM: scratch {ty} ({n} elements) | {bytes} |");
        }
        let _ = writeln!(
            t,
            "| RAM: stack high-water (of {} free) | {} |",
            self.output.stack_total, self.output.stack_used
        );
    }

    /// Parity with the host core, the int8-vs-f32 error, and what the counts are.
    fn parity_lines(&self, t: &mut String) {
        let fw = &self.firmware;
        let f = &fw.facts;
        let p = f.precision;
        let n: usize = self.output.outputs.iter().map(Vec::len).sum();
        let bound = match p {
            Precision::F32 => format!("bound {PARITY_BOUND:e}"),
            Precision::Int8 => "int8 requires bit-identical".to_string(),
        };
        let _ = writeln!(
            t,
            "parity   firmware {} vs host {} core (Policy), {} inputs, {n} values: max |diff| {:e}{} ({bound}): {}",
            p.name(),
            p.name(),
            self.output.outputs.len(),
            self.max_abs_diff,
            if self.bit_identical { ", bit-identical" } else { "" },
            if self.parity_ok() { "PASS" } else { "FAIL" }
        );
        if let Some(a) = &self.accuracy {
            let _ = writeln!(
                t,
                "accuracy int8 (firmware) vs f32 (host Policy on {}), same inputs and noise, {} values, normalized action units: max |diff| {:.5}, mean |diff| {:.5}",
                a.reference.display(),
                a.values,
                a.max_abs,
                a.mean_abs
            );
        }
        let _ = writeln!(
            t,
            "note     instructions are counted by QEMU icount (instructions retired, not cycles); ms are estimates at the stated clock and CPI"
        );
    }

    pub fn to_json(&self) -> serde_json::Value {
        let fw = &self.firmware;
        let (f, o, s) = (&fw.facts, &fw.options, &fw.sizes);
        serde_json::json!({
            "machine": self.machine.name(),
            "cpu": self.machine.cpu(),
            "part": o.part.name,
            "model": o.model.display().to_string(),
            "model_bytes": f.file_len,
            "precision": f.precision.name(),
            "scheduler": format!("{:?}", o.kind),
            "steps": o.steps,
            "inputs": o.inputs,
            "calibration": {
                "loop_instructions": self.output.calib_instructions,
                "ticks": self.output.calib_ticks,
                "instructions_per_tick": self.instructions_per_tick(),
            },
            "instructions": {
                "encoder": self.encoder_instructions(),
                "encoder_derived": self.encoder_derived(),
                "unet_step": self.unet_step_instructions(),
                "action_chunk": self.chunk_instructions(),
            },
            "macs": {
                "encoder": f.encoder_macs,
                "unet_step": f.unet_macs,
                "action_chunk": self.chunk_macs(),
            },
            "estimate": {
                "clock_mhz": self.clock_mhz,
                "cpi": self.cpi,
                "action_chunk_ms": self.est_ms(self.chunk_instructions()),
            },
            "memory": {
                "flash_code": s.flash_code(),
                "flash_model": s.model,
                "flash_test_inputs": s.test_inputs,
                "flash_total": s.flash_total,
                "ram_static": s.static_ram(),
                "ram_data": s.data,
                "ram_bss": s.bss,
                "scratch": s.scratch,
                "scratch_f32": s.scratch_f32,
                "scratch_i8": s.scratch_i8,
                "scratch_i32": s.scratch_i32,
                "stack_used": self.output.stack_used,
                "stack_free": self.output.stack_total,
                "sections": s.sections,
            },
            "parity": {
                "max_abs_diff": self.max_abs_diff,
                "bit_identical": self.bit_identical,
                "bound": match f.precision {
                    Precision::F32 => PARITY_BOUND,
                    Precision::Int8 => 0.0,
                },
                "pass": self.parity_ok(),
            },
            "accuracy": self.accuracy.as_ref().map(|a| serde_json::json!({
                "reference": a.reference.display().to_string(),
                "values": a.values,
                "max_abs_normalized": a.max_abs,
                "mean_abs_normalized": a.mean_abs,
            })),
            "dsp_selftest_cases": self.output.dsp_selftest,
            "self_check_values": self.output.self_check,
            "ops": self.op_rows().into_iter().map(|(part, op, ins, macs, calls)| serde_json::json!({
                "part": part, "op": op, "instructions": ins, "macs": macs, "calls": calls,
                "instructions_per_mac": if macs > 0 { Some(ins / macs as f64) } else { None },
            })).collect::<Vec<_>>(),
            "ticks": self.output.ticks.iter().map(|t| serde_json::json!({
                "encode": t.encode, "act": t.act, "step0": t.step0,
                "steps_rest": t.steps_rest, "steps_rest_n": t.steps_rest_n,
            })).collect::<Vec<_>>(),
        })
    }
}
