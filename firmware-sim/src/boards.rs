//! Real boards: their firmware crates (`firmware/boards/<name>`), built with cargo, and how much
//! of each of the part's memories the ELF uses.

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use object::{Object, ObjectSection, ObjectSymbol};

/// One memory of a part, as its linker script names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Region {
    pub name: &'static str,
    pub origin: u64,
    pub length: u64,
    /// What lives there.
    pub holds: &'static str,
}

impl Region {
    fn contains(&self, addr: u64) -> bool {
        (self.origin..self.origin + self.length).contains(&addr)
    }
}

/// A board with a firmware crate in `firmware/boards/<crate_dir>`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Board {
    pub name: &'static str,
    pub chip: &'static str,
    pub core: &'static str,
    pub clock_mhz: u32,
    pub target: &'static str,
    /// The binary's name (the crate's).
    pub bin: &'static str,
    pub regions: &'static [Region],
}

const KIB: u64 = 1024;

/// The boards with a firmware crate.
pub const BOARDS: &[Board] = &[
    Board {
        name: "nucleo-h743zi2",
        chip: "STM32H743ZI",
        core: "Cortex-M7",
        clock_mhz: 480,
        target: "thumbv7em-none-eabihf",
        bin: "crossway-nucleo-h743zi2",
        regions: &[
            Region {
                name: "FLASH",
                origin: 0x0800_0000,
                length: 2048 * KIB,
                holds: "code, constants, the model (read in place)",
            },
            Region {
                name: "DTCM",
                origin: 0x2000_0000,
                length: 128 * KIB,
                holds: "the hot scratch (int32, f32)",
            },
            Region {
                name: "AXI SRAM",
                origin: 0x2400_0000,
                length: 512 * KIB,
                holds: "the other buffers, frames, stack",
            },
        ],
    },
    Board {
        name: "pico2",
        chip: "RP2350",
        core: "Cortex-M33",
        clock_mhz: 150,
        target: "thumbv8m.main-none-eabihf",
        bin: "crossway-pico2",
        regions: &[
            Region {
                name: "FLASH",
                origin: 0x1000_0000,
                length: 4096 * KIB,
                holds: "code, constants, the model (QSPI, read in place)",
            },
            Region {
                name: "SRAM",
                origin: 0x2000_0000,
                length: 512 * KIB,
                holds: "every buffer, frames, stack",
            },
        ],
    },
];

impl Board {
    pub fn by_name(name: &str) -> Result<Board> {
        match BOARDS.iter().find(|b| b.name.eq_ignore_ascii_case(name)) {
            Some(b) => Ok(*b),
            None => bail!(
                "unknown board {name:?}; boards with a firmware crate: {}",
                BOARDS.iter().map(|b| b.name).collect::<Vec<_>>().join(", ")
            ),
        }
    }

    /// The board's crate directory in this repository.
    pub fn crate_dir(&self) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("firmware-sim has a parent")
            .join("firmware")
            .join("boards")
            .join(self.name)
    }

    /// Builds the board's firmware as a user would (`cargo build --release` in its directory,
    /// with its `.cargo/config.toml`: the committed int8 edge policy unless `model` names
    /// another) into `target_dir`; the ELF's path.
    pub fn build(&self, target_dir: &Path, model: Option<&Path>) -> Result<PathBuf> {
        crate::ensure_target_triple(self.target)?;
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(self.crate_dir())
            .args(["build", "--release", "--target-dir"])
            .arg(target_dir);
        crate::firmware::clear_outer_cargo_env(&mut cmd);
        if let Some(m) = model {
            cmd.env("CROSSWAY_FW_MODEL", m);
        }
        let out = cmd
            .output()
            .context("running cargo to build the board firmware")?;
        if !out.status.success() {
            bail!(
                "building the {} firmware failed:\n{}",
                self.name,
                String::from_utf8_lossy(&out.stderr)
            );
        }
        Ok(target_dir.join(self.target).join("release").join(self.bin))
    }
}

/// How much of one region an ELF uses.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RegionUse {
    pub region: Region,
    pub used: u64,
}

/// Bytes of each of `board`'s regions the ELF at `elf` occupies: allocated sections by their
/// addresses, and in flash also the load images of initialized RAM data (its segments'
/// physical addresses). A section outside every region is an error. Also the model's size.
pub fn region_use(elf: &Path, board: &Board) -> Result<(Vec<RegionUse>, u64)> {
    let data = fs::read(elf).with_context(|| format!("reading {}", elf.display()))?;
    let file = object::File::parse(&*data).with_context(|| format!("parsing {}", elf.display()))?;
    let mut used = vec![0u64; board.regions.len()];
    let find = |addr: u64| board.regions.iter().position(|r| r.contains(addr));
    for sec in file.sections() {
        let flags = match sec.flags() {
            object::SectionFlags::Elf { sh_flags } => sh_flags,
            _ => 0,
        };
        if flags & u64::from(object::elf::SHF_ALLOC) == 0 || sec.size() == 0 {
            continue;
        }
        let name = sec.name().unwrap_or("?");
        let Some(i) = find(sec.address()) else {
            bail!(
                "{}: section {name} at {:#010x} is in none of the {}'s memories",
                elf.display(),
                sec.address(),
                board.chip
            );
        };
        used[i] += sec.size();
    }
    // Initialized data is stored in flash too (its load image, copied to RAM at boot): a
    // loadable segment whose physical address lies in another region than its virtual one.
    if let object::File::Elf32(f) = &file {
        let e = f.endian();
        for ph in f.elf_program_headers() {
            let (vaddr, paddr) = (u64::from(ph.p_vaddr.get(e)), u64::from(ph.p_paddr.get(e)));
            let filesz = u64::from(ph.p_filesz.get(e));
            if let (Some(vi), Some(pi)) = (find(vaddr), find(paddr)) {
                if vi != pi && filesz > 0 {
                    used[pi] += filesz;
                }
            }
        }
    }
    let model = file
        .symbols()
        .find(|s| s.name() == Ok("CROSSWAY_MODEL"))
        .map_or(0, |s| s.size());
    let uses = board
        .regions
        .iter()
        .zip(used)
        .map(|(r, used)| RegionUse { region: *r, used })
        .collect();
    Ok((uses, model))
}

/// The address of the first symbol of the ELF at `elf` whose (mangled) name contains `part`.
pub fn symbol_address(elf: &Path, part: &str) -> Result<Option<u64>> {
    let data = fs::read(elf).with_context(|| format!("reading {}", elf.display()))?;
    let file = object::File::parse(&*data).with_context(|| format!("parsing {}", elf.display()))?;
    Ok(file
        .symbols()
        .find(|s| s.name().is_ok_and(|n| n.contains(part)))
        .map(|s| s.address()))
}

/// The size table, and whether every region fits.
pub fn size_table(board: &Board, uses: &[RegionUse], model: u64) -> (String, bool) {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "board {} ({}, {} at {} MHz); model {model} bytes in flash\n",
        board.name, board.chip, board.core, board.clock_mhz
    );
    let _ = writeln!(
        t,
        "| memory | used | of | % | holds |\n|---|---:|---:|---:|---|"
    );
    let mut fits = true;
    for u in uses {
        fits &= u.used <= u.region.length;
        let _ = writeln!(
            t,
            "| {} | {} | {} | {:.1} | {} |",
            u.region.name,
            u.used,
            u.region.length,
            100.0 * u.used as f64 / u.region.length as f64,
            u.region.holds
        );
    }
    (t, fits)
}
