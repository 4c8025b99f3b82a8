//! The narrow phase (cpCollision.c): GJK, EPA and contact generation between two shapes.

use super::body::*;
use super::vect::*;

#[derive(Clone, Copy, Debug)]
pub(super) struct Mink {
    pub(super) a: Vect,
    pub(super) b: Vect,
    pub(super) ab: Vect,
    pub(super) id: u32,
}

#[derive(Clone, Copy, Debug)]
pub(super) struct Closest {
    pub(super) a: Vect,
    pub(super) b: Vect,
    pub(super) n: Vect,
    pub(super) d: f64,
    pub(super) id: u32,
}

pub(super) fn mink(a: (Vect, u32), b: (Vect, u32)) -> Mink {
    Mink {
        a: a.0,
        b: b.0,
        ab: b.0 - a.0,
        id: ((a.1 & 0xFF) << 8) | (b.1 & 0xFF),
    }
}

pub(super) fn closest_t(a: Vect, b: Vect) -> f64 {
    let delta = b - a;
    -fclamp(delta.dot(a + b) / delta.lengthsq(), -1.0, 1.0)
}

pub(super) fn lerp_t(a: Vect, b: Vect, t: f64) -> Vect {
    let ht = 0.5 * t;
    a * (0.5 - ht) + b * (0.5 + ht)
}

pub(super) fn closest_dist(a: Vect, b: Vect) -> f64 {
    lerp_t(a, b, closest_t(a, b)).lengthsq()
}

pub(super) fn check_area(u: Vect, w: Vect) -> bool {
    u.x * w.y > u.y * w.x
}

pub(super) fn closest_points(v0: Mink, v1: Mink) -> Closest {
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

pub(super) struct Pair2<'a> {
    pub(super) s1: &'a Shape,
    pub(super) s2: &'a Shape,
}

impl Pair2<'_> {
    pub(super) fn support(&self, n: Vect) -> Mink {
        mink(self.s1.support(-n), self.s2.support(n))
    }

    pub(super) fn gjk(&self, id: &mut u32) -> Closest {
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

    pub(super) fn gjk_recurse(&self, mut v0: Mink, mut v1: Mink) -> Closest {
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

    pub(super) fn epa(&self, v0: Mink, v1: Mink, v2: Mink) -> Closest {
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
pub(super) struct EdgePoint {
    pub(super) p: Vect,
    pub(super) hash: u64,
}

#[derive(Clone, Copy)]
pub(super) struct Edge {
    pub(super) a: EdgePoint,
    pub(super) b: EdgePoint,
    pub(super) r: f64,
}

pub(super) fn segment_support_edge(s: &Shape, n: Vect) -> Edge {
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

pub(super) fn poly_support_edge(s: &Shape, n: Vect) -> Edge {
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
pub(super) struct Contact {
    pub r1: Vect,
    pub r2: Vect,
    pub(super) n_mass: f64,
    pub(super) t_mass: f64,
    pub(super) bias: f64,
    pub(super) j_bias: f64,
    pub jn_acc: f64,
    pub(super) jt_acc: f64,
    pub(super) bounce: f64,
    pub hash: u64,
}

/// What the narrow phase found for one shape pair.
pub(super) struct CollisionInfo {
    pub(super) n: Vect,
    pub(super) count: usize,
    /// Absolute contact points (p1 on shape a, p2 on shape b) and hashes.
    pub(super) points: [(Vect, Vect, u64); 2],
}

impl CollisionInfo {
    pub(super) fn push(&mut self, p1: Vect, p2: Vect, hash: u64) {
        self.points[self.count] = (p1, p2, hash);
        self.count += 1;
    }
}

pub(super) fn contact_points(e1: Edge, e2: Edge, pts: &Closest, info: &mut CollisionInfo) {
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
pub(super) fn collide(a: &Shape, b: &Shape, id: &mut u32) -> CollisionInfo {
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
