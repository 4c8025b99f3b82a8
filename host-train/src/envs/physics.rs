//! The Push-T scene's physics: a port of Chipmunk 7.0.3's `cpSpaceStep` (what pymunk 6.11.1, and
//! so gym-pusht, runs), restricted to the shapes of this scene: four static wall segments, the
//! kinematic agent circle and the two boxes of the T block.
//!
//! It follows docs/pusht-physics.md operation for operation, in f64, so that it reproduces the
//! reference bit for bit: the arbiter (solver) order comes from Chipmunk's bounding-box tree,
//! contact impulses persist by hash across steps, and every vector helper keeps Chipmunk's
//! rounding (`cpvnormalize` divides by `len + DBL_MIN`). Nothing here is tuned; a deviation from
//! the reference is a bug.

use std::ops::{Add, Mul, Neg, Sub};

/// A 2-D vector (`cpVect`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Vect {
    pub x: f64,
    pub y: f64,
}

/// `cpv`.
pub const fn v(x: f64, y: f64) -> Vect {
    Vect { x, y }
}

impl Add for Vect {
    type Output = Vect;
    fn add(self, o: Vect) -> Vect {
        v(self.x + o.x, self.y + o.y)
    }
}
impl Sub for Vect {
    type Output = Vect;
    fn sub(self, o: Vect) -> Vect {
        v(self.x - o.x, self.y - o.y)
    }
}
impl Neg for Vect {
    type Output = Vect;
    fn neg(self) -> Vect {
        v(-self.x, -self.y)
    }
}
impl Mul<f64> for Vect {
    type Output = Vect;
    fn mul(self, s: f64) -> Vect {
        v(self.x * s, self.y * s)
    }
}

impl Vect {
    fn dot(self, o: Vect) -> f64 {
        self.x * o.x + self.y * o.y
    }
    fn cross(self, o: Vect) -> f64 {
        self.x * o.y - self.y * o.x
    }
    fn perp(self) -> Vect {
        v(-self.y, self.x)
    }
    fn rperp(self) -> Vect {
        v(self.y, -self.x)
    }
    fn rotate(self, o: Vect) -> Vect {
        v(self.x * o.x - self.y * o.y, self.x * o.y + self.y * o.x)
    }
    fn lengthsq(self) -> f64 {
        self.dot(self)
    }
    fn length(self) -> f64 {
        self.dot(self).sqrt()
    }
    /// `cpvnormalize`: not exactly unit length, and that matters for the bits.
    fn normalize(self) -> Vect {
        self * (1.0 / (self.length() + f64::MIN_POSITIVE))
    }
    fn lerp(self, o: Vect, t: f64) -> Vect {
        self * (1.0 - t) + o * t
    }
}

// Chipmunk's comparisons, not f64::max/min: they differ on NaN and signed zeros.
fn fmax(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}
fn fmin(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}
fn fclamp(f: f64, lo: f64, hi: f64) -> f64 {
    fmin(fmax(f, lo), hi)
}
fn fclamp01(f: f64) -> f64 {
    fmax(0.0, fmin(f, 1.0))
}

/// `CP_HASH_PAIR`.
fn hash_pair(a: u64, b: u64) -> u64 {
    a.wrapping_mul(3_344_921_057) ^ b.wrapping_mul(3_344_921_057)
}

/// An affine transform (`cpTransform`).
#[derive(Clone, Copy, Debug)]
struct Transform {
    a: f64,
    b: f64,
    c: f64,
    d: f64,
    tx: f64,
    ty: f64,
}

impl Transform {
    const IDENTITY: Transform = Transform {
        a: 1.0,
        b: 0.0,
        c: 0.0,
        d: 1.0,
        tx: 0.0,
        ty: 0.0,
    };
    fn point(&self, p: Vect) -> Vect {
        v(
            self.a * p.x + self.c * p.y + self.tx,
            self.b * p.x + self.d * p.y + self.ty,
        )
    }
    fn vect(&self, p: Vect) -> Vect {
        v(self.a * p.x + self.c * p.y, self.b * p.x + self.d * p.y)
    }
}

/// An axis-aligned box (`cpBB`): left, bottom, right, top.
#[derive(Clone, Copy, Debug)]
struct Bb {
    l: f64,
    b: f64,
    r: f64,
    t: f64,
}

impl Bb {
    fn intersects(&self, o: &Bb) -> bool {
        self.l <= o.r && o.l <= self.r && self.b <= o.t && o.b <= self.t
    }
    fn contains(&self, o: &Bb) -> bool {
        self.l <= o.l && self.r >= o.r && self.b <= o.b && self.t >= o.t
    }
    fn merge(&self, o: &Bb) -> Bb {
        Bb {
            l: fmin(self.l, o.l),
            b: fmin(self.b, o.b),
            r: fmax(self.r, o.r),
            t: fmax(self.t, o.t),
        }
    }
    fn area(&self) -> f64 {
        (self.r - self.l) * (self.t - self.b)
    }
    fn merged_area(&self, o: &Bb) -> f64 {
        (fmax(self.r, o.r) - fmin(self.l, o.l)) * (fmax(self.t, o.t) - fmin(self.b, o.b))
    }
    fn proximity(&self, o: &Bb) -> f64 {
        (self.l + self.r - o.l - o.r).abs() + (self.b + self.t - o.b - o.t).abs()
    }
    fn center(&self) -> Vect {
        v(self.l, self.b).lerp(v(self.r, self.t), 0.5)
    }
}

/// A rigid body: `p` is the world centre of gravity.
#[derive(Clone, Debug)]
pub struct Body {
    pub p: Vect,
    pub v: Vect,
    pub a: f64,
    pub w: f64,
    v_bias: Vect,
    w_bias: f64,
    cog: Vect,
    m_inv: f64,
    i_inv: f64,
    kinematic: bool,
    t: Transform,
}

impl Body {
    fn new(mass: f64, moment: f64, kinematic: bool) -> Body {
        let mut b = Body {
            p: Vect::default(),
            v: Vect::default(),
            a: 0.0,
            w: 0.0,
            v_bias: Vect::default(),
            w_bias: 0.0,
            cog: Vect::default(),
            m_inv: 1.0 / mass,
            i_inv: 1.0 / moment,
            kinematic,
            t: Transform::IDENTITY,
        };
        b.set_transform();
        b
    }

    fn set_transform(&mut self) {
        let (p, c) = (self.p, self.cog);
        let rot = v(self.a.cos(), self.a.sin());
        self.t = Transform {
            a: rot.x,
            b: rot.y,
            c: -rot.y,
            d: rot.x,
            tx: p.x - (c.x * rot.x - c.y * rot.y),
            ty: p.y - (c.x * rot.y + c.y * rot.x),
        };
    }

