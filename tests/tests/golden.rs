//! The core against PyTorch and diffusers: fixtures written by `golden/generate.py`.

use std::path::PathBuf;

use crossway_core::config::ScheduleConfig;
use crossway_core::model_file::Model;
use crossway_core::rng::NoiseSource;
use crossway_core::sampler::{sample, sampler_scratch_len, SamplerConfig, Sampling, Step};
use crossway_core::schedule::{Schedule, SchedulerKind};
use serde::Deserialize;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("golden/fixtures")
        .join(name)
}

fn json<T: for<'de> Deserialize<'de>>(name: &str) -> T {
    let text = std::fs::read_to_string(fixture(name)).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn import(name: &str) -> Vec<u8> {
    crossway_import::import_files(
        &fixture(&format!("{name}.safetensors")),
        &fixture(&format!("{name}.toml")),
        None,
        None,
    )
    .unwrap()
    .model
}

#[derive(Deserialize)]
struct ScheduleFixture {
    betas: Vec<f32>,
    alphas_cumprod: Vec<f32>,
    ddim_timesteps: std::collections::BTreeMap<String, Vec<u32>>,
    ddpm_timesteps: std::collections::BTreeMap<String, Vec<u32>>,
}

#[test]
fn schedule_matches_diffusers() {
    let f: ScheduleFixture = json("schedule.json");
    let s = Schedule::new(&ScheduleConfig::default()).unwrap();
    let acp = s.alphas_cumprod();
    assert_eq!(acp.len(), 100);
    let d_acp = max_abs_diff(acp, &f.alphas_cumprod);
    let betas: Vec<f32> = (0..100).map(|t| s.beta(t)).collect();
    let d_beta = max_abs_diff(&betas, &f.betas);
    println!("alphas_cumprod max |diff| {d_acp:e}, betas max |diff| {d_beta:e}");
    assert!(d_acp <= 1e-6, "alphas_cumprod differ by {d_acp}");
    assert!(d_beta <= 1e-6, "betas differ by {d_beta}");
    // docs/model.md §4 check values.
    assert!((betas[0] - 6.3128e-4).abs() < 1e-7);
    assert!((betas[99] - 0.999).abs() < 1e-6);
    assert!((acp[99] - 2.4285e-7).abs() < 1e-10);
    for (table, name) in [(&f.ddim_timesteps, "DDIM"), (&f.ddpm_timesteps, "DDPM")] {
        for (n, expected) in table {
            let got: Vec<u32> = s.timesteps(n.parse().unwrap()).unwrap().collect();
            assert_eq!(&got, expected, "{name} timesteps for {n} steps");
        }
    }
}

#[derive(Deserialize)]
struct ForwardCase {
    t: u32,
    sample: Vec<f32>,
    cond: Vec<f32>,
    eps: Vec<f32>,
}

#[derive(Deserialize)]
struct ForwardFixture {
    params: u64,
    cases: Vec<ForwardCase>,
}

fn check_forward(name: &str) {
    let bytes = import(name);
    let model = Model::parse(&bytes).unwrap();
    let f: ForwardFixture = json(&format!("{name}_forward.json"));
    let cfg = &model.header().unet;
    assert_eq!(crossway_core::params::unet_param_count(cfg), f.params);
    let unet = model.unet().unwrap();
    let mut scratch = vec![0.0; unet.scratch_len()];
    let mut eps = vec![0.0; cfg.action_len()];
    assert!(f.cases.len() >= 4);
    for c in &f.cases {
        unet.forward(&c.sample, c.t, &c.cond, &mut eps, &mut scratch)
            .unwrap();
        let d = max_abs_diff(&eps, &c.eps);
        let scale = c.eps.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        println!(
            "{name} t={:>2}: max |eps - torch| = {d:.2e} (max |eps| {scale:.2})",
            c.t
        );
        assert!(d <= 1e-4, "{name} at t = {}: max abs diff {d}", c.t);
    }
}

/// Three levels, kernel 5, FiLM with scale, diffusion_policy naming.
#[test]
fn unet_forward_matches_pytorch_three_levels() {
    check_forward("unet_a");
}

/// Two levels, kernel 3, FiLM bias only, LeRobot naming.
#[test]
fn unet_forward_matches_pytorch_two_levels_lerobot() {
    check_forward("unet_b");
}

#[derive(Deserialize)]
struct TrajStep {
    t: u32,
    sample: Vec<f32>,
    eps: Vec<f32>,
    prev: Vec<f32>,
}

#[derive(Deserialize)]
struct Trajectory {
    scheduler: String,
    steps: u32,
    cond: Vec<f32>,
    initial_noise: Vec<f32>,
    step_noise: Vec<Vec<f32>>,
    trajectory: Vec<TrajStep>,
    actions: Vec<f32>,
}

/// Replays the noise torch drew, in the order the sampler asks for it.
struct Replay<'a> {
    buffers: std::iter::Chain<std::iter::Once<&'a Vec<f32>>, std::slice::Iter<'a, Vec<f32>>>,
}

