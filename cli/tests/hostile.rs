//! The `crossway` binary against careless and hostile input: every case must exit with the
//! documented status, say what is wrong in words a user can act on, and leave the user's files
//! exactly as they were.

use std::path::{Path, PathBuf};
use std::process::Command;

use crossway_datasets::ReplayWriter;

/// Exit statuses of `crossway` (docs/cli.md, "Exit status and safety").
const FAILURE: i32 = 1;
const USAGE: i32 = 2;

fn tmp(name: &str) -> crossway_test_support::TmpPath {
    crossway_test_support::tmp_dir("hostile", name)
}

/// A small low-dim dataset: 3 episodes of 20 steps, agent and block states.
fn dataset(dir: &Path) -> PathBuf {
    let path = dir.join("data.zarr");
    let rows = 60;
    let state: Vec<f32> = (0..rows * 5).map(|i| (i % 97) as f32 * 3.0).collect();
    let action: Vec<f32> = (0..rows * 2).map(|i| (i % 89) as f32 * 4.0).collect();
    let w = ReplayWriter::create(&path).unwrap();
    w.write_f32("state", &[5], &state, rows).unwrap();
    w.write_f32("action", &[2], &action, rows).unwrap();
    w.write_episode_ends(&[20, 40, 60]).unwrap();
    path
}

fn copy_dir(from: &Path, to: &Path) -> PathBuf {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dest = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &dest);
        } else {
            std::fs::copy(e.path(), &dest).unwrap();
        }
    }
    to.to_path_buf()
}

struct Case {
    what: &'static str,
    args: Vec<String>,
    status: i32,
    words: Vec<&'static str>,
    /// Files and directories whose contents must be the same afterwards.
    unchanged: Vec<PathBuf>,
}

fn snapshot(paths: &[PathBuf]) -> Vec<Vec<(PathBuf, Vec<u8>)>> {
    paths
        .iter()
        .map(|p| {
            let mut files = Vec::new();
            collect(p, &mut files);
            files.sort();
            files
        })
        .collect()
}

fn collect(p: &Path, out: &mut Vec<(PathBuf, Vec<u8>)>) {
    if p.is_dir() {
        for e in std::fs::read_dir(p).unwrap() {
            collect(&e.unwrap().path(), out);
        }
    } else if p.exists() {
        out.push((p.to_path_buf(), std::fs::read(p).unwrap()));
    } else {
        out.push((p.to_path_buf(), b"<absent>".to_vec()));
    }
}

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