    /// pymunk's `body.position`: the body origin in the world.
    pub fn position(&self) -> Vect {
        self.t.point(Vect::default())
    }

    /// pymunk's `body.position = q` (`cpBodySetPosition`): keeps the centre of gravity where the
    /// *current* rotation puts it.
    pub fn set_position(&mut self, q: Vect) {
        self.p = self.t.vect(self.cog) + q;
        self.set_transform();
    }

    /// pymunk's `body.angle = a`: rotates about the centre of gravity.
    pub fn set_angle(&mut self, a: f64) {
        self.a = a;
        self.set_transform();
    }

    fn update_position(&mut self, dt: f64) {
        self.p = self.p + (self.v + self.v_bias) * dt;
        self.a += (self.w + self.w_bias) * dt;
        self.set_transform();
        self.v_bias = Vect::default();
        self.w_bias = 0.0;
    }

    fn update_velocity(&mut self, damping: f64, dt: f64) {
        if self.kinematic {
            return;
        }
        // Gravity and forces are zero in this scene; the formula is kept for its signed zeros.
        let (gravity, f, torque) = (Vect::default(), Vect::default(), 0.0);
        self.v = self.v * damping + (gravity + f * self.m_inv) * dt;
        self.w = self.w * damping + torque * self.i_inv * dt;
    }

    fn apply_impulse(&mut self, j: Vect, r: Vect) {
        self.v = self.v + j * self.m_inv;
        self.w += self.i_inv * r.cross(j);
    }

    fn apply_bias_impulse(&mut self, j: Vect, r: Vect) {
        self.v_bias = self.v_bias + j * self.m_inv;
        self.w_bias += self.i_inv * r.cross(j);
    }
}

/// Shape kinds, in Chipmunk's type order (collision pairs are sorted by it).
#[derive(Clone, Debug)]
enum Geom {
    Circle {
        r: f64,
        tc: Vect,
    },
    Segment {
        a: Vect,
        b: Vect,
        n: Vect,
        r: f64,
        ta: Vect,
        tb: Vect,
        tn: Vect,
    },
    /// A box with radius 0: local planes (vertex, normal of the edge ending there) and world ones.
    Poly {
        local: [(Vect, Vect); 4],
        world: [(Vect, Vect); 4],
    },
}

impl Geom {
    fn type_order(&self) -> u8 {
        match self {
            Geom::Circle { .. } => 0,
            Geom::Segment { .. } => 1,
            Geom::Poly { .. } => 2,
        }
    }
}

#[derive(Clone, Debug)]
struct Shape {
    body: usize,
    hashid: u64,
    bb: Bb,
    geom: Geom,
}

impl Shape {
    /// `cpShapeUpdate`: world geometry and the exact bounding box.
    fn update(&mut self, t: &Transform) {
        self.bb = match &mut self.geom {
            Geom::Circle { r, tc } => {
                *tc = t.point(Vect::default());
                Bb {
                    l: tc.x - *r,
                    b: tc.y - *r,
                    r: tc.x + *r,
                    t: tc.y + *r,
                }
            }
            Geom::Segment {
                a,
                b,
                n,
                r,
                ta,
                tb,
                tn,
            } => {
                *ta = t.point(*a);
                *tb = t.point(*b);
                *tn = t.vect(*n);
                let (l, rr) = if ta.x < tb.x {
                    (ta.x, tb.x)
                } else {
                    (tb.x, ta.x)
                };
                let (bo, to) = if ta.y < tb.y {
                    (ta.y, tb.y)
                } else {
                    (tb.y, ta.y)
                };
                Bb {
                    l: l - *r,
                    b: bo - *r,
                    r: rr + *r,
                    t: to + *r,
                }
            }
            Geom::Poly { local, world } => {
                let (mut l, mut r, mut b, mut tt) = (
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                );
                for (dst, src) in world.iter_mut().zip(local.iter()) {
                    let p = t.point(src.0);
                    *dst = (p, t.vect(src.1));
                    l = fmin(l, p.x);
                    r = fmax(r, p.x);
                    b = fmin(b, p.y);
                    tt = fmax(tt, p.y);
                }
                Bb {
                    l: l - 0.0,
                    b: b - 0.0,
                    r: r + 0.0,
                    t: tt + 0.0,
                }
            }
        };
    }

    /// The support point in direction `n` and its index.
    fn support(&self, n: Vect) -> (Vect, u32) {
        match &self.geom {
            Geom::Circle { tc, .. } => (*tc, 0),
            Geom::Segment { ta, tb, .. } => {
                if ta.dot(n) > tb.dot(n) {
                    (*ta, 0)
                } else {
                    (*tb, 1)
                }
            }
            Geom::Poly { world, .. } => {
                let i = poly_support_index(world, n);
                (world[i].0, i as u32)
            }
        }
    }

    /// The `i`-th point (for GJK's warm start from cached indices).
    fn point(&self, i: u32) -> (Vect, u32) {
        match &self.geom {
            Geom::Circle { tc, .. } => (*tc, 0),
            Geom::Segment { ta, tb, .. } => (if i == 0 { *ta } else { *tb }, i),
            Geom::Poly { world, .. } => {
                let i = if (i as usize) < world.len() { i } else { 0 };
                (world[i as usize].0, i)
            }
        }
    }
}

fn poly_support_index(world: &[(Vect, Vect); 4], n: Vect) -> usize {
    let (mut max, mut index) = (f64::NEG_INFINITY, 0);
    for (i, (p, _)) in world.iter().enumerate() {
        let d = p.dot(n);
        if d > max {
            max = d;
            index = i;
        }
    }
    index
}

fn box_planes(verts: [Vect; 4]) -> [(Vect, Vect); 4] {
    std::array::from_fn(|i| {
        let (a, b) = (verts[(i + 3) % 4], verts[i]);
        (b, (b - a).rperp().normalize())
    })
}

// ---------------------------------------------------------------------------------------------
// Narrow phase (cpCollision.c): GJK, EPA, contact generation.

#[derive(Clone, Copy, Debug)]
struct Mink {
    a: Vect,
    b: Vect,
    ab: Vect,
    id: u32,
}

#[derive(Clone, Copy, Debug)]
struct Closest {
    a: Vect,
    b: Vect,
    n: Vect,
    d: f64,
    id: u32,
}

fn mink(a: (Vect, u32), b: (Vect, u32)) -> Mink {
    Mink {
        a: a.0,
        b: b.0,
        ab: b.0 - a.0,
        id: ((a.1 & 0xFF) << 8) | (b.1 & 0xFF),
    }
}

