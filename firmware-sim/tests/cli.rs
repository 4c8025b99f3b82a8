//! The runner's exit statuses (firmware-sim/README.md): a command line that does not parse is 2,
//! a run that cannot be done is 3, each with one line that names what is wrong. None of these
//! cases builds firmware, so they need neither QEMU nor the thumb target.

use std::process::Command;

fn run(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_crossway-firmware-sim"))
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!text.contains("panicked"), "{args:?}: {text}");
    (out.status.code(), text)
}

#[test]
fn usage_errors_and_failed_runs_have_their_own_statuses() {
    // Removed when the guard drops, pass or panic.
    let scratch = tempfile::Builder::new()
        .prefix("crossway-fwsim-cli-")
        .tempdir()
        .unwrap();
    let dir = scratch.path();
    let model = dir.join("model.crwy");
    std::fs::write(&model, b"not a model file").unwrap();
    let m = model.display().to_string();
    let usage: &[(&[&str], &str)] = &[
        (&["--model", &m, "--machine", "mps2-an999"], "mps2-an999"),
        (&["--model", &m, "--part", "stm99"], "stm99"),
        (&["--model", &m, "--scheduler", "euler"], "euler"),
        (&["--model", &m, "--inputs", "0"], "--inputs"),
        (&["--model", &m, "--steps", "100000"], "--steps"),
        (&["--model", &m, "--cpi", "0"], "--cpi"),
        (&["--model", &m, "--clock-mhz=-5"], "--clock-mhz"),
        (&["--model", &m, "--timeout", "0"], "--timeout"),
        (&["--machine", "mps2-an500"], "--model"),
    ];
    for (args, word) in usage {
        let (code, text) = run(args);
        assert_eq!(code, Some(2), "{args:?}: {text}");
        assert!(text.contains(word), "{args:?}: {word:?} not in {text}");
    }
    let missing = dir.join("absent.crwy").display().to_string();
    let failed: &[(&[&str], &str)] = &[
        (&["--model", &missing], "absent.crwy: no such model file"),
        (&["--model", &m], "model.crwy"),
    ];
    for (args, word) in failed {
        let (code, text) = run(args);
        assert_eq!(code, Some(3), "{args:?}: {text}");
        assert!(
            text.contains("error:") && text.contains(word),
            "{args:?}: {text}"
        );
    }
    assert_eq!(std::fs::read(&model).unwrap(), b"not a model file");
}
