//! The firmware's output: one record per line over semihosting, `key=value` fields.
//!
//! ```text
//! CROSSWAY-FW 1 part=stm32h743 flash=B ram=B precision=f32   (first; 1 = VERSION)
//! calib loop_instructions=N ticks=T
//! selftest dsp cases=N             (the Arm DSP assembly matched its portable twin)
//! clock hz=F counter=NAME          (a board: ticks below are cycles of this counter)
//! check actions=N                  (a board: its actions on the test observation equal the
//!                                   host core's, bit for bit; `pattern`)
//! meas I encode=T act=T step0=T steps_rest=T steps_rest_n=N
//! out I HEX HEX ...                (action values as f32 bit patterns, row-major)
//! prof PART total=T                (int8: one encoder frame / one U-Net forward, profiled)
//! op PART NAME ticks=T macs=M calls=C (per operation class of `crossway_core::profile::Op`)
//! mem stack_used=B stack_total=B
//! done
//! ```
//! A panic or hard fault prints `PANIC ...` and exits QEMU with a failure status. Lines of
//! other kinds (QEMU's own messages) are [`Line::Other`].

use core::fmt::{self, Write};

use crate::input::Precision;

/// The first word of the first line.
pub const BANNER: &str = "CROSSWAY-FW";
/// The version of these lines; the runner refuses output of any other.
pub const VERSION: u32 = 1;

/// One input's timings (`meas`), in SysTick ticks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Meas {
    pub index: usize,
    /// One encoder call timed on its own.
    pub encode: Option<u64>,
    /// The whole action chunk.
    pub act: u64,
    /// The first sampler step (the encoder included) and the others.
    pub step0: u64,
    pub steps_rest: u64,
    pub steps_rest_n: u64,
}

/// One operation class of a profile (`op`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OpLine<'a> {
    /// `encoder` or `unet`.
    pub part: &'a str,
    /// The class's name (`Op::name`).
    pub op: &'a str,
    pub ticks: u64,
    pub macs: u64,
    pub calls: u64,
}

pub fn write_banner(
    w: &mut impl Write,
    part: &str,
    flash: usize,
    ram: usize,
    precision: Precision,
) -> fmt::Result {
    writeln!(
        w,
        "{BANNER} {VERSION} part={part} flash={flash} ram={ram} precision={}",
        precision.name()
    )
}

pub fn write_calib(w: &mut impl Write, loop_instructions: u64, ticks: u64) -> fmt::Result {
    writeln!(
        w,
        "calib loop_instructions={loop_instructions} ticks={ticks}"
    )
}

pub fn write_selftest(w: &mut impl Write, cases: u64) -> fmt::Result {
    writeln!(w, "selftest dsp cases={cases}")
}

/// A board's tick source: `counter` (`dwt`) counts the core clock at `hz`.
pub fn write_clock(w: &mut impl Write, hz: u64, counter: &str) -> fmt::Result {
    writeln!(w, "clock hz={hz} counter={counter}")
}

/// A board's self-check passed: its `actions` values on the test observation were the host
/// core's bits.
pub fn write_check(w: &mut impl Write, actions: usize) -> fmt::Result {
    writeln!(w, "check actions={actions}")
}

pub fn write_meas(w: &mut impl Write, m: &Meas) -> fmt::Result {
    write!(w, "meas {}", m.index)?;
    if let Some(e) = m.encode {
        write!(w, " encode={e}")?;
    }
    writeln!(
        w,
        " act={} step0={} steps_rest={} steps_rest_n={}",
        m.act, m.step0, m.steps_rest, m.steps_rest_n
    )
}

/// The `out` line of input `index`: every value as its f32 bit pattern, so it reads back
/// exactly.
pub fn write_out(w: &mut impl Write, index: usize, values: &[f32]) -> fmt::Result {
    write!(w, "out {index}")?;
    for v in values {
        write!(w, " {:08x}", v.to_bits())?;
    }
    writeln!(w)
}

pub fn write_prof(w: &mut impl Write, part: &str, total: u64) -> fmt::Result {
    writeln!(w, "prof {part} total={total}")
}

pub fn write_op(w: &mut impl Write, o: &OpLine<'_>) -> fmt::Result {
    writeln!(
        w,
        "op {} {} ticks={} macs={} calls={}",
        o.part, o.op, o.ticks, o.macs, o.calls
    )
}

pub fn write_mem(w: &mut impl Write, stack_used: usize, stack_total: usize) -> fmt::Result {
    writeln!(w, "mem stack_used={stack_used} stack_total={stack_total}")
}

pub fn write_done(w: &mut impl Write) -> fmt::Result {
    writeln!(w, "done")
}