fn closest_t(a: Vect, b: Vect) -> f64 {
    let delta = b - a;
    -fclamp(delta.dot(a + b) / delta.lengthsq(), -1.0, 1.0)
}

fn lerp_t(a: Vect, b: Vect, t: f64) -> Vect {
    let ht = 0.5 * t;
    a * (0.5 - ht) + b * (0.5 + ht)
}

fn closest_dist(a: Vect, b: Vect) -> f64 {
    lerp_t(a, b, closest_t(a, b)).lengthsq()
}

fn check_area(u: Vect, w: Vect) -> bool {
    u.x * w.y > u.y * w.x
}

fn closest_points(v0: Mink, v1: Mink) -> Closest {
    let t = closest_t(v0.ab, v1.ab);
    let p = lerp_t(v0.ab, v1.ab, t);
    let pa = lerp_t(v0.a, v1.a, t);
    let pb = lerp_t(v0.b, v1.b, t);
    let id = ((v0.id & 0xFFFF) << 16) | (v1.id & 0xFFFF);
    let n = (v1.ab - v0.ab).rperp().normalize();
    let d = n.dot(p);
    if d <= 0.0 || (-1.0 < t && t < 1.0) {
        Closest {
            a: pa,
            b: pb,
            n,
            d,
            id,
        }
    } else {
        // Vertex-vertex: the separating axis is the closest point itself.
        let d2 = p.length();
        Closest {
            a: pa,
            b: pb,
            n: p * (1.0 / (d2 + f64::MIN_POSITIVE)),
            d: d2,
            id,
        }
    }
}

struct Pair2<'a> {
    s1: &'a Shape,
    s2: &'a Shape,
}

impl Pair2<'_> {
    fn support(&self, n: Vect) -> Mink {
        mink(self.s1.support(-n), self.s2.support(n))
    }

    fn gjk(&self, id: &mut u32) -> Closest {
        let (v0, v1) = if *id != 0 {
            (
                mink(
                    self.s1.point((*id >> 24) & 0xFF),
                    self.s2.point((*id >> 16) & 0xFF),
                ),
                mink(self.s1.point((*id >> 8) & 0xFF), self.s2.point(*id & 0xFF)),
            )
        } else {
            let axis = (self.s1.bb.center() - self.s2.bb.center()).perp();
            (self.support(axis), self.support(-axis))
        };
        let pts = self.gjk_recurse(v0, v1);
        *id = pts.id;
        pts
    }

    fn gjk_recurse(&self, mut v0: Mink, mut v1: Mink) -> Closest {
        const MAX_GJK_ITERATIONS: u32 = 30;
        let mut it = 1;
        loop {
            if it > MAX_GJK_ITERATIONS {
                return closest_points(v0, v1);
            }
            let delta = v1.ab - v0.ab;
            if check_area(delta, v0.ab + v1.ab) {
                // The origin is behind the axis: flip (same iteration).
                std::mem::swap(&mut v0, &mut v1);
                continue;
            }
            let t = closest_t(v0.ab, v1.ab);
            let n = if -1.0 < t && t < 1.0 {
                delta.perp()
            } else {
                -lerp_t(v0.ab, v1.ab, t)
            };
            let p = self.support(n);
            if check_area(v1.ab - p.ab, v1.ab + p.ab) && check_area(v0.ab + p.ab, v0.ab - p.ab) {
                return self.epa(v0, p, v1);
            }
            if p.ab.dot(n) <= fmax(v0.ab.dot(n), v1.ab.dot(n)) {
                return closest_points(v0, v1);
            }
            if closest_dist(v0.ab, p.ab) < closest_dist(p.ab, v1.ab) {
                v1 = p;
            } else {
                v0 = p;
            }
            it += 1;
        }
    }

    fn epa(&self, v0: Mink, v1: Mink, v2: Mink) -> Closest {
        const MAX_EPA_ITERATIONS: u32 = 30;
        let mut hull = vec![v0, v1, v2];
        let mut it = 1;
        loop {
            let count = hull.len();
            let (mut mini, mut min_dist) = (0, f64::INFINITY);
            let mut i = count - 1;
            for j in 0..count {
                let d = closest_dist(hull[i].ab, hull[j].ab);
                if d < min_dist {
                    min_dist = d;
                    mini = i;
                }
                i = j;
            }
            let v0 = hull[mini];
            let v1 = hull[(mini + 1) % count];
            let p = self.support((v1.ab - v0.ab).perp());
            let duplicate = p.id == v0.id || p.id == v1.id;
            if !duplicate
                && check_area(v1.ab - v0.ab, (p.ab - v0.ab) + (p.ab - v1.ab))
                && it < MAX_EPA_ITERATIONS
            {
                let mut hull2 = Vec::with_capacity(count + 1);
                hull2.push(p);
                for i in 0..count {
                    let index = (mini + 1 + i) % count;
                    let h0 = hull2[hull2.len() - 1].ab;
                    let h1 = hull[index].ab;
                    let h2 = if i + 1 < count {
                        hull[(index + 1) % count].ab
                    } else {
                        p.ab
                    };
                    if check_area(h2 - h0, (h1 - h0) + (h1 - h2)) {
                        hull2.push(hull[index]);
                    }
                }
                hull = hull2;
                it += 1;
            } else {
                return closest_points(v0, v1);
            }
        }
    }
}

/// One end of a support edge, with the hash that identifies its contact across steps.
#[derive(Clone, Copy)]
struct EdgePoint {
    p: Vect,
    hash: u64,
}

#[derive(Clone, Copy)]
struct Edge {
    a: EdgePoint,
    b: EdgePoint,
    r: f64,
}

fn segment_support_edge(s: &Shape, n: Vect) -> Edge {
    let Geom::Segment { r, ta, tb, tn, .. } = s.geom else {
        unreachable!("segment_support_edge takes a segment")
    };
    let (pa, pb) = (
        EdgePoint {
            p: ta,
            hash: hash_pair(s.hashid, 0),
        },
        EdgePoint {
            p: tb,
            hash: hash_pair(s.hashid, 1),
        },
    );
    if tn.dot(n) > 0.0 {
        Edge { a: pa, b: pb, r }
    } else {
        Edge { a: pb, b: pa, r }
    }
}