fn check(c: &Case) {
    let before = snapshot(&c.unchanged);
    let out = Command::new(env!("CARGO_BIN_EXE_crossway"))
        .args(&c.args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(out.status.code(), Some(c.status), "{}: {text}", c.what);
    assert!(!text.contains("panicked"), "{}: {text}", c.what);
    for w in &c.words {
        assert!(text.contains(w), "{}: {w:?} not in {text:?}", c.what);
    }
    assert!(
        snapshot(&c.unchanged) == before,
        "{}: a user file changed",
        c.what
    );
}

#[test]
fn hostile_inputs_are_refused_by_name_and_touch_nothing() {
    let dir = tmp("cases");
    let data = dataset(&dir);
    let data_s = data.display().to_string();
    let set_data = format!("data.path={data_s:?}");
    let train = |extra: &[&str], out: &Path| -> Vec<String> {
        let mut a = s(&["train", "--out", &out.display().to_string()]);
        for kv in [
            "preset=\"lowdim\"",
            set_data.as_str(),
            "data.low_dim=[{ key = \"state\", take = 2 }]",
            "model.down_dims=[16, 32]",
            "model.step_embed_dim=16",
            "train.batch_size=8",
            "train.steps=2",
            "train.warmup_steps=1",
            "train.checkpoint_every=1",
            "train.val_batches=1",
        ]
        .iter()
        .chain(extra)
        {
            a.push("--set".into());
            a.push(kv.to_string());
        }
        a
    };

    // A run and a model to aim at, made by the binary itself.
    let run = dir.join("run");
    check(&Case {
        what: "a small run trains",
        args: train(&[], &run),
        status: 0,
        words: vec!["trained 2 steps"],
        unchanged: vec![data.clone()],
    });
    // A run stopped early with --until continues to its end with --resume.
    let parts = dir.join("run-in-parts");
    let mut first_part = train(&[], &parts);
    first_part.extend(s(&["--until", "1"]));
    check(&Case {
        what: "a run stops where --until says",
        args: first_part,
        status: 0,
        words: vec!["trained 1 steps", "stopped at step 1 of 2", "--resume"],
        unchanged: vec![data.clone()],
    });
    check(&Case {
        what: "the stopped run resumes to its end",
        args: s(&["train", "--resume", "--out", &parts.display().to_string()]),
        status: 0,
        words: vec!["trained 2 steps"],
        unchanged: vec![data.clone()],
    });
    let model = dir.join("model.crwy");
    std::fs::write(&model, b"the user's own model").unwrap();
    let user_dir = dir.join("notes");
    std::fs::create_dir_all(&user_dir).unwrap();
    std::fs::write(user_dir.join("todo.txt"), b"keep me").unwrap();
    let partial = dir.join("demos.zarr.partial");
    std::fs::create_dir_all(&partial).unwrap();
    std::fs::write(partial.join("mine.txt"), b"not a dataset").unwrap();
    let eval_out = dir.join("eval-old");
    std::fs::create_dir_all(&eval_out).unwrap();
    std::fs::write(eval_out.join("episode_100000.gif"), b"an old gif").unwrap();
    let r = run.display().to_string();
    let m = model.display().to_string();
    let small = dir.join("small.crwy");
    check(&Case {
        what: "the small run exports",
        args: s(&["export", "--run", &r, "--out", &small.display().to_string()]),
        status: 0,
        words: vec![],
        unchanged: vec![data.clone()],
    });
    let small_s = small.display().to_string();
    // The quantization step on its own: an f32 model file and a dataset in, int8 out.
    let small_int8 = dir.join("small-int8.crwy");
    let small_int8_s = small_int8.display().to_string();
    check(&Case {
        what: "the small model quantizes on the dataset",
        args: s(&[
            "quantize",
            "--model",
            &small_s,
            "--dataset",
            &data_s,
            "--out",
            &small_int8_s,
            "--calib",
            "4",
        ]),
        status: 0,
        words: vec!["quantized", "4 windows"],
        unchanged: vec![data.clone(), small.clone()],
    });
    let missing = copy_dir(&data, &dir.join("missing.zarr"));
    std::fs::remove_file(missing.join("data/action/0.0")).unwrap();
    let set_missing = format!("data.path={:?}", missing.display().to_string());
    let truncated = copy_dir(&data, &dir.join("truncated.zarr"));
    let chunk = truncated.join("data/state/0.0");
    let bytes = std::fs::read(&chunk).unwrap();
    std::fs::write(&chunk, &bytes[..bytes.len() / 2]).unwrap();
    let set_truncated = format!("data.path={:?}", truncated.display().to_string());

    let until = |step: &str, resume: bool, out: &Path| -> Vec<String> {
        let mut a = if resume {
            s(&["train", "--resume", "--out", &out.display().to_string()])
        } else {
            train(&[], out)
        };
        a.extend(s(&["--until", step]));
        a
    };
    let cases = vec![
        // --until: within the run's steps, after those done, checked before any work.
        Case {
            what: "--until beyond the configured steps",
            args: until("5", false, &dir.join("r-until")),
            status: FAILURE,
            words: vec!["--until 5", "at most the 2"],
            unchanged: vec![dir.join("r-until")],
        },
        Case {
            what: "--until at a step the run has done",
            args: until("2", true, &run),
            status: FAILURE,
            words: vec!["--until 2", "after the 2 steps"],
            unchanged: vec![run.clone()],
        },
        Case {
            what: "--until 0",
            args: until("0", false, &dir.join("r-until0")),
            status: USAGE,
            words: vec!["--until", "0 is outside 1..="],
            unchanged: vec![dir.join("r-until0")],
        },
        // Configuration values: refused by key before any work starts.
        Case {
            what: "n_obs_steps = 0",
            args: train(&["model.n_obs_steps=0"], &dir.join("r1")),
            status: FAILURE,
            words: vec!["model.n_obs_steps", "= 0"],
            unchanged: vec![dir.join("r1")],
        },
        Case {
            what: "a negative learning rate",
            args: train(&["train.lr=-1"], &dir.join("r2")),
            status: FAILURE,
            words: vec!["train.lr", "-1"],
            unchanged: vec![dir.join("r2")],
        },
        Case {
            what: "a zero batch",
            args: train(&["train.batch_size=0"], &dir.join("r3")),
            status: FAILURE,
            words: vec!["train.batch_size"],
            unchanged: vec![dir.join("r3")],
        },
        Case {
            what: "val_ratio above 1",
            args: train(&["data.val_ratio=2"], &dir.join("r4")),
            status: FAILURE,
            words: vec!["data.val_ratio"],
            unchanged: vec![dir.join("r4")],
        },
        Case {
            what: "no low-dim keys",
            args: train(&["data.low_dim=[]"], &dir.join("r5")),
            status: FAILURE,
            words: vec!["data.low_dim", "empty"],
            unchanged: vec![dir.join("r5")],
        },
        // Damaged datasets: named by array and chunk, never read as zeros.
        Case {
            what: "a deleted chunk of data/action",
            args: train(&[&set_missing], &dir.join("r6")),
            status: FAILURE,
            words: vec![
                "1 of the 1 chunks of data/action are missing",
                "data/action/0.0",
            ],
            unchanged: vec![missing.clone(), dir.join("r6")],
        },
        Case {
            what: "a truncated chunk of data/state",
            args: train(&[&set_truncated], &dir.join("r7")),
            status: FAILURE,
            words: vec!["chunk data/state/0.0 of data/state (rows 0..60)"],
            unchanged: vec![truncated.clone(), dir.join("r7")],
        },
        // Run directories.
        Case {
            what: "train over a directory of other files",
            args: train(&[], &user_dir),
            status: FAILURE,
            words: vec!["not a training run"],
            unchanged: vec![user_dir.clone()],
        },
        Case {
            what: "resume where there is no run",
            args: [train(&[], &dir.join("nothing")), s(&["--resume"])].concat(),
            status: FAILURE,
            words: vec!["no run to resume"],
            unchanged: vec![dir.join("nothing")],
        },
        Case {
            what: "resume to fewer steps than done",
            args: [train(&["train.steps=1"], &run), s(&["--resume"])].concat(),
            status: FAILURE,
            words: vec!["has done 2 steps", "asks for 1"],
            unchanged: vec![run.clone()],
        },
        // Files the user made.
        Case {
            what: "export over an existing model",
            args: s(&["export", "--run", &r, "--out", &m]),
            status: FAILURE,
            words: vec!["exists", "--force"],
            unchanged: vec![model.clone()],
        },
        Case {
            what: "gen-demos over the user's OUT.partial",
            args: s(&[
                "gen-demos",
                "--episodes",
                "1",
                "--out",
                &dir.join("demos.zarr").display().to_string(),
            ]),
            status: FAILURE,
            words: vec!["demos.zarr.partial", "not made by"],
            unchanged: vec![partial.clone(), dir.join("demos.zarr")],
        },
        Case {
            what: "eval into a directory holding an earlier evaluation",
            args: s(&[
                "eval",
                "--expert",
                "--episodes",
                "1",
                "--out",
                &eval_out.display().to_string(),
            ]),
            status: FAILURE,
            words: vec!["not empty"],
            unchanged: vec![eval_out.clone()],
        },
        // A validator's status tells.
        Case {
            what: "replay of a dataset the simulator does not reproduce",
            args: s(&["replay", "--dataset", &data_s]),
            status: FAILURE,
            words: vec!["3 of 3 episodes do not replay"],
            unchanged: vec![data.clone()],
        },
        // Numbers out of range: refused with the numbers, nothing truncated or allocated.
        Case {
            what: "more episodes than u32",
            args: s(&["eval", "--expert", "--episodes", "4294967296"]),
            status: FAILURE,
            words: vec!["--episodes 4294967296", "100000"],
            unchanged: vec![],
        },
        Case {
            what: "seeds past u32::MAX",
            args: s(&[
                "eval",
                "--expert",
                "--episodes",
                "2",
                "--seed",
                "4294967295",
            ]),
            status: FAILURE,
            words: vec!["--seed 4294967295", "past the last seed"],
            unchanged: vec![],
        },
        Case {
            what: "a hundred million calibration windows",
            args: s(&[
                "export",
                "--run",
                &r,
                "--out",
                &dir.join("q.crwy").display().to_string(),
                "--quantize",
                "int8",
                "--calib",
                "100000000",
            ]),
            status: FAILURE,
            words: vec!["100000000 calibration windows", "60 rows"],
            unchanged: vec![dir.join("q.crwy")],
        },
        Case {
            what: "quantizing an int8 model",
            args: s(&[
                "quantize",
                "--model",
                &small_int8_s,
                "--dataset",
                &data_s,
                "--out",
                &dir.join("q2.crwy").display().to_string(),
            ]),
            status: FAILURE,
            words: vec!["small-int8.crwy", "already quantized"],
            unchanged: vec![small_int8.clone(), dir.join("q2.crwy")],
        },
        Case {
            what: "quantizing over the user's model",
            args: s(&[
                "quantize",
                "--model",
                &small_s,
                "--dataset",
                &data_s,
                "--out",
                &m,
            ]),
            status: FAILURE,
            words: vec!["exists", "--force"],
            unchanged: vec![model.clone()],
        },
        Case {
            what: "quantizing on a dataset that is not there",
            args: s(&[
                "quantize",
                "--model",
                &small_s,
                "--dataset",
                &dir.join("nowhere.zarr").display().to_string(),
                "--out",
                &dir.join("q3.crwy").display().to_string(),
            ]),
            status: FAILURE,
            words: vec!["nowhere.zarr", "no such zarr directory"],
            unchanged: vec![dir.join("q3.crwy")],
        },
        Case {
            what: "quantizing on more windows than the dataset has rows",
            args: s(&[
                "quantize",
                "--model",
                &small_s,
                "--dataset",
                &data_s,
                "--out",
                &dir.join("q4.crwy").display().to_string(),
                "--calib",
                "100000000",
            ]),
            status: FAILURE,
            words: vec!["100000000 calibration windows", "60 rows"],
            unchanged: vec![dir.join("q4.crwy")],
        },
        // Off a terminal, progress is a plain line (the bars would draw nothing).
        Case {
            what: "gen-demos into a log",
            args: s(&[
                "gen-demos",
                "--episodes",
                "2",
                "--out",
                &dir.join("logged.zarr").display().to_string(),
            ]),
            status: 0,
            words: vec!["/2 episodes (", "elapsed"],
            unchanged: vec![data.clone()],
        },
        // Flags that contradict each other are refused, not ignored.
        Case {
            what: "--calib without --quantize",
            args: s(&["export", "--run", &r, "--out", "x.crwy", "--calib", "5"]),
            status: USAGE,
            words: vec!["--quantize"],
            unchanged: vec![],
        },
        Case {
            what: "a model and the expert at once",
            args: s(&["eval", "--model", &m, "--expert"]),
            status: USAGE,
            words: vec!["--expert", "--model"],
            unchanged: vec![model.clone()],
        },
        Case {
            what: "a model and a preset at once",
            args: s(&["bench", "--model", &m, "--preset", "edge"]),
            status: USAGE,
            words: vec!["--preset", "--model"],
            unchanged: vec![model.clone()],
        },
        // Numbers outside what the command can do: usage errors with the bounds, before work.
        Case {
            what: "a training benchmark of batch 0 (used to panic)",
            args: s(&["bench", "--train", "edge", "--batch", "0"]),
            status: USAGE,
            words: vec!["--batch", "1..=4096"],
            unchanged: vec![],
        },
        Case {
            what: "a benchmark of NaN seconds (used to panic)",
            args: s(&["bench", "--seconds", "nan"]),
            status: USAGE,
            words: vec!["--seconds", "(0, 3600]"],
            unchanged: vec![],
        },
        Case {
            what: "zero denoising steps",
            args: s(&["eval", "--model", &m, "--steps", "0"]),
            status: USAGE,
            words: vec!["--steps", "below 1"],
            unchanged: vec![model.clone()],
        },
        Case {
            what: "more denoising steps than the model's schedule, found before any episode",
            args: s(&[
                "eval",
                "--model",
                &small_s,
                "--episodes",
                "3",
                "--steps",
                "101",
            ]),
            status: FAILURE,
            words: vec!["101 inference steps exceed the 100 training timesteps"],
            unchanged: vec![small.clone()],
        },
        Case {
            what: "a quickstart of 2^32 episodes (used to start work)",
            args: s(&[
                "quickstart",
                "--out",
                &dir.join("qs").display().to_string(),
                "--episodes",
                "4294967296",
            ]),
            status: USAGE,
            words: vec!["--episodes", "1..=100000"],
            unchanged: vec![dir.join("qs")],
        },
        Case {
            what: "a seed that is not a number",
            args: s(&["eval", "--expert", "--seed=-1"]),
            status: USAGE,
            words: vec!["--seed"],
            unchanged: vec![],
        },
    ];
    for c in &cases {
        check(c);
    }
}

/// Every option of every command says what it is in `--help`.
#[test]
fn every_option_is_described() {
    for cmd in [
        "quickstart",
        "experiment",
        "inspect",
        "import",
        "sample",
        "train",
        "export",
        "gen-demos",
        "replay",
        "eval",
        "bench",
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_crossway"))
            .args([cmd, "--help"])
            .output()
            .unwrap();
        let help = String::from_utf8_lossy(&out.stdout);
        let lines: Vec<&str> = help.lines().collect();
        let is_flag = |t: &str| t.starts_with("--") || (t.starts_with('-') && t.contains(", --"));
        for (i, line) in lines.iter().enumerate() {
            let t = line.trim_start();
            if !is_flag(t) {
                continue;
            }
            // `--flag <VALUE>  description`, or the description on the lines below.
            let beside = t
                .split_once("  ")
                .is_some_and(|(_, d)| !d.trim().is_empty());
            let below = lines
                .get(i + 1)
                .map(|n| n.trim_start())
                .is_some_and(|n| !n.is_empty() && !is_flag(n));
            assert!(beside || below, "crossway {cmd}: {t:?} has no description");
        }
    }
}