pub fn write_panic(w: &mut impl Write, what: &str, e: &dyn fmt::Display) -> fmt::Result {
    writeln!(w, "PANIC {what}: {e}")
}

/// The values of an `out` line, read lazily (no allocation).
#[derive(Clone, Debug)]
pub struct Values<'a> {
    line: &'a str,
    words: core::str::SplitWhitespace<'a>,
}

impl<'a> Iterator for Values<'a> {
    type Item = Result<f32, LineError<'a>>;
    fn next(&mut self) -> Option<Self::Item> {
        let w = self.words.next()?;
        Some(
            u32::from_str_radix(w, 16)
                .map(f32::from_bits)
                .map_err(|_| LineError {
                    line: self.line,
                    what: "a value that is not 8 hex digits",
                }),
        )
    }
}

/// One line of output.
#[derive(Clone, Debug)]
pub enum Line<'a> {
    Banner {
        version: u32,
        part: &'a str,
        precision: &'a str,
    },
    Calib {
        loop_instructions: u64,
        ticks: u64,
    },
    Selftest {
        cases: u64,
    },
    Clock {
        hz: u64,
        counter: &'a str,
    },
    Check {
        actions: u64,
    },
    Meas(Meas),
    Out {
        index: usize,
        values: Values<'a>,
    },
    Prof {
        part: &'a str,
        total: u64,
    },
    Op(OpLine<'a>),
    Mem {
        stack_used: u64,
        stack_total: u64,
    },
    Done,
    /// What followed `PANIC`.
    Panic(&'a str),
    Other(&'a str),
}

/// A line of a known kind that does not read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LineError<'a> {
    pub line: &'a str,
    /// What is missing or wrong: `ticks=`, `its index`, ...
    pub what: &'static str,
}

impl fmt::Display for LineError<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "firmware line {:?}: {}", self.line, self.what)
    }
}