fn poly_support_edge(s: &Shape, n: Vect) -> Edge {
    let Geom::Poly { world, .. } = &s.geom else {
        unreachable!("poly_support_edge takes a polygon")
    };
    let i1 = poly_support_index(world, n);
    let (i0, i2) = ((i1 + 3) % 4, (i1 + 1) % 4);
    let ep = |i: usize| EdgePoint {
        p: world[i].0,
        hash: hash_pair(s.hashid, i as u64),
    };
    if n.dot(world[i1].1) > n.dot(world[i2].1) {
        Edge {
            a: ep(i0),
            b: ep(i1),
            r: 0.0,
        }
    } else {
        Edge {
            a: ep(i1),
            b: ep(i2),
            r: 0.0,
        }
    }
}

/// A contact of an arbiter. `r1`, `r2` are offsets from the bodies' centres of gravity.
#[derive(Clone, Copy, Debug, Default)]
pub struct Contact {
    pub r1: Vect,
    pub r2: Vect,
    n_mass: f64,
    t_mass: f64,
    bias: f64,
    j_bias: f64,
    pub jn_acc: f64,
    jt_acc: f64,
    bounce: f64,
    pub hash: u64,
}

/// What the narrow phase found for one shape pair.
struct CollisionInfo {
    n: Vect,
    count: usize,
    /// Absolute contact points (p1 on shape a, p2 on shape b) and hashes.
    points: [(Vect, Vect, u64); 2],
}

impl CollisionInfo {
    fn push(&mut self, p1: Vect, p2: Vect, hash: u64) {
        self.points[self.count] = (p1, p2, hash);
        self.count += 1;
    }
}

fn contact_points(e1: Edge, e2: Edge, pts: &Closest, info: &mut CollisionInfo) {
    if pts.d > e1.r + e2.r {
        return;
    }
    let n = pts.n;
    info.n = n;
    let d1a = e1.a.p.cross(n);
    let d1b = e1.b.p.cross(n);
    let d2a = e2.a.p.cross(n);
    let d2b = e2.b.p.cross(n);
    let den1 = 1.0 / (d1b - d1a);
    let den2 = 1.0 / (d2b - d2a);
    let p1 = n * e1.r + e1.a.p.lerp(e1.b.p, fclamp01((d2b - d1a) * den1));
    let p2 = n * (-e2.r) + e2.a.p.lerp(e2.b.p, fclamp01((d1a - d2a) * den2));
    if (p2 - p1).dot(n) <= 0.0 {
        info.push(p1, p2, hash_pair(e1.a.hash, e2.b.hash));
    }
    let p1 = n * e1.r + e1.a.p.lerp(e1.b.p, fclamp01((d2a - d1a) * den1));
    let p2 = n * (-e2.r) + e2.a.p.lerp(e2.b.p, fclamp01((d1b - d2a) * den2));
    if (p2 - p1).dot(n) <= 0.0 {
        info.push(p1, p2, hash_pair(e1.b.hash, e2.a.hash));
    }
}

/// `cpCollide` for the pairs this scene solves: (circle, poly) and (segment, poly), `a` and `b`
/// already in type order. Returns the contacts and the GJK cache id.
fn collide(a: &Shape, b: &Shape, id: &mut u32) -> CollisionInfo {
    let mut info = CollisionInfo {
        n: Vect::default(),
        count: 0,
        points: [(Vect::default(), Vect::default(), 0); 2],
    };
    let ctx = Pair2 { s1: a, s2: b };
    match (&a.geom, &b.geom) {
        (Geom::Circle { r, .. }, Geom::Poly { .. }) => {
            let pts = ctx.gjk(id);
            if pts.d <= r + 0.0 {
                info.n = pts.n;
                info.push(pts.a + pts.n * *r, pts.b + pts.n * 0.0, 0);
            }
        }
        (Geom::Segment { r, .. }, Geom::Poly { .. }) => {
            let pts = ctx.gjk(id);
            // The end-cap tangent tests always pass: wall tangents are zero.
            if pts.d - r - 0.0 <= 0.0 {
                contact_points(
                    segment_support_edge(a, pts.n),
                    poly_support_edge(b, -pts.n),
                    &pts,
                    &mut info,
                );
            }
        }
        _ => {}
    }
    info
}

// ---------------------------------------------------------------------------------------------
// Broad phase (cpBBTree.c): it fixes the order in which pairs collide, and so the solver order.

#[derive(Clone, Copy, Debug)]
struct Thread {
    prev: Option<usize>,
    leaf: usize,
    next: Option<usize>,
}

#[derive(Clone, Copy, Debug)]
struct TreePair {
    a: Thread,
    b: Thread,
    id: u32,
}

#[derive(Clone, Copy, Debug)]
enum NodeKind {
    Leaf { stamp: u32, pairs: Option<usize> },
    Inner { a: usize, b: usize },
}

#[derive(Clone, Copy, Debug)]
struct Node {
    bb: Bb,
    parent: Option<usize>,
    kind: NodeKind,
}

/// The static and the dynamic tree in one arena. Node `i < SHAPES` is the leaf of shape `i`.
#[derive(Clone, Debug)]
struct Trees {
    nodes: Vec<Node>,
    free_nodes: Vec<usize>,
    pairs: Vec<TreePair>,
    free_pairs: Vec<usize>,
    static_root: Option<usize>,
    dynamic_root: Option<usize>,
    /// The dynamic tree's stamp, which the static tree shares.
    stamp: u32,
}

/// The margin factor of the dynamic tree's fat boxes (`0.1f` widened to f64).
const BB_COEF: f64 = 0.1f32 as f64;

impl Trees {
    fn leaf_stamp(&self, n: usize) -> u32 {
        match self.nodes[n].kind {
            NodeKind::Leaf { stamp, .. } => stamp,
            NodeKind::Inner { .. } => unreachable!("not a leaf"),
        }
    }
    fn set_leaf_stamp(&mut self, n: usize, s: u32) {
        if let NodeKind::Leaf { stamp, .. } = &mut self.nodes[n].kind {
            *stamp = s;
        }
    }
    fn leaf_pairs(&self, n: usize) -> Option<usize> {
        match self.nodes[n].kind {
            NodeKind::Leaf { pairs, .. } => pairs,
            NodeKind::Inner { .. } => unreachable!("not a leaf"),
        }
    }
    fn set_leaf_pairs(&mut self, n: usize, p: Option<usize>) {
        if let NodeKind::Leaf { pairs, .. } = &mut self.nodes[n].kind {
            *pairs = p;
        }
    }
    fn children(&self, n: usize) -> Option<(usize, usize)> {
        match self.nodes[n].kind {
            NodeKind::Inner { a, b } => Some((a, b)),
            NodeKind::Leaf { .. } => None,
        }
    }
    fn set_child(&mut self, node: usize, first: bool, child: usize) {
        if let NodeKind::Inner { a, b } = &mut self.nodes[node].kind {
            if first {
                *a = child;
            } else {
                *b = child;
            }
        }
        self.nodes[child].parent = Some(node);
    }

