//! The real boards' firmware crates (`firmware/boards/<name>`), built as a user builds them
//! (`cargo build --release` in the crate, with the committed int8 edge policy its
//! `.cargo/config.toml` names), must fit their part's memories: flash, DTCM and AXI SRAM on the
//! STM32H743, flash and SRAM on the RP2350 (the linker fails on an overflow; these tests also
//! check the ELF's regions and print them). Nothing here needs a board: they check the build,
//! not the silicon.

use std::path::PathBuf;

use crossway_firmware_sim::boards::{region_use, size_table, symbol_address, Board, RegionUse};

/// Builds board `name`'s firmware as a user would and checks that every region fits; the ELF,
/// the region use, the model's size and the printed table.
fn build_and_fit(name: &str) -> (PathBuf, Vec<RegionUse>, u64, String) {
    let board = Board::by_name(name).unwrap();
    let target = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("firmware-board");
    let elf = board
        .build(&target, None)
        .unwrap_or_else(|e| panic!("{e:#}"));
    let (uses, model) = region_use(&elf, &board).unwrap();
    let (table, fits) = size_table(&board, &uses, model);
    println!("{table}");
    assert!(
        fits,
        "the firmware does not fit the {}:\n{table}",
        board.chip
    );
    (elf, uses, model, table)
}

/// Bytes of `region` in `uses`.
fn used(uses: &[RegionUse], region: &str) -> u64 {
    uses.iter().find(|u| u.region.name == region).unwrap().used
}

#[test]
fn nucleo_h743zi2_firmware_with_the_committed_model_fits_the_stm32h743() {
    let (_, uses, model, table) = build_and_fit("nucleo-h743zi2");
    // The committed model is the one embedded, read in place from flash.
    let committed = std::fs::metadata(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/edge-baseline-int8.crwy"),
    )
    .unwrap()
    .len();
    assert!(
        model >= committed && model < committed + 16,
        "{model} vs {committed}"
    );
    assert!(used(&uses, "FLASH") > model);
    // The int32 scratch (119,616 bytes for this model) and the f32 scratch are in DTCM; the
    // int8 scratch, the frame buffer and the stack's statics in AXI SRAM.
    assert!(used(&uses, "DTCM") >= 119_616 + 4_528, "{table}");
    assert!(used(&uses, "AXI SRAM") >= 60_320 + 55_296, "{table}");
}

#[test]
fn pico2_firmware_with_the_committed_model_fits_the_rp2350() {
    let (elf, uses, model, table) = build_and_fit("pico2");
    assert!(used(&uses, "FLASH") > model && model > 1_500_000);
    // Every scratch buffer and the frames in SRAM.
    assert!(used(&uses, "SRAM") >= 184_464 + 55_296, "{table}");
    // The boot ROM's IMAGE_DEF block sits in the first 4 KiB of flash.
    let at = symbol_address(&elf, "IMAGE_DEF")
        .unwrap()
        .expect("an IMAGE_DEF symbol");
    assert!(
        (0x1000_0000..0x1000_1000).contains(&at),
        "IMAGE_DEF at {at:#x}"
    );
}

#[test]
fn an_unknown_board_is_named() {
    let e = Board::by_name("arduino-uno").unwrap_err().to_string();
    assert!(
        e.contains("arduino-uno") && e.contains("nucleo-h743zi2") && e.contains("pico2"),
        "{e}"
    );
}
