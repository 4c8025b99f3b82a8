//! The configuration layer refuses every value that would panic, train on nonsense or be
//! changed silently, naming the key, before any work starts; what it accepts trains.

use crossway_test_support as support;

use crossway_train::train::Config;

fn load(overrides: &[&str]) -> anyhow::Result<Config> {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Config::load(None, &o)
}

fn refused(overrides: &[&str], words: &[&str]) {
    let err = format!("{:#}", load(overrides).unwrap_err());
    for w in words {
        assert!(err.contains(w), "{overrides:?}: {err:?} lacks {w:?}");
    }
}

#[test]
fn the_presets_and_the_shipped_configs_are_valid() {
    for preset in ["edge", "lowdim", "paper"] {
        load(&[&format!("preset={preset:?}")]).unwrap();
    }
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");
    for f in std::fs::read_dir(dir).unwrap() {
        let path = f.unwrap().path();
        Config::load(Some(&path), &[]).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
    }
}

#[test]
fn values_that_used_to_panic_or_mislead_are_refused_by_key() {
    refused(&["model.n_obs_steps=0"], &["model.n_obs_steps", "= 0"]);
    refused(&["train.lr=-1"], &["train.lr", "-1"]);
    refused(&["train.lr=nan"], &["train.lr", "NaN"]);
    refused(&["decoder.alpha=-1"], &["decoder.alpha", "-1"]);
    refused(&["train.batch_size=0"], &["train.batch_size", "= 0"]);
    refused(&["data.val_ratio=2"], &["data.val_ratio", "= 2"]);
    refused(&["data.low_dim=[]"], &["data.low_dim", "empty"]);
    refused(&["train.backend=\"tpu\""], &["train.backend", "flex"]);
    refused(&["model.trunk=\"vit\""], &["model.trunk", "plain"]);
    refused(&["train.steps=0", "train.epochs=0"], &["train.epochs"]);
    refused(
        &["model.n_action_steps=16"],
        &["model.n_action_steps", "horizon 16"],
    );
    refused(
        &["model.trunk_strides=[2]"],
        &["model.trunk_widths", "1 strides"],
    );
    refused(
        &["data.image_key=\"none\""],
        &["data.image_key", "needs images"],
    );
    // Several problems are reported together.
    refused(
        &["train.lr=0", "train.eps=0"],
        &["2 invalid values", "train.lr", "train.eps"],
    );
    // A key's type is still checked by serde, with the key named.
    refused(&["train.batch_size=\"many\""], &["batch_size"]);
}

/// Every key with a value that stands for its kind of mistake.
const KEYS: &[&str] = &[
    "model.horizon",
    "model.n_obs_steps",
    "model.n_action_steps",
    "model.down_dims",
    "model.kernel_size",
    "model.n_groups",
    "model.step_embed_dim",
    "model.trunk_widths",
    "model.trunk_strides",
    "model.trunk_kernel_size",
    "model.crop_size",
    "model.keypoints",
    "model.feature_dim",
    "train.batch_size",
    "train.lr",
    "train.eps",
    "train.weight_decay",
    "train.warmup_steps",
    "train.epochs",
    "train.steps",
    "train.ema_power",
    "train.ema_max",
    "train.grad_clip",
    "train.checkpoint_every",
    "train.val_batches",
    "data.val_ratio",
    "decoder.stages",
    "decoder.channels",
    "decoder.image_size",
    "decoder.kernel_size",
    "decoder.pos_emb",
    "decoder.groups",
    "decoder.future",
    "decoder.alpha",
];

