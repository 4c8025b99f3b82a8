//! Bodies and shapes (cpBody.c, cpShape.c, cpPolyShape.c): the agent circle, the T's two boxes
//! and the wall segments, with their cached world geometry.

use super::vect::*;

/// A rigid body: `p` is the world centre of gravity.
#[derive(Clone, Debug)]
pub struct Body {
    pub p: Vect,
    pub v: Vect,
    pub a: f64,
    pub w: f64,
    pub(super) v_bias: Vect,
    pub(super) w_bias: f64,
    pub(super) cog: Vect,
    pub(super) m_inv: f64,
    pub(super) i_inv: f64,
    pub(super) kinematic: bool,
    pub(super) t: Transform,
}

impl Body {
    pub(super) fn new(mass: f64, moment: f64, kinematic: bool) -> Body {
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

    pub(super) fn set_transform(&mut self) {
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

    pub(super) fn update_position(&mut self, dt: f64) {
        self.p = self.p + (self.v + self.v_bias) * dt;
        self.a += (self.w + self.w_bias) * dt;
        self.set_transform();
        self.v_bias = Vect::default();
        self.w_bias = 0.0;
    }

    pub(super) fn update_velocity(&mut self, damping: f64, dt: f64) {
        if self.kinematic {
            return;
        }
        // Gravity and forces are zero in this scene; the formula is kept for its signed zeros.
        let (gravity, f, torque) = (Vect::default(), Vect::default(), 0.0);
        self.v = self.v * damping + (gravity + f * self.m_inv) * dt;
        self.w = self.w * damping + torque * self.i_inv * dt;
    }

    pub(super) fn apply_impulse(&mut self, j: Vect, r: Vect) {
        self.v = self.v + j * self.m_inv;
        self.w += self.i_inv * r.cross(j);
    }

    pub(super) fn apply_bias_impulse(&mut self, j: Vect, r: Vect) {
        self.v_bias = self.v_bias + j * self.m_inv;
        self.w_bias += self.i_inv * r.cross(j);
    }
}

/// Shape kinds, in Chipmunk's type order (collision pairs are sorted by it).
#[derive(Clone, Debug)]
pub(super) enum Geom {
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
    pub(super) fn type_order(&self) -> u8 {
        match self {
            Geom::Circle { .. } => 0,
            Geom::Segment { .. } => 1,
            Geom::Poly { .. } => 2,
        }
    }
}

#[derive(Clone, Debug)]
pub(super) struct Shape {
    pub(super) body: usize,
    pub(super) hashid: u64,
    pub(super) bb: Bb,
    pub(super) geom: Geom,
}

impl Shape {
    /// `cpShapeUpdate`: world geometry and the exact bounding box.
    pub(super) fn update(&mut self, t: &Transform) {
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
    pub(super) fn support(&self, n: Vect) -> (Vect, u32) {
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
    pub(super) fn point(&self, i: u32) -> (Vect, u32) {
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

pub(super) fn poly_support_index(world: &[(Vect, Vect); 4], n: Vect) -> usize {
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

pub(super) fn box_planes(verts: [Vect; 4]) -> [(Vect, Vect); 4] {
    std::array::from_fn(|i| {
        let (a, b) = (verts[(i + 3) % 4], verts[i]);
        (b, (b - a).rperp().normalize())
    })
}
