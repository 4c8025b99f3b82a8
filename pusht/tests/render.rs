//! The Push-T renderer against gym-pusht 0.1.8's own images (tests/golden/generate_pusht.py,
//! render_cases): the 512 x 512 pygame canvas, cv2's resize of it and the 96 x 96 observation.

use crossway_pusht::geometry::Pose;
use crossway_pusht::render::{
    render_canvas, render_canvas_with_contacts, render_observation,
    render_observation_with_contacts, resize_linear, Canvas, CONTACT_COLOUR, OBS_SIZE, WINDOW_SIZE,
};
use serde::Deserialize;
use std::path::PathBuf;

#[derive(Deserialize)]
struct Case {
    name: String,
    agent: [f64; 2],
    /// Body origin (pymunk's `position`) and angle.
    block: [f64; 3],
    /// Debug-draw contact segments [ax, ay, bx, by] (empty without a physics step).
    contacts: Vec<[f64; 4]>,
    obs: String,
    canvas: String,
}

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/fixtures/pusht")
}

fn cases() -> Vec<Case> {
    let s = std::fs::read_to_string(dir().join("render.json")).unwrap();
    serde_json::from_str::<Fixture>(&s).unwrap().cases
}

fn png(name: &str) -> Canvas {
    let img = image::open(dir().join("render").join(name))
        .unwrap()
        .to_rgb8();
    Canvas {
        width: img.width() as usize,
        height: img.height() as usize,
        rgb: img.into_raw(),
    }
}

impl Case {
    fn pose(&self) -> Pose {
        Pose {
            x: self.block[0],
            y: self.block[1],
            angle: self.block[2],
        }
    }

    fn segments(&self) -> Vec<[[f64; 2]; 2]> {
        self.contacts
            .iter()
            .map(|s| [[s[0], s[1]], [s[2], s[3]]])
            .collect()
    }
}

/// (fraction of pixels equal in all three channels, mean absolute difference in 0..255).
fn compare(a: &[u8], b: &[u8]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    let pixels = a.len() / 3;
    let exact = a
        .chunks_exact(3)
        .zip(b.chunks_exact(3))
        .filter(|(p, q)| p == q)
        .count();
    let mad: u64 = a
        .iter()
        .zip(b)
        .map(|(&p, &q)| (p as i64 - q as i64).unsigned_abs())
        .sum();
    (exact as f64 / pixels as f64, mad as f64 / a.len() as f64)
}

/// Per-case and overall figures; returns the overall (exact fraction, MAD).
fn report(what: &str, pairs: &[(String, Vec<u8>, Vec<u8>)]) -> (f64, f64) {
    let (mut all_a, mut all_b) = (Vec::new(), Vec::new());
    for (name, a, b) in pairs {
        let (e, m) = compare(a, b);
        println!("{what} {name:>20}: exact {e:.6}, MAD {m:.6}");
        all_a.extend_from_slice(a);
        all_b.extend_from_slice(b);
    }
    let (e, m) = compare(&all_a, &all_b);
    println!(
        "{what} overall ({} cases): exact {e:.6}, MAD {m:.6}",
        pairs.len()
    );
    (e, m)
}

// All the rules are ported exactly (pygame 2.6.1 rasterisation, Chipmunk's vertex arithmetic,
// OpenCV's fixed-point resize), so the bounds below are equality, not tolerances.

#[test]
fn canvas_matches_pygame() {
    let pairs: Vec<_> = cases()
        .iter()
        .map(|c| {
            let ours = render_canvas_with_contacts(c.agent, &c.pose(), &c.segments(), WINDOW_SIZE);
            (c.name.clone(), ours.rgb, png(&c.canvas).rgb)
        })
        .collect();
    let (exact, mad) = report("canvas 512", &pairs);
    assert_eq!((exact, mad), (1.0, 0.0));
}

#[test]
fn observation_matches_gym_pusht() {
    let pairs: Vec<_> = cases()
        .iter()
        .map(|c| {
            let ours =
                render_observation_with_contacts(c.agent, &c.pose(), &c.segments(), OBS_SIZE);
            (c.name.clone(), ours, png(&c.obs).rgb)
        })
        .collect();
    let (exact, mad) = report("obs 96", &pairs);
    assert_eq!((exact, mad), (1.0, 0.0));
}

#[test]
fn resize_matches_cv2_on_reference_canvas() {
    let pairs: Vec<_> = cases()
        .iter()
        .map(|c| {
            let ours = resize_linear(&png(&c.canvas), OBS_SIZE, OBS_SIZE);
            (c.name.clone(), ours.rgb, png(&c.obs).rgb)
        })
        .collect();
    let (exact, mad) = report("cv2 resize", &pairs);
    assert_eq!((exact, mad), (1.0, 0.0));
}

#[test]
fn contacts_are_drawn_only_when_given() {
    for c in cases().iter().filter(|c| c.contacts.is_empty()) {
        let (a, p) = (c.agent, c.pose());
        assert_eq!(
            render_canvas(a, &p, WINDOW_SIZE),
            render_canvas_with_contacts(a, &p, &[], WINDOW_SIZE)
        );
        assert_eq!(
            render_observation(a, &p, OBS_SIZE).len(),
            OBS_SIZE * OBS_SIZE * 3
        );
    }
    let c = cases()
        .into_iter()
        .find(|c| !c.contacts.is_empty())
        .unwrap();
    let with = render_canvas_with_contacts(c.agent, &c.pose(), &c.segments(), WINDOW_SIZE);
    let without = render_canvas(c.agent, &c.pose(), WINDOW_SIZE);
    assert_ne!(with, without);
    let red = (0..WINDOW_SIZE * WINDOW_SIZE)
        .filter(|&i| with.rgb[i * 3..i * 3 + 3] == CONTACT_COLOUR)
        .count();
    assert!(red > 0);
}

#[test]
fn overlay_helpers_clip_and_draw() {
    let mut cv = Canvas::new(WINDOW_SIZE, WINDOW_SIZE, [255; 3]);
    cv.disc([256.0, 256.0], 5.0, [255, 0, 0]);
    assert_eq!(cv.pixel(256, 256), [255, 0, 0]);
    // Off the canvas on both sides: clipped, no panic.
    cv.polyline(
        &[[-100.0, 10.0], [600.0, 10.0], [600.0, 700.0]],
        3,
        [0, 0, 255],
    );
    cv.disc([-3.0, 510.0], 8.0, [0, 255, 0]);
    assert_eq!(cv.pixel(100, 10), [0, 0, 255]);
    assert_eq!(cv.pixel(0, 508), [0, 255, 0]);
}