impl NoiseSource for Replay<'_> {
    fn fill_gaussian(&mut self, out: &mut [f32]) {
        out.copy_from_slice(
            self.buffers
                .next()
                .expect("sampler drew more noise than torch"),
        );
    }
}

fn check_trajectory(file: &str) {
    let bytes = import("unet_a");
    let model = Model::parse(&bytes).unwrap();
    let f: Trajectory = json(file);
    let unet = model.unet().unwrap();
    let schedule = model.schedule().unwrap();
    let kind = match f.scheduler.as_str() {
        "ddim" => SchedulerKind::Ddim,
        _ => SchedulerKind::Ddpm,
    };
    let n = model.header().unet.action_len();
    let mut noise = Replay {
        buffers: std::iter::once(&f.initial_noise).chain(f.step_noise.iter()),
    };
    let mut steps = Vec::new();
    let mut record =
        |s: Step<'_>| steps.push((s.t, s.sample.to_vec(), s.eps.to_vec(), s.prev.to_vec()));
    let mut out = vec![0.0; n];
    let mut scratch = vec![0.0; sampler_scratch_len(n)];
    let mut net = vec![0.0; unet.scratch_len()];
    let cfg = SamplerConfig {
        kind,
        steps: f.steps,
    };
    sample(
        &unet,
        Sampling {
            schedule: &schedule,
            config: cfg,
            noise: &mut noise,
            observer: &mut record,
        },
        &f.cond,
        &mut out,
        &mut scratch,
        &mut net[..],
    )
    .unwrap();
    assert!(
        noise.buffers.next().is_none(),
        "torch drew more noise than the sampler"
    );
    assert_eq!(steps.len(), f.trajectory.len());
    let mut worst = 0.0f32;
    for ((t, x, e, p), r) in steps.iter().zip(&f.trajectory) {
        assert_eq!(*t, r.t);
        worst = worst
            .max(max_abs_diff(x, &r.sample))
            .max(max_abs_diff(e, &r.eps))
            .max(max_abs_diff(p, &r.prev));
    }
    let d = max_abs_diff(&out, &f.actions);
    println!(
        "{file}: {} steps, final max |diff| {d:.2e}, worst along the way {worst:.2e}",
        steps.len()
    );
    assert!(d <= 1e-3, "{file}: final actions differ by {d}");
    assert!(worst <= 1e-3, "{file}: a step differs by {worst}");
}

#[test]
fn ddim10_trajectory_matches_diffusers() {
    check_trajectory("unet_a_ddim10.json");
}

#[test]
fn ddim4_trajectory_matches_diffusers() {
    check_trajectory("unet_a_ddim4.json");
}

#[test]
fn ddpm100_trajectory_matches_diffusers() {
    check_trajectory("unet_a_ddpm100.json");
}
