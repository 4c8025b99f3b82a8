//! Expert demonstrations in diffusion_policy's replay-buffer layout, and replaying any such
//! dataset through this simulator to validate it.
//!
//! Layout (pusht.md): `data/img (N, 96, 96, 3)` f32 in 0..255, `data/state (N, 5)` (agent x, y,
//! block x, y, raw angle), `data/action (N, 2)`, `data/keypoint (N, 9, 2)`, `data/n_contacts
//! (N, 1)`, `meta/episode_ends (E,)` i64. Row t holds the observation before action t, as
//! diffusion_policy's demo script records it.

use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use crossway_core::observation::{BlockKeypoints, LowDimLayout};
use serde::Serialize;

use super::expert::Expert;
use super::geometry::Pose;
use super::pusht::{PoseOrder, PushT, State, MAX_STEPS};
use super::render::render_observation_with_contacts;
use crossway_datasets::{ReplayBuffer, ReplayWriter};

/// Side of the image observation.
const IMG: usize = 96;
const IMG_LEN: usize = IMG * IMG * 3;

/// One demonstration in memory (images as u8 until they are written).
pub struct Demo {
    pub seed: u32,
    pub success: bool,
    pub max_reward: f64,
    img: Vec<u8>,
    state: Vec<f32>,
    action: Vec<f32>,
    keypoint: Vec<f32>,
    n_contacts: Vec<f32>,
}

impl Demo {
    pub fn len(&self) -> usize {
        self.action.len() / 2
    }
    pub fn is_empty(&self) -> bool {
        self.action.is_empty()
    }
}

/// `[agent x, agent y, block x, block y, raw angle]`, as the dataset's `state` stores it.
fn state_row(env: &PushT) -> [f32; 5] {
    let (a, b) = (env.agent(), env.block());
    [a[0], a[1], b.x, b.y, b.angle].map(|v| v as f32)
}

/// The nine block keypoints of the dataset's `keypoint`: the T's eight corners and its centre
/// of gravity. (diffusion_policy samples its nine with a keypoint manager; these are fixed.)
pub fn keypoints9(block: &Pose) -> [[f64; 2]; 9] {
    let k = block.keypoints();
    let mut out = [[0.0; 2]; 9];
    out[..8].copy_from_slice(&k);
    out[8] = block.apply([0.0, 45.0]);
    out
}

/// Names the keypoint convention of a recorded layout: this project's ([`keypoints9`]) or
/// another dataset's, such as diffusion_policy's sampled `PymunkKeypointManager` points.
pub fn keypoint_convention(k: &BlockKeypoints) -> &'static str {
    let ours = keypoints9(&Pose {
        x: 0.0,
        y: 0.0,
        angle: 0.0,
    });
    let same = k.local.len() == ours.len()
        && k.local
            .iter()
            .zip(&ours)
            .all(|(a, b)| (a[0] as f64 - b[0]).abs() < 1e-3 && (a[1] as f64 - b[1]).abs() < 1e-3);
    if same {
        "crossway (the T's 8 corners and its centre of gravity)"
    } else {
        "the dataset's own (fitted from its keypoint and state rows)"
    }
}

/// Describes a low-dim layout in one line.
pub fn describe_layout(layout: &LowDimLayout) -> String {
    match layout {
        LowDimLayout::Unrecorded => "unrecorded (agent_pos assumed when 2 values)".into(),
        LowDimLayout::AgentPos => "agent_pos".into(),
        LowDimLayout::KeypointsThenAgentPos(k) => format!(
            "{} block keypoints, then agent_pos; keypoints: {}",
            k.local.len(),
            keypoint_convention(k)
        ),
    }
}

/// The start of episode `seed`: diffusion_policy's seeded reset, with its state rounded to f32
/// and restored angle first. A replay from the dataset's first `state` row then reproduces
/// the episode exactly.
pub fn demo_start(seed: u32) -> PushT {
    let s = state_row(&PushT::from_seed(seed)).map(|v| v as f64);
    PushT::from_state(&s, PoseOrder::AngleThenPosition)
}

