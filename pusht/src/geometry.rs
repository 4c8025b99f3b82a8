//! Push-T geometry: the T block's two boxes, poses, keypoints and goal coverage
//! (the area of goal ∩ block over the goal's area, as gym-pusht computes it with shapely).

/// A point in pixels (y down).
pub type Point = [f64; 2];

/// The bar and the stem of the T in body coordinates, in the order Chipmunk keeps a polygon's
/// vertices (its convex hull: counter-clockwise with y up, from the lowest-x, lowest-y corner),
/// which is the order pymunk's `get_vertices` and gym-pusht's keypoints use.
pub const T_BOXES: [[Point; 4]; 2] = [
    [[-60.0, 0.0], [60.0, 0.0], [60.0, 30.0], [-60.0, 30.0]],
    [[-15.0, 30.0], [15.0, 30.0], [15.0, 120.0], [-15.0, 120.0]],
];
/// Area of the T (the two boxes do not overlap).
pub const T_AREA: f64 = 120.0 * 30.0 + 30.0 * 90.0;
/// The goal pose: body origin (256, 256), angle pi/4.
pub const GOAL: Pose = Pose {
    x: 256.0,
    y: 256.0,
    angle: std::f64::consts::FRAC_PI_4,
};

/// A rigid pose: the body origin in the world and the rotation angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub angle: f64,
}

impl Pose {
    /// World coordinates of a body-frame point.
    pub fn apply(&self, p: Point) -> Point {
        let (s, c) = self.angle.sin_cos();
        [self.x + c * p[0] - s * p[1], self.y + s * p[0] + c * p[1]]
    }

    /// The two boxes of a T at this pose.
    pub fn boxes(&self) -> [[Point; 4]; 2] {
        T_BOXES.map(|b| b.map(|v| self.apply(v)))
    }

    /// The eight box corners in world coordinates (gym-pusht's `get_keypoints` order).
    pub fn keypoints(&self) -> [Point; 8] {
        let b = self.boxes();
        [
            b[0][0], b[0][1], b[0][2], b[0][3], b[1][0], b[1][1], b[1][2], b[1][3],
        ]
    }
}

fn cross(o: Point, a: Point, b: Point) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Signed shoelace area (positive counter-clockwise in a y-up frame).
fn signed_area(p: &[Point]) -> f64 {
    let n = p.len();
    (0..n)
        .map(|i| {
            let (a, b) = (p[i], p[(i + 1) % n]);
            a[0] * b[1] - a[1] * b[0]
        })
        .sum::<f64>()
        / 2.0
}

/// Area of the intersection of two convex polygons (Sutherland-Hodgman clipping).
pub fn convex_intersection_area(subject: &[Point], clip: &[Point]) -> f64 {
    let orient = signed_area(clip).signum();
    let mut out: Vec<Point> = subject.to_vec();
    let n = clip.len();
    for i in 0..n {
        let (a, b) = (clip[i], clip[(i + 1) % n]);
        let inside = |p: Point| cross(a, b, p) * orient >= 0.0;
        let input = std::mem::take(&mut out);
        let m = input.len();
        for j in 0..m {
            let (p, q) = (input[j], input[(j + 1) % m]);
            let (pin, qin) = (inside(p), inside(q));
            if pin {
                out.push(p);
            }
            if pin != qin {
                // The crossing of segment p-q with the clip line a-b.
                let (dp, dq) = (cross(a, b, p), cross(a, b, q));
                let t = dp / (dp - dq);
                out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
        }
        if out.is_empty() {
            return 0.0;
        }
    }
    signed_area(&out).abs()
}

/// Fraction of the goal T covered by the block T at `block`.
pub fn coverage(block: &Pose) -> f64 {
    let (b, g) = (block.boxes(), GOAL.boxes());
    let mut area = 0.0;
    for bb in &b {
        for gb in &g {
            area += convex_intersection_area(bb, gb);
        }
    }
    area / T_AREA
}
