//! The `crossway` binary end to end on the golden U-Net: import, inspect, sample with a trace.

use std::path::PathBuf;
use std::process::Command;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/fixtures")
}

fn crossway(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_crossway"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn import_inspect_sample_trace() {
    let dir = std::env::temp_dir().join(format!("crossway-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let model = dir.join("a.crwy");
    let f = fixtures();
    let (ok, out, err) = crossway(&[
        "import",
        "--safetensors",
        f.join("unet_a.safetensors").to_str().unwrap(),
        "--config",
        f.join("unet_a.toml").to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
    ]);
    assert!(ok, "{out}{err}");
    let (ok, out, _) = crossway(&["inspect", model.to_str().unwrap()]);
    assert!(ok);
    assert!(out.contains("down_dims [8, 16, 32]"), "{out}");
    assert!(out.contains("parameters   93226"), "{out}");
    assert!(out.contains("MACs/step"), "{out}");

    let cond = dir.join("cond.json");
    let values: Vec<String> = (0..20)
        .map(|i| format!("{}", i as f32 * 0.1 - 1.0))
        .collect();
    std::fs::write(&cond, format!("{{\"cond\": [{}]}}", values.join(","))).unwrap();
    let trace = dir.join("trace.json");
    let (ok, out, err) = crossway(&[
        "sample",
        "--model",
        model.to_str().unwrap(),
        "--cond",
        cond.to_str().unwrap(),
        "--steps",
        "8",
        "--scheduler",
        "ddim",
        "--seed",
        "3",
        "--trace",
        trace.to_str().unwrap(),
    ]);
    assert!(ok, "{out}{err}");
    assert_eq!(
        out.lines()
            .filter(|l| l.trim_start().starts_with(char::is_numeric))
            .count(),
        16,
        "{out}"
    );
    let t: serde_json::Value = serde_json::from_slice(&std::fs::read(&trace).unwrap()).unwrap();
    assert_eq!(t["scheduler"], "ddim");
    let steps = t["steps"].as_array().unwrap();
    let ts: Vec<u64> = steps.iter().map(|s| s["t"].as_u64().unwrap()).collect();
    assert_eq!(ts, vec![84, 72, 60, 48, 36, 24, 12, 0]);
    for s in steps {
        for key in ["sample", "eps", "prev"] {
            assert_eq!(s[key].as_array().unwrap().len(), 32);
        }
    }
    // Each step's prev is the next step's sample.
    for w in steps.windows(2) {
        assert_eq!(w[0]["prev"], w[1]["sample"]);
    }

    // Bad inputs name what is wrong.
    std::fs::write(&cond, "{\"cond\": [1.0, 2.0]}").unwrap();
    let (ok, _, err) = crossway(&[
        "sample",
        "--model",
        model.to_str().unwrap(),
        "--cond",
        cond.to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(
        err.contains("cond.json") && err.contains("global_cond_dim is 20"),
        "{err}"
    );
    std::fs::write(&cond, format!("{{\"cond\": [{}]}}", values.join(","))).unwrap();
    let (ok, _, err) = crossway(&[
        "sample",
        "--model",
        model.to_str().unwrap(),
        "--cond",
        cond.to_str().unwrap(),
        "--steps",
        "101",
    ]);
    assert!(!ok);
    assert!(
        err.contains("101 inference steps exceed the 100 training timesteps"),
        "{err}"
    );
    let mut bytes = std::fs::read(&model).unwrap();
    let n = bytes.len();
    bytes[n - 3] ^= 0x40;
    let broken = dir.join("broken.crwy");
    std::fs::write(&broken, &bytes).unwrap();
    let (ok, _, err) = crossway(&["inspect", broken.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        err.contains("broken.crwy") && err.contains("checksum mismatch"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