/// Runs the expert from `demo_start(seed)` until success or `max_steps`. Actions are rounded
/// to f32 before they are executed, so the stored actions are exactly the executed ones.
pub fn record_demo(seed: u32, max_steps: usize) -> Demo {
    let mut env = demo_start(seed);
    let mut expert = Expert::new(seed as u64);
    let mut d = Demo {
        seed,
        success: false,
        max_reward: super::pusht::reward(env.coverage()),
        img: Vec::new(),
        state: Vec::new(),
        action: Vec::new(),
        keypoint: Vec::new(),
        n_contacts: Vec::new(),
    };
    while env.steps < max_steps && !d.success {
        d.img.extend(render_observation_with_contacts(
            env.agent(),
            &env.block(),
            &env.contact_segments(),
            IMG,
        ));
        d.state.extend(state_row(&env));
        d.keypoint
            .extend(keypoints9(&env.block()).iter().flatten().map(|&v| v as f32));
        d.n_contacts.push(env.n_contacts as f32);
        let a = expert.act(&env).map(|v| v as f32);
        d.action.extend(a);
        let info = env.step(a.map(|v| v as f64));
        d.max_reward = d.max_reward.max(info.reward);
        d.success = info.success;
    }
    d
}

/// What `gen-demos` did.
#[derive(Debug, Serialize)]
pub struct GenSummary {
    pub episodes: usize,
    pub kept: usize,
    pub steps: usize,
    pub successes: usize,
    pub score: f64,
}

/// Records demonstrations for seeds `seed..seed + episodes` on every core and writes them to
/// `out`. The dataset is built in `<out>.partial` and renamed into place when complete, so an
/// interrupted run leaves nothing at `out`. Failed episodes are dropped unless `keep_failures`.
pub fn gen_demos(
    out: &Path,
    episodes: usize,
    seed: u32,
    keep_failures: bool,
    progress: Option<&indicatif::ProgressBar>,
) -> Result<GenSummary> {
    ensure!(
        !out.exists(),
        "{}: already exists; remove it or choose another --out",
        out.display()
    );
    ensure!(
        (1..=MAX_DEMOS).contains(&episodes),
        "--episodes {episodes} is outside 1..={MAX_DEMOS}"
    );
    let last = seed.checked_add(episodes as u32 - 1).with_context(|| {
        format!(
            "--seed {seed} with --episodes {episodes} runs past the last seed, {}",
            u32::MAX
        )
    })?;
    // Checked before any episode runs: only a leftover of this program's own interrupted run
    // (it carries the marker) is removed; anything else at that path is the user's.
    let partial = partial_path(out);
    if partial.exists() {
        ensure!(
            partial.join(PARTIAL_MARKER).is_file(),
            "{} exists and was not made by `crossway gen-demos`: move it away or choose another --out",
            partial.display()
        );
        std::fs::remove_dir_all(&partial)
            .with_context(|| format!("removing the leftover {}", partial.display()))?;
    }
    let seeds: Vec<u32> = (seed..=last).collect();
    let demos =
        crossway_host_common::par::par_map(&seeds, progress, |&s| Ok(record_demo(s, MAX_STEPS)))?;
    let successes = demos.iter().filter(|d| d.success).count();
    let score = demos.iter().map(|d| d.max_reward).sum::<f64>() / demos.len().max(1) as f64;
    let kept: Vec<&Demo> = demos
        .iter()
        .filter(|d| keep_failures || d.success)
        .collect();
    ensure!(!kept.is_empty(), "no successful demonstration to write");
    write_dataset(&partial, &kept)?;
    std::fs::remove_file(partial.join(PARTIAL_MARKER))
        .with_context(|| format!("finishing {}", partial.display()))?;
    std::fs::rename(&partial, out)
        .with_context(|| format!("renaming {} to {}", partial.display(), out.display()))?;
    Ok(GenSummary {
        episodes,
        kept: kept.len(),
        steps: kept.iter().map(|d| d.len()).sum(),
        successes,
        score,
    })
}

/// Most demonstrations one `gen-demos` records.
pub const MAX_DEMOS: usize = 100_000;
/// The file that marks `<out>.partial` as this program's work in progress.
const PARTIAL_MARKER: &str = ".crossway-gen-demos";

fn partial_path(out: &Path) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    out.with_file_name(name)
}