    fn new_inner(&mut self, a: usize, b: usize) -> usize {
        let node = Node {
            bb: self.nodes[a].bb.merge(&self.nodes[b].bb),
            parent: None,
            kind: NodeKind::Inner { a, b },
        };
        let i = match self.free_nodes.pop() {
            Some(i) => {
                self.nodes[i] = node;
                i
            }
            None => {
                self.nodes.push(node);
                self.nodes.len() - 1
            }
        };
        self.nodes[a].parent = Some(i);
        self.nodes[b].parent = Some(i);
        i
    }

    fn subtree_insert(&mut self, sub: Option<usize>, leaf: usize) -> usize {
        let Some(sub) = sub else { return leaf };
        let Some((a, b)) = self.children(sub) else {
            return self.new_inner(leaf, sub);
        };
        let lb = self.nodes[leaf].bb;
        let (ab, bb) = (self.nodes[a].bb, self.nodes[b].bb);
        let mut cost_a = bb.area() + ab.merged_area(&lb);
        let mut cost_b = ab.area() + bb.merged_area(&lb);
        if cost_a == cost_b {
            cost_a = ab.proximity(&lb);
            cost_b = bb.proximity(&lb);
        }
        if cost_b < cost_a {
            let c = self.subtree_insert(Some(b), leaf);
            self.set_child(sub, false, c);
        } else {
            let c = self.subtree_insert(Some(a), leaf);
            self.set_child(sub, true, c);
        }
        self.nodes[sub].bb = self.nodes[sub].bb.merge(&lb);
        sub
    }

    fn other(&self, node: usize, child: usize) -> usize {
        let (a, b) = self.children(node).expect("inner node");
        if a == child {
            b
        } else {
            a
        }
    }

    fn subtree_remove(&mut self, sub: usize, leaf: usize) -> Option<usize> {
        if leaf == sub {
            return None;
        }
        let parent = self.nodes[leaf]
            .parent
            .expect("a leaf below the root has a parent");
        if parent == sub {
            let other = self.other(sub, leaf);
            self.nodes[other].parent = self.nodes[sub].parent;
            self.free_nodes.push(sub);
            return Some(other);
        }
        let grand = self.nodes[parent].parent.expect("grandparent");
        let value = self.other(parent, leaf);
        let (ga, _) = self.children(grand).expect("inner node");
        self.free_nodes.push(parent);
        self.set_child(grand, ga == parent, value);
        let mut node = Some(grand);
        while let Some(n) = node {
            let (a, b) = self.children(n).expect("inner node");
            self.nodes[n].bb = self.nodes[a].bb.merge(&self.nodes[b].bb);
            node = self.nodes[n].parent;
        }
        Some(sub)
    }

    fn thread_of_mut(&mut self, pair: usize, leaf: usize) -> &mut Thread {
        let p = &mut self.pairs[pair];
        if p.a.leaf == leaf {
            &mut p.a
        } else {
            &mut p.b
        }
    }

    fn pair_insert(&mut self, a: usize, b: usize) {
        let (next_a, next_b) = (self.leaf_pairs(a), self.leaf_pairs(b));
        let pair = TreePair {
            a: Thread {
                prev: None,
                leaf: a,
                next: next_a,
            },
            b: Thread {
                prev: None,
                leaf: b,
                next: next_b,
            },
            id: 0,
        };
        let i = match self.free_pairs.pop() {
            Some(i) => {
                self.pairs[i] = pair;
                i
            }
            None => {
                self.pairs.push(pair);
                self.pairs.len() - 1
            }
        };
        self.set_leaf_pairs(a, Some(i));
        self.set_leaf_pairs(b, Some(i));
        if let Some(n) = next_a {
            self.thread_of_mut(n, a).prev = Some(i);
        }
        if let Some(n) = next_b {
            self.thread_of_mut(n, b).prev = Some(i);
        }
    }

    fn thread_unlink(&mut self, t: Thread) {
        if let Some(n) = t.next {
            self.thread_of_mut(n, t.leaf).prev = t.prev;
        }
        match t.prev {
            Some(p) => self.thread_of_mut(p, t.leaf).next = t.next,
            None => self.set_leaf_pairs(t.leaf, t.next),
        }
    }

    fn pairs_clear(&mut self, leaf: usize) {
        let mut pair = self.leaf_pairs(leaf);
        self.set_leaf_pairs(leaf, None);
        while let Some(p) = pair {
            let pr = self.pairs[p];
            if pr.a.leaf == leaf {
                pair = pr.a.next;
                self.thread_unlink(pr.b);
            } else {
                pair = pr.b.next;
                self.thread_unlink(pr.a);
            }
            self.free_pairs.push(p);
        }
    }

    /// `MarkLeafQuery`. `collide(leaf shape, other shape, id)` returns the new GJK id.
    fn mark_leaf_query(
        &mut self,
        sub: usize,
        leaf: usize,
        left: bool,
        collide: &mut dyn FnMut(usize, usize, u32) -> u32,
    ) {
        if !self.nodes[leaf].bb.intersects(&self.nodes[sub].bb) {
            return;
        }
        match self.children(sub) {
            None if left => self.pair_insert(leaf, sub),
            None => {
                if self.leaf_stamp(sub) < self.leaf_stamp(leaf) {
                    self.pair_insert(sub, leaf);
                }
                collide(leaf, sub, 0);
            }
            Some((a, b)) => {
                self.mark_leaf_query(a, leaf, left, collide);
                self.mark_leaf_query(b, leaf, left, collide);
            }
        }
    }

    fn mark_leaf(&mut self, leaf: usize, collide: &mut dyn FnMut(usize, usize, u32) -> u32) {
        if self.leaf_stamp(leaf) == self.stamp {
            if let Some(root) = self.static_root {
                self.mark_leaf_query(root, leaf, false, collide);
            }
            let mut node = leaf;
            while let Some(parent) = self.nodes[node].parent {
                let (a, b) = self.children(parent).expect("inner node");
                if node == a {
                    self.mark_leaf_query(b, leaf, true, collide);
                } else {
                    self.mark_leaf_query(a, leaf, false, collide);
                }
                node = parent;
            }
        } else {
            let mut pair = self.leaf_pairs(leaf);
            while let Some(p) = pair {
                let pr = self.pairs[p];
                if pr.b.leaf == leaf {
                    self.pairs[p].id = collide(pr.a.leaf, leaf, pr.id);
                    pair = pr.b.next;
                } else {
                    pair = pr.a.next;
                }
            }
        }
    }