impl<'a> Line<'a> {
    /// Reads one line (without its newline).
    pub fn parse(line: &'a str) -> Result<Self, LineError<'a>> {
        let err = |what| LineError { line, what };
        // `key=value` as a number, `what` naming the key in the error.
        let text = |key: &str, what: &'static str| -> Result<&'a str, LineError<'a>> {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
                .ok_or(err(what))
        };
        let num = |key: &str, what: &'static str| -> Result<u64, LineError<'a>> {
            text(key, what)?.parse().map_err(|_| err(what))
        };
        let mut words = line.split_whitespace();
        let Some(kind) = words.next() else {
            return Ok(Line::Other(line));
        };
        let mut word = |what| words.next().ok_or(err(what));
        Ok(match kind {
            BANNER => Line::Banner {
                version: word("no protocol version")?
                    .parse()
                    .map_err(|_| err("a protocol version that is not a number"))?,
                part: text("part", "no part=")?,
                precision: text("precision", "no precision=")?,
            },
            "PANIC" => Line::Panic(line[5..].trim_start()),
            "calib" => Line::Calib {
                loop_instructions: num("loop_instructions", "no number at loop_instructions=")?,
                ticks: num("ticks", "no number at ticks=")?,
            },
            "selftest" => Line::Selftest {
                cases: num("cases", "no number at cases=")?,
            },
            "clock" => Line::Clock {
                hz: num("hz", "no number at hz=")?,
                counter: text("counter", "no counter=")?,
            },
            "check" => Line::Check {
                actions: num("actions", "no number at actions=")?,
            },
            "meas" => Line::Meas(Meas {
                index: word("no input index")?
                    .parse()
                    .map_err(|_| err("an input index that is not a number"))?,
                encode: match line.contains(" encode=") {
                    true => Some(num("encode", "no number at encode=")?),
                    false => None,
                },
                act: num("act", "no number at act=")?,
                step0: num("step0", "no number at step0=")?,
                steps_rest: num("steps_rest", "no number at steps_rest=")?,
                steps_rest_n: num("steps_rest_n", "no number at steps_rest_n=")?,
            }),
            "out" => {
                let index = word("no input index")?
                    .parse()
                    .map_err(|_| err("an input index that is not a number"))?;
                Line::Out {
                    index,
                    values: Values { line, words },
                }
            }
            "prof" => Line::Prof {
                part: word("no part")?,
                total: num("total", "no number at total=")?,
            },
            "op" => {
                let part = word("no part")?;
                let op = word("no operation name")?;
                Line::Op(OpLine {
                    part,
                    op,
                    ticks: num("ticks", "no number at ticks=")?,
                    macs: num("macs", "no number at macs=")?,
                    calls: num("calls", "no number at calls=")?,
                })
            }
            "mem" => Line::Mem {
                stack_used: num("stack_used", "no number at stack_used=")?,
                stack_total: num("stack_total", "no number at stack_total=")?,
            },
            "done" => Line::Done,
            _ => Line::Other(line),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(write: impl FnOnce(&mut String) -> fmt::Result) -> String {
        let mut s = String::new();
        write(&mut s).unwrap();
        assert!(s.ends_with('\n') && s.matches('\n').count() == 1, "{s:?}");
        s.trim_end().to_string()
    }

    #[test]
    fn every_line_reads_back_what_was_written() {
        let s = one(|w| write_banner(w, "stm32h743", 2 << 20, 512 << 10, Precision::Int8));
        assert_eq!(
            s,
            "CROSSWAY-FW 1 part=stm32h743 flash=2097152 ram=524288 precision=int8"
        );
        assert!(matches!(
            Line::parse(&s).unwrap(),
            Line::Banner {
                version: VERSION,
                part: "stm32h743",
                precision: "int8"
            }
        ));
        let s = one(|w| write_calib(w, 20_000_000, 500_000));
        assert!(matches!(
            Line::parse(&s).unwrap(),
            Line::Calib {
                loop_instructions: 20_000_000,
                ticks: 500_000
            }
        ));
        let s = one(|w| write_selftest(w, 1000));
        assert!(matches!(
            Line::parse(&s).unwrap(),
            Line::Selftest { cases: 1000 }
        ));
        let s = one(|w| write_clock(w, 480_000_000, "dwt"));
        assert!(matches!(
            Line::parse(&s).unwrap(),
            Line::Clock {
                hz: 480_000_000,
                counter: "dwt"
            }
        ));
        let s = one(|w| write_check(w, 32));
        assert!(matches!(
            Line::parse(&s).unwrap(),
            Line::Check { actions: 32 }
        ));
        for encode in [Some(5), None] {
            let m = Meas {
                index: 3,
                encode,
                act: 9,
                step0: 7,
                steps_rest: 11,
                steps_rest_n: 12,
            };
            let s = one(|w| write_meas(w, &m));
            assert!(
                matches!(Line::parse(&s).unwrap(), Line::Meas(x) if x == m),
                "{s}"
            );
        }
        let values = [0.5f32, -0.0, f32::MIN_POSITIVE, 1e-40, f32::NAN];
        let s = one(|w| write_out(w, 2, &values));
        let Line::Out {
            index: 2,
            values: read,
        } = Line::parse(&s).unwrap()
        else {
            panic!("{s}")
        };
        let read: Vec<u32> = read.map(|v| v.unwrap().to_bits()).collect();
        assert_eq!(read, values.map(f32::to_bits));
        let s = one(|w| write_prof(w, "unet", 123));
        assert!(matches!(
            Line::parse(&s).unwrap(),
            Line::Prof {
                part: "unet",
                total: 123
            }
        ));
        let o = OpLine {
            part: "encoder",
            op: "conv2d_int8",
            ticks: 1,
            macs: 2,
            calls: 3,
        };
        let s = one(|w| write_op(w, &o));
        assert!(matches!(Line::parse(&s).unwrap(), Line::Op(x) if x == o));
        let s = one(|w| write_mem(w, 100, 200));
        assert!(matches!(
            Line::parse(&s).unwrap(),
            Line::Mem {
                stack_used: 100,
                stack_total: 200
            }
        ));
        assert!(matches!(Line::parse(&one(write_done)).unwrap(), Line::Done));
        let s = one(|w| write_panic(w, "act", &"scratch too small"));
        assert!(matches!(
            Line::parse(&s).unwrap(),
            Line::Panic("act: scratch too small")
        ));
        assert!(matches!(
            Line::parse("qemu: warning").unwrap(),
            Line::Other(_)
        ));
        assert!(matches!(Line::parse("").unwrap(), Line::Other(_)));
    }

    #[test]
    fn a_damaged_line_names_what_is_missing() {
        for (line, what) in [
            ("calib loop_instructions=2", "no number at ticks="),
            (
                "calib loop_instructions=x ticks=1",
                "no number at loop_instructions=",
            ),
            ("meas x act=1", "an input index that is not a number"),
            (
                "CROSSWAY-FW one part=a precision=f32",
                "a protocol version that is not a number",
            ),
            ("op unet", "no operation name"),
        ] {
            let e = Line::parse(line).unwrap_err();
            assert_eq!((e.line, e.what), (line, what));
        }
        let Line::Out { values, .. } = Line::parse("out 0 3f000000 zz").unwrap() else {
            panic!()
        };
        let e = values.last().unwrap().unwrap_err();
        assert!(e.to_string().contains("8 hex digits") && e.to_string().contains("zz"));
    }
}
