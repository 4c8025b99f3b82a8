//! Chipmunk's vector, transform and bounding-box helpers (cpVect.h, cpTransform.h, cpBB.h),
//! with its rounding.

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
    pub(super) fn dot(self, o: Vect) -> f64 {
        self.x * o.x + self.y * o.y
    }
    pub(super) fn cross(self, o: Vect) -> f64 {
        self.x * o.y - self.y * o.x
    }
    pub(super) fn perp(self) -> Vect {
        v(-self.y, self.x)
    }
    pub(super) fn rperp(self) -> Vect {
        v(self.y, -self.x)
    }
    pub(super) fn rotate(self, o: Vect) -> Vect {
        v(self.x * o.x - self.y * o.y, self.x * o.y + self.y * o.x)
    }
    pub(super) fn lengthsq(self) -> f64 {
        self.dot(self)
    }
    pub(super) fn length(self) -> f64 {
        self.dot(self).sqrt()
    }
    /// `cpvnormalize`: not exactly unit length, and that matters for the bits.
    pub(super) fn normalize(self) -> Vect {
        self * (1.0 / (self.length() + f64::MIN_POSITIVE))
    }
    pub(super) fn lerp(self, o: Vect, t: f64) -> Vect {
        self * (1.0 - t) + o * t
    }
}

// Chipmunk's comparisons, not f64::max/min: they differ on NaN and signed zeros.
pub(super) fn fmax(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}
pub(super) fn fmin(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}
pub(super) fn fclamp(f: f64, lo: f64, hi: f64) -> f64 {
    fmin(fmax(f, lo), hi)
}
pub(super) fn fclamp01(f: f64) -> f64 {
    fmax(0.0, fmin(f, 1.0))
}

/// `CP_HASH_PAIR`.
pub(super) fn hash_pair(a: u64, b: u64) -> u64 {
    a.wrapping_mul(3_344_921_057) ^ b.wrapping_mul(3_344_921_057)
}

/// An affine transform (`cpTransform`).
#[derive(Clone, Copy, Debug)]
pub(super) struct Transform {
    pub(super) a: f64,
    pub(super) b: f64,
    pub(super) c: f64,
    pub(super) d: f64,
    pub(super) tx: f64,
    pub(super) ty: f64,
}

impl Transform {
    pub(super) const IDENTITY: Transform = Transform {
        a: 1.0,
        b: 0.0,
        c: 0.0,
        d: 1.0,
        tx: 0.0,
        ty: 0.0,
    };
    pub(super) fn point(&self, p: Vect) -> Vect {
        v(
            self.a * p.x + self.c * p.y + self.tx,
            self.b * p.x + self.d * p.y + self.ty,
        )
    }
    pub(super) fn vect(&self, p: Vect) -> Vect {
        v(self.a * p.x + self.c * p.y, self.b * p.x + self.d * p.y)
    }
}

/// An axis-aligned box (`cpBB`): left, bottom, right, top.
#[derive(Clone, Copy, Debug)]
pub(super) struct Bb {
    pub(super) l: f64,
    pub(super) b: f64,
    pub(super) r: f64,
    pub(super) t: f64,
}

impl Bb {
    pub(super) fn intersects(&self, o: &Bb) -> bool {
        self.l <= o.r && o.l <= self.r && self.b <= o.t && o.b <= self.t
    }
    pub(super) fn contains(&self, o: &Bb) -> bool {
        self.l <= o.l && self.r >= o.r && self.b <= o.b && self.t >= o.t
    }
    pub(super) fn merge(&self, o: &Bb) -> Bb {
        Bb {
            l: fmin(self.l, o.l),
            b: fmin(self.b, o.b),
            r: fmax(self.r, o.r),
            t: fmax(self.t, o.t),
        }
    }
    pub(super) fn area(&self) -> f64 {
        (self.r - self.l) * (self.t - self.b)
    }
    pub(super) fn merged_area(&self, o: &Bb) -> f64 {
        (fmax(self.r, o.r) - fmin(self.l, o.l)) * (fmax(self.t, o.t) - fmin(self.b, o.b))
    }
    pub(super) fn proximity(&self, o: &Bb) -> f64 {
        (self.l + self.r - o.l - o.r).abs() + (self.b + self.t - o.b - o.t).abs()
    }
    pub(super) fn center(&self) -> Vect {
        v(self.l, self.b).lerp(v(self.r, self.t), 0.5)
    }
}