    fn mark_subtree(&mut self, sub: usize, collide: &mut dyn FnMut(usize, usize, u32) -> u32) {
        match self.children(sub) {
            None => self.mark_leaf(sub, collide),
            Some((a, b)) => {
                self.mark_subtree(a, collide);
                self.mark_subtree(b, collide);
            }
        }
    }

    /// `cpBBTreeInsert` of shape `leaf` with box `bb`, into the static or the dynamic tree.
    fn insert(&mut self, leaf: usize, bb: Bb, is_static: bool) {
        self.nodes[leaf] = Node {
            bb,
            parent: None,
            kind: NodeKind::Leaf {
                stamp: 0,
                pairs: None,
            },
        };
        let root = if is_static {
            self.static_root
        } else {
            self.dynamic_root
        };
        let root = Some(self.subtree_insert(root, leaf));
        if is_static {
            self.static_root = root;
        } else {
            self.dynamic_root = root;
        }
        self.set_leaf_stamp(leaf, self.stamp);
        // LeafAddPairs: a static leaf meets no dynamic leaf here (the walls come first); a dynamic
        // leaf is marked with a query that collides nothing.
        if !is_static {
            self.mark_leaf(leaf, &mut |_, _, id| id);
        }
        self.stamp = self.stamp.wrapping_add(1);
    }
}

/// The dynamic tree's fat box (`GetBB`): the shape box grown by 10% and by 0.1 s of velocity.
fn fat_bb(bb: &Bb, vel: Vect) -> Bb {
    let x = (bb.r - bb.l) * BB_COEF;
    let y = (bb.t - bb.b) * BB_COEF;
    let vv = vel * BB_COEF;
    Bb {
        l: bb.l + fmin(-x, vv.x),
        b: bb.b + fmin(-y, vv.y),
        r: bb.r + fmax(x, vv.x),
        t: bb.t + fmax(y, vv.y),
    }
}

// ---------------------------------------------------------------------------------------------
// Arbiters (cpArbiter.c) and the space step (cpSpaceStep.c).

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ArbState {
    FirstCollision,
    Normal,
    Cached,
}

#[derive(Clone, Debug)]
struct Arbiter {
    a: usize,
    b: usize,
    n: Vect,
    contacts: [Contact; 2],
    count: usize,
    state: ArbState,
    stamp: u32,
    e: f64,
    u: f64,
    surface_vr: Vect,
}

/// Shape indices: walls 0-3, agent 4, bar 5, stem 6 (their Chipmunk hash ids).
pub const AGENT_SHAPE: usize = 4;
const SHAPES: usize = 7;
/// Body indices.
pub const STATIC: usize = 0;
pub const AGENT: usize = 1;
pub const BLOCK: usize = 2;

/// The Push-T walls: segments of radius 2, in the reference's order.
pub const WALLS: [[[f64; 2]; 2]; 4] = [
    [[5.0, 506.0], [5.0, 5.0]],
    [[5.0, 5.0], [506.0, 5.0]],
    [[506.0, 5.0], [506.0, 506.0]],
    [[5.0, 506.0], [506.0, 506.0]],
];
/// The agent's radius.
pub const AGENT_RADIUS: f64 = 15.0;
const WALL_RADIUS: f64 = 2.0;
const ITERATIONS: usize = 10;
const COLLISION_PERSISTENCE: u32 = 3;

/// `collisionSlop` and `collisionBias` as cpSpaceInit sets them (f32 literals widened).
fn collision_slop() -> f64 {
    0.1f32 as f64
}
fn collision_bias() -> f64 {
    ((1.0f32 - 0.1f32) as f64).powf(60.0)
}

/// A solved contact as pymunk reports it, for checking against the reference.
#[derive(Clone, Copy, Debug)]
pub struct ArbiterReport {
    /// Shape indices (a = agent or wall, b = bar or stem).
    pub shapes: (usize, usize),
    pub n: Vect,
    pub contacts: usize,
}

/// The Push-T space.
#[derive(Clone, Debug)]
pub struct Space {
    pub bodies: [Body; 3],
    shapes: Vec<Shape>,
    trees: Trees,
    /// Leaf update order of the dynamic tree (`cpHashSetEach` over the shapes' hash ids).
    leaf_order: Vec<usize>,
    cached: Vec<Option<Arbiter>>,
    /// This step's arbiters, in solver order (indices into `cached`).
    arbiters: Vec<usize>,
    stamp: u32,
    curr_dt: f64,
    damping: f64,
}

impl Space {
    /// gym-pusht's `_setup`, in its order (the initial trees depend on it): walls, the agent at
    /// (256, 400), the T with its origin at (256, 300) and angle 0.
    pub fn new() -> Space {
        let bodies = [
            Body::new(f64::INFINITY, f64::INFINITY, false), // static: never integrated
            Body::new(f64::INFINITY, f64::INFINITY, true),
            Body::new(1.0, 3000.0, false),
        ];
        let mut space = Space {
            bodies,
            shapes: Vec::new(),
            trees: Trees {
                // Nodes 0..SHAPES are the leaves; inner nodes come after them.
                nodes: vec![
                    Node {
                        bb: Bb {
                            l: 0.0,
                            b: 0.0,
                            r: 0.0,
                            t: 0.0
                        },
                        parent: None,
                        kind: NodeKind::Leaf {
                            stamp: 0,
                            pairs: None
                        },
                    };
                    SHAPES
                ],
                free_nodes: Vec::new(),
                pairs: Vec::new(),
                free_pairs: Vec::new(),
                static_root: None,
                dynamic_root: None,
                stamp: 0,
            },
            leaf_order: Vec::new(),
            cached: Vec::new(),
            arbiters: Vec::new(),
            stamp: 0,
            curr_dt: 0.0,
            damping: 0.0,
        };
        for [a, b] in WALLS {
            let (a, b) = (v(a[0], a[1]), v(b[0], b[1]));
            space.add_shape(
                STATIC,
                Geom::Segment {
                    a,
                    b,
                    n: (b - a).normalize().rperp(),
                    r: WALL_RADIUS,
                    ta: a,
                    tb: b,
                    tn: Vect::default(),
                },
            );
        }
        space.bodies[AGENT].set_position(v(256.0, 400.0));
        space.add_shape(
            AGENT,
            Geom::Circle {
                r: AGENT_RADIUS,
                tc: Vect::default(),
            },
        );
        let block = &mut space.bodies[BLOCK];
        block.cog = v(0.0, 45.0);
        block.set_angle(0.0);
        block.set_position(v(256.0, 300.0));
        for verts in super::geometry::T_BOXES {
            let verts = verts.map(|p| v(p[0], p[1]));
            let planes = box_planes(verts);
            space.add_shape(
                BLOCK,
                Geom::Poly {
                    local: planes,
                    world: planes,
                },
            );
        }
        // cpHashSetEach over the dynamic leaves: 5 bins by hash id, the newest first in a bin.
        let dynamic: Vec<usize> = (0..space.shapes.len())
            .filter(|&i| space.shapes[i].body != STATIC)
            .collect();
        for bin in 0..5 {
            for &i in dynamic.iter().rev() {
                if space.shapes[i].hashid % 5 == bin {
                    space.leaf_order.push(i);
                }
            }
        }
        space
    }