const VALUES: &[&str] = &[
    "-1",
    "0",
    "1",
    "2",
    "3",
    "8",
    "16",
    "100",
    "4294967296",
    "-0.5",
    "0.0",
    "1e-4",
    "0.5",
    "1.0",
    "nan",
    "inf",
    "[]",
    "[0]",
    "[16, 32]",
    "[3, 5, 7]",
    "\"x\"",
];

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(400))]
    /// Random values for random keys give a configuration that builds its networks for a
    /// Push-T dataset, or an error that names one of the keys; never a panic.
    #[test]
    fn random_values_give_a_model_or_an_error_naming_the_key(
        picks in proptest::collection::vec((0..KEYS.len(), 0..VALUES.len()), 1..4),
        preset in 0..2usize,
    ) {
        let mut o = vec![format!("preset={:?}", ["edge", "lowdim"][preset])];
        o.extend(picks.iter().map(|&(k, v)| format!("{}={}", KEYS[k], VALUES[v])));
        let keys: Vec<&str> = picks.iter().map(|&(k, _)| KEYS[k]).collect();
        let leaf = |k: &str| k.rsplit('.').next().unwrap().to_string();
        match Config::load(None, &o) {
            Err(e) => {
                let msg = format!("{e:#}");
                proptest::prop_assert!(
                    keys.iter().any(|k| msg.contains(k) || msg.contains(&leaf(k))),
                    "{o:?}: {msg}"
                );
            }
            Ok(cfg) => {
                let low_dim = if preset == 0 { 2 } else { 20 };
                let frame = if preset == 0 { 96 } else { 0 };
                if let Ok((unet, _)) = cfg.core_configs(2, low_dim, frame) {
                    let _ = cfg
                        .decoder
                        .validate(unet.dim(unet.levels() - 1), cfg.model.n_obs_steps as usize);
                }
            }
        }
    }
}

/// A tiny image dataset at `path`: 4 episodes of 24 steps of 32x32 frames, states and actions.
fn write_tiny_dataset(path: &std::path::Path) {
    let rows = 96;
    let img: Vec<f32> = (0..rows * 32 * 32 * 3)
        .map(|i| (i * 7 % 251) as f32)
        .collect();
    let state: Vec<f32> = (0..rows * 5).map(|i| (i % 97) as f32 * 3.0).collect();
    let action: Vec<f32> = (0..rows * 2).map(|i| (i % 89) as f32 * 4.0).collect();
    let w = crossway_datasets::ReplayWriter::create(path).unwrap();
    w.write_f32("img", &[32, 32, 3], &img, 32).unwrap();
    w.write_f32("state", &[5], &state, rows).unwrap();
    w.write_f32("action", &[2], &action, rows).unwrap();
    w.write_episode_ends(&[24, 48, 72, 96]).unwrap();
}

/// A configuration that loads also trains: one real optimizer step on a tiny dataset gives
/// a run or an error naming one of the keys that were changed, never a panic.
#[test]
fn random_values_that_load_train_a_step_or_name_the_key() {
    // One dataset for every case; the cases' runs go beside it, and the test's end, pass or
    // fail, removes both.
    let data = support::tmp_path("config", "tiny.zarr");
    write_tiny_dataset(&data);
    proptest::proptest!(
        proptest::prelude::ProptestConfig::with_cases(96),
        |(
            picks in proptest::collection::vec((0..KEYS.len(), 0..VALUES.len()), 1..3),
            design in 0..2usize,
        )| {
            let mut o: Vec<String> = vec![
                format!("data.path={:?}", data.display().to_string()),
                "data.val_ratio=0.25".into(),
                format!("decoder.design={:?}", ["baseline", "a"][design]),
                "train.batch_size=4".into(),
                "train.val_batches=1".into(),
            ];
            o.extend(support::tiny_image_model());
            let picks: Vec<_> = picks
                .into_iter()
                .filter(|&(k, _)| {
                    !matches!(KEYS[k], "train.steps" | "train.epochs" | "train.checkpoint_every")
                })
                .collect();
            o.extend(picks.iter().map(|&(k, v)| format!("{}={}", KEYS[k], VALUES[v])));
            o.extend(["train.steps=1".to_string(), "train.checkpoint_every=1".to_string()]);
            let keys: Vec<&str> = picks.iter().map(|&(k, _)| KEYS[k]).collect();
            let leaf = |k: &str| k.rsplit('.').next().unwrap().to_string();
            let names_a_key =
                |msg: &str| keys.iter().any(|k| msg.contains(k) || msg.contains(&leaf(k)));
            match Config::load(None, &o) {
                Err(e) => proptest::prop_assert!(names_a_key(&format!("{e:#}")), "{o:?}: {e:#}"),
                Ok(cfg) => {
                    let out = data.with_file_name("run");
                    let _ = std::fs::remove_dir_all(&out);
                    let options = crossway_train::train::TrainOptions::new(&out);
                    match crossway_train::train::train(&cfg, &options) {
                        Ok(s) => proptest::prop_assert_eq!(s.steps, 1),
                        Err(e) => {
                            proptest::prop_assert!(names_a_key(&format!("{e:#}")), "{o:?}: {e:#}")
                        }
                    }
                    let _ = std::fs::remove_dir_all(&out);
                }
            }
        }
    );
}