fn write_dataset(dir: &Path, demos: &[&Demo]) -> Result<()> {
    let w = ReplayWriter::create(dir)?;
    std::fs::write(dir.join(PARTIAL_MARKER), b"")
        .with_context(|| format!("marking {}", dir.display()))?;
    let mut ends = Vec::with_capacity(demos.len());
    let mut total = 0usize;
    for d in demos {
        total += d.len();
        ends.push(total as i64);
    }
    let cat = |f: fn(&Demo) -> &[f32]| -> Vec<f32> {
        demos.iter().flat_map(|d| f(d).iter().copied()).collect()
    };
    w.write_f32("state", &[5], &cat(|d| &d.state), total)?;
    w.write_f32("action", &[2], &cat(|d| &d.action), total)?;
    w.write_f32("keypoint", &[9, 2], &cat(|d| &d.keypoint), total)?;
    w.write_f32("n_contacts", &[1], &cat(|d| &d.n_contacts), total)?;
    // Images: converted to f32 one chunk of rows at a time.
    let starts: Vec<usize> = std::iter::once(0)
        .chain(ends.iter().map(|&e| e as usize))
        .collect();
    w.write_f32_rows(
        "img",
        &[IMG, IMG, 3],
        total,
        128,
        |rows: Range<usize>, buf| {
            for r in rows {
                let e = starts.partition_point(|&s| s <= r) - 1;
                let local = r - starts[e];
                let px = &demos[e].img[local * IMG_LEN..(local + 1) * IMG_LEN];
                buf.extend(px.iter().map(|&v| v as f32));
            }
        },
    )?;
    w.write_episode_ends(&ends)?;
    Ok(())
}

/// How far a replay drifted from one recorded episode.
#[derive(Clone, Debug, Serialize)]
pub struct ReplayResult {
    pub episode: usize,
    pub steps: usize,
    /// Largest |replayed - recorded| of the agent position, pixels.
    pub agent: f64,
    /// Largest |replayed - recorded| of the block position, pixels, and angle, radians.
    pub block_pos: f64,
    pub block_angle: f64,
    /// Best reward reached by the replay.
    pub max_reward: f64,
    pub success: bool,
}

/// Replays every episode of a dataset (`state` and `action` keys) from its first recorded
/// state, restored angle first, comparing each later recorded state with the simulator's.
pub fn replay_dataset(
    path: &Path,
    progress: Option<&indicatif::ProgressBar>,
) -> Result<Vec<ReplayResult>> {
    let buf = ReplayBuffer::load(path, "action", &["state".to_string()], None)?;
    let states = &buf.low_dim[0].1;
    if states.row_len() != 5 {
        bail!(
            "{}: data/state has {} columns; Push-T states have 5 (agent x, y, block x, y, angle)",
            path.display(),
            states.row_len()
        );
    }
    if buf.action.row_len() != 2 {
        bail!(
            "{}: data/action has {} columns; Push-T actions have 2",
            path.display(),
            buf.action.row_len()
        );
    }
    let episodes: Vec<usize> = (0..buf.episodes()).collect();
    if let Some(p) = progress {
        p.set_length(episodes.len() as u64);
    }
    crossway_host_common::par::par_map(&episodes, progress, |&e| {
        let rows = buf.episode(e);
        let row = |r: usize| -> State {
            let s = states.row(r);
            [s[0], s[1], s[2], s[3], s[4]].map(|v| v as f64)
        };
        let mut env = PushT::from_state(&row(rows.start), PoseOrder::AngleThenPosition);
        let mut res = ReplayResult {
            episode: e,
            steps: rows.len(),
            agent: 0.0,
            block_pos: 0.0,
            block_angle: 0.0,
            max_reward: super::pusht::reward(env.coverage()),
            success: false,
        };
        for r in rows.clone() {
            if r > rows.start {
                let s = row(r);
                let (a, b) = (env.agent(), env.block());
                res.agent = res.agent.max((a[0] - s[0]).abs()).max((a[1] - s[1]).abs());
                res.block_pos = res
                    .block_pos
                    .max((b.x - s[2]).abs())
                    .max((b.y - s[3]).abs());
                res.block_angle = res.block_angle.max((b.angle - s[4]).abs());
            }
            let act = buf.action.row(r);
            let info = env.step([act[0] as f64, act[1] as f64]);
            res.max_reward = res.max_reward.max(info.reward);
            res.success |= info.success;
        }
        Ok(res)
    })
}