    fn add_shape(&mut self, body: usize, geom: Geom) {
        let i = self.shapes.len();
        let mut shape = Shape {
            body,
            hashid: i as u64,
            bb: Bb {
                l: 0.0,
                b: 0.0,
                r: 0.0,
                t: 0.0,
            },
            geom,
        };
        shape.update(&self.bodies[body].t);
        let is_static = body == STATIC;
        let bb = if is_static {
            shape.bb
        } else {
            fat_bb(&shape.bb, self.bodies[body].v)
        };
        self.shapes.push(shape);
        self.trees.insert(i, bb, is_static);
    }

    /// One `cpSpaceStep(dt)`. Returns the number of contact points solved (what gym-pusht's
    /// post-solve handler counts).
    pub fn step(&mut self, dt: f64) -> usize {
        self.stamp = self.stamp.wrapping_add(1);
        let prev_dt = self.curr_dt;
        self.curr_dt = dt;
        for &i in &self.arbiters {
            if let Some(arb) = &mut self.cached[i] {
                arb.state = ArbState::Normal;
            }
        }
        self.arbiters.clear();

        for b in [AGENT, BLOCK] {
            self.bodies[b].update_position(dt);
        }
        for s in &mut self.shapes {
            if s.body != STATIC {
                s.update(&self.bodies[s.body].t);
            }
        }
        self.reindex_query();

        // Persistence: an arbiter not touched this step is cached, and forgotten after 3 steps.
        for slot in &mut self.cached {
            if let Some(arb) = slot {
                let ticks = self.stamp.wrapping_sub(arb.stamp);
                if ticks >= 1 && arb.state != ArbState::Cached {
                    arb.state = ArbState::Cached;
                }
                if ticks >= COLLISION_PERSISTENCE {
                    *slot = None;
                }
            }
        }

        let slop = collision_slop();
        let bias_coef = 1.0 - collision_bias().powf(dt);
        for &i in &self.arbiters {
            let arb = self.cached[i].as_mut().expect("listed arbiter");
            pre_step(arb, &self.bodies, &self.shapes, dt, slop, bias_coef);
        }
        let damping = self.damping.powf(dt);
        for b in [AGENT, BLOCK] {
            self.bodies[b].update_velocity(damping, dt);
        }
        let dt_coef = if prev_dt == 0.0 { 0.0 } else { dt / prev_dt };
        for &i in &self.arbiters {
            let arb = self.cached[i].as_ref().expect("listed arbiter");
            apply_cached_impulse(arb, &mut self.bodies, &self.shapes, dt_coef);
        }
        for _ in 0..ITERATIONS {
            for &i in &self.arbiters {
                let arb = self.cached[i].as_mut().expect("listed arbiter");
                apply_impulse(arb, &mut self.bodies, &self.shapes);
            }
        }
        self.arbiters
            .iter()
            .map(|&i| self.cached[i].as_ref().map_or(0, |a| a.count))
            .sum()
    }

    /// `cpBBTreeReindexQuery` on the dynamic tree, colliding with `cpSpaceCollideShapes`.
    fn reindex_query(&mut self) {
        let Space {
            bodies,
            shapes,
            trees,
            leaf_order,
            cached,
            arbiters,
            stamp,
            ..
        } = self;
        for &leaf in leaf_order.iter() {
            let shape = &shapes[leaf];
            if !trees.nodes[leaf].bb.contains(&shape.bb) {
                trees.nodes[leaf].bb = fat_bb(&shape.bb, bodies[shape.body].v);
                let root = trees.dynamic_root.expect("dynamic leaves exist");
                let root = trees.subtree_remove(root, leaf);
                trees.dynamic_root = Some(trees.subtree_insert(root, leaf));
                trees.pairs_clear(leaf);
                trees.set_leaf_stamp(leaf, trees.stamp);
            }
        }
        let mut collide = |a: usize, b: usize, id: u32| -> u32 {
            collide_shapes(a, b, id, bodies, shapes, cached, arbiters, *stamp)
        };
        let root = trees.dynamic_root.expect("dynamic leaves exist");
        trees.mark_subtree(root, &mut collide);
        trees.stamp = trees.stamp.wrapping_add(1);
    }

    /// The contacts of the last step's solved arbiters, as pymunk's debug draw sees them:
    /// `(point on a, point on b, normal)` with the bodies' current positions.
    pub fn contacts(&self) -> Vec<(Vect, Vect, Vect)> {
        let mut out = Vec::new();
        for arb in self
            .arbiters
            .iter()
            .filter_map(|&i| self.cached[i].as_ref())
        {
            let (a, b) = (
                &self.bodies[self.shapes[arb.a].body],
                &self.bodies[self.shapes[arb.b].body],
            );
            for c in &arb.contacts[..arb.count] {
                out.push((a.p + c.r1, b.p + c.r2, arb.n));
            }
        }
        out
    }

    /// The arbiters solved in the last step, in solver order.
    pub fn arbiters(&self) -> Vec<ArbiterReport> {
        self.arbiters
            .iter()
            .filter_map(|&i| self.cached[i].as_ref())
            .map(|a| ArbiterReport {
                shapes: (a.a, a.b),
                n: a.n,
                contacts: a.count,
            })
            .collect()
    }
}

impl Default for Space {
    fn default() -> Self {
        Space::new()
    }
}

/// `cpSpaceCollideShapes`.
#[allow(clippy::too_many_arguments)]
fn collide_shapes(
    a: usize,
    b: usize,
    id: u32,
    bodies: &[Body; 3],
    shapes: &[Shape],
    cached: &mut Vec<Option<Arbiter>>,
    arbiters: &mut Vec<usize>,
    stamp: u32,
) -> u32 {
    let (sa, sb) = (&shapes[a], &shapes[b]);
    if !sa.bb.intersects(&sb.bb) || sa.body == sb.body {
        return id;
    }
    // Pairs of two infinite-mass bodies (agent-wall) are never solved: skip their narrow phase.
    if bodies[sa.body].m_inv == 0.0 && bodies[sb.body].m_inv == 0.0 {
        return id;
    }
    let (a, b) = if sa.geom.type_order() > sb.geom.type_order() {
        (b, a)
    } else {
        (a, b)
    };
    let mut id = id;
    let info = collide(&shapes[a], &shapes[b], &mut id);
    if info.count == 0 {
        return id;
    }
    let key = (a.min(b), a.max(b));
    let slot = match cached.iter().position(|s| {
        s.as_ref()
            .is_some_and(|x| (x.a.min(x.b), x.a.max(x.b)) == key)
    }) {
        Some(i) => i,
        None => {
            let arb = Arbiter {
                a,
                b,
                n: Vect::default(),
                contacts: [Contact::default(); 2],
                count: 0,
                state: ArbState::FirstCollision,
                stamp: 0,
                e: 0.0,
                u: 0.0,
                surface_vr: Vect::default(),
            };
            match cached.iter().position(Option::is_none) {
                Some(i) => {
                    cached[i] = Some(arb);
                    i
                }
                None => {
                    cached.push(Some(arb));
                    cached.len() - 1
                }
            }
        }
    };
    let arb = cached[slot].as_mut().expect("just found");
    // cpArbiterUpdate: relative offsets, impulses carried over by contact hash.
    let (pa, pb) = (bodies[shapes[a].body].p, bodies[shapes[b].body].p);
    let mut contacts = [Contact::default(); 2];
    for (con, &(p1, p2, hash)) in contacts.iter_mut().zip(&info.points[..info.count]) {
        con.r1 = p1 - pa;
        con.r2 = p2 - pb;
        con.hash = hash;
        for old in &arb.contacts[..arb.count] {
            if con.hash == old.hash {
                con.jn_acc = old.jn_acc;
                con.jt_acc = old.jt_acc;
            }
        }
    }
    arb.a = a;
    arb.b = b;
    arb.contacts = contacts;
    arb.count = info.count;
    arb.n = info.n;
    // Every shape has elasticity and friction 0, and no surface velocity.
    arb.e = 0.0 * 0.0;
    arb.u = 0.0 * 0.0;
    let sv = Vect::default() - Vect::default();
    arb.surface_vr = sv - info.n * sv.dot(info.n);
    if arb.state == ArbState::Cached {
        arb.state = ArbState::FirstCollision;
    }
    arbiters.push(slot);
    arb.stamp = stamp;
    id
}

fn k_scalar_body(body: &Body, r: Vect, n: Vect) -> f64 {
    let rcn = r.cross(n);
    body.m_inv + body.i_inv * rcn * rcn
}

fn relative_velocity(a: &Body, b: &Body, r1: Vect, r2: Vect) -> Vect {
    let v1 = a.v + r1.perp() * a.w;
    let v2 = b.v + r2.perp() * b.w;
    v2 - v1
}

/// The two distinct bodies of an arbiter, mutably.
fn two_bodies(bodies: &mut [Body; 3], a: usize, b: usize) -> (&mut Body, &mut Body) {
    let [x, y, z] = bodies;
    let mut refs = [Some(x), Some(y), Some(z)];
    let ra = refs[a].take().expect("body index");
    let rb = refs[b]
        .take()
        .expect("an arbiter joins two distinct bodies");
    (ra, rb)
}

fn pre_step(
    arb: &mut Arbiter,
    bodies: &[Body; 3],
    shapes: &[Shape],
    dt: f64,
    slop: f64,
    bias: f64,
) {
    let (a, b) = (&bodies[shapes[arb.a].body], &bodies[shapes[arb.b].body]);
    let n = arb.n;
    let body_delta = b.p - a.p;
    for con in &mut arb.contacts[..arb.count] {
        con.n_mass = 1.0 / (k_scalar_body(a, con.r1, n) + k_scalar_body(b, con.r2, n));
        con.t_mass =
            1.0 / (k_scalar_body(a, con.r1, n.perp()) + k_scalar_body(b, con.r2, n.perp()));
        let dist = ((con.r2 - con.r1) + body_delta).dot(n);
        con.bias = -bias * fmin(0.0, dist + slop) / dt;
        con.j_bias = 0.0;
        con.bounce = relative_velocity(a, b, con.r1, con.r2).dot(n) * arb.e;
    }
}

fn apply_cached_impulse(arb: &Arbiter, bodies: &mut [Body; 3], shapes: &[Shape], dt_coef: f64) {
    if arb.state == ArbState::FirstCollision {
        return;
    }
    let (a, b) = two_bodies(bodies, shapes[arb.a].body, shapes[arb.b].body);
    for con in &arb.contacts[..arb.count] {
        let j = arb.n.rotate(v(con.jn_acc, con.jt_acc)) * dt_coef;
        a.apply_impulse(-j, con.r1);
        b.apply_impulse(j, con.r2);
    }
}

fn apply_impulse(arb: &mut Arbiter, bodies: &mut [Body; 3], shapes: &[Shape]) {
    let (a, b) = two_bodies(bodies, shapes[arb.a].body, shapes[arb.b].body);
    let (n, surface_vr, friction) = (arb.n, arb.surface_vr, arb.u);
    for con in &mut arb.contacts[..arb.count] {
        let (n_mass, r1, r2) = (con.n_mass, con.r1, con.r2);
        let vb1 = a.v_bias + r1.perp() * a.w_bias;
        let vb2 = b.v_bias + r2.perp() * b.w_bias;
        let vr = relative_velocity(a, b, r1, r2) + surface_vr;
        let vbn = (vb2 - vb1).dot(n);
        let vrn = vr.dot(n);
        let vrt = vr.dot(n.perp());
        let jbn = (con.bias - vbn) * n_mass;
        let jbn_old = con.j_bias;
        con.j_bias = fmax(jbn_old + jbn, 0.0);
        let jn = -(con.bounce + vrn) * n_mass;
        let jn_old = con.jn_acc;
        con.jn_acc = fmax(jn_old + jn, 0.0);
        let jt_max = friction * con.jn_acc;
        let jt = -vrt * con.t_mass;
        let jt_old = con.jt_acc;
        con.jt_acc = fclamp(jt_old + jt, -jt_max, jt_max);
        let jb = n * (con.j_bias - jbn_old);
        a.apply_bias_impulse(-jb, r1);
        b.apply_bias_impulse(jb, r2);
        let j = n.rotate(v(con.jn_acc - jn_old, con.jt_acc - jt_old));
        a.apply_impulse(-j, r1);
        b.apply_impulse(j, r2);
    }
}
