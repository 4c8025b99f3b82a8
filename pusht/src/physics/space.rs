//! Arbiters (cpArbiter.c) and the space step (cpSpaceStep.c).

use super::body::*;
use super::broad::*;
use super::narrow::*;
use super::vect::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum ArbState {
    FirstCollision,
    Normal,
    Cached,
}

#[derive(Clone, Debug)]
pub(super) struct Arbiter {
    pub(super) a: usize,
    pub(super) b: usize,
    pub(super) n: Vect,
    pub(super) contacts: [Contact; 2],
    pub(super) count: usize,
    pub(super) state: ArbState,
    pub(super) stamp: u32,
    pub(super) e: f64,
    pub(super) u: f64,
    pub(super) surface_vr: Vect,
}

/// Shape indices: walls 0-3, agent 4, bar 5, stem 6 (their Chipmunk hash ids).
pub const AGENT_SHAPE: usize = 4;
pub(super) const SHAPES: usize = 7;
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
pub(super) const WALL_RADIUS: f64 = 2.0;
pub(super) const ITERATIONS: usize = 10;
pub(super) const COLLISION_PERSISTENCE: u32 = 3;

/// `collisionSlop` and `collisionBias` as cpSpaceInit sets them (f32 literals widened).
pub(super) fn collision_slop() -> f64 {
    0.1f32 as f64
}
pub(super) fn collision_bias() -> f64 {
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
    pub(super) shapes: Vec<Shape>,
    pub(super) trees: Trees,
    /// Leaf update order of the dynamic tree (`cpHashSetEach` over the shapes' hash ids).
    pub(super) leaf_order: Vec<usize>,
    pub(super) cached: Vec<Option<Arbiter>>,
    /// This step's arbiters, in solver order (indices into `cached`).
    pub(super) arbiters: Vec<usize>,
    pub(super) stamp: u32,
    pub(super) curr_dt: f64,
    pub(super) damping: f64,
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
        for verts in crate::geometry::T_BOXES {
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

    pub(super) fn add_shape(&mut self, body: usize, geom: Geom) {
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
    pub(super) fn reindex_query(&mut self) {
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
        let world = World {
            bodies,
            shapes,
            stamp: *stamp,
        };
        let mut lists = ArbiterLists { cached, arbiters };
        let mut collide =
            |a: usize, b: usize, id: u32| -> u32 { collide_shapes(a, b, id, &world, &mut lists) };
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

/// What [`collide_shapes`] reads of the space: its bodies and shapes as they stand, and the
/// step's stamp (`cpSpace`'s `stamp`) that a touched arbiter takes.
#[derive(Clone, Copy, Debug)]
pub(super) struct World<'s> {
    /// The bodies (`STATIC`, `AGENT`, `BLOCK`), read for their masses and positions.
    pub(super) bodies: &'s [Body; 3],
    /// The shapes by index, with this step's bounding boxes.
    pub(super) shapes: &'s [Shape],
    /// The step's stamp.
    pub(super) stamp: u32,
}

/// What [`collide_shapes`] writes: the arbiter cache (`cpSpace`'s `cachedArbiters`, one slot a
/// touching pair, kept across steps) and this step's arbiters (`arbiters`, indices into
/// `cached` in solver order).
#[derive(Debug)]
pub(super) struct ArbiterLists<'s> {
    /// The arbiter cache: a new pair takes the first free slot, or a new one at the end.
    pub(super) cached: &'s mut Vec<Option<Arbiter>>,
    /// This step's arbiters: each colliding pair's slot is pushed once it is updated.
    pub(super) arbiters: &'s mut Vec<usize>,
}

/// `cpSpaceCollideShapes`: collides shapes `a` and `b` of `world` (collision id `id`, returned
/// advanced), updating or creating their arbiter in `lists`.
pub(super) fn collide_shapes(
    a: usize,
    b: usize,
    id: u32,
    world: &World<'_>,
    lists: &mut ArbiterLists<'_>,
) -> u32 {
    let World {
        bodies,
        shapes,
        stamp,
    } = *world;
    let ArbiterLists { cached, arbiters } = lists;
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

pub(super) fn k_scalar_body(body: &Body, r: Vect, n: Vect) -> f64 {
    let rcn = r.cross(n);
    body.m_inv + body.i_inv * rcn * rcn
}

pub(super) fn relative_velocity(a: &Body, b: &Body, r1: Vect, r2: Vect) -> Vect {
    let v1 = a.v + r1.perp() * a.w;
    let v2 = b.v + r2.perp() * b.w;
    v2 - v1
}

/// The two distinct bodies of an arbiter, mutably.
pub(super) fn two_bodies(bodies: &mut [Body; 3], a: usize, b: usize) -> (&mut Body, &mut Body) {
    let [x, y, z] = bodies;
    let mut refs = [Some(x), Some(y), Some(z)];
    let ra = refs[a].take().expect("body index");
    let rb = refs[b]
        .take()
        .expect("an arbiter joins two distinct bodies");
    (ra, rb)
}

pub(super) fn pre_step(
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

pub(super) fn apply_cached_impulse(
    arb: &Arbiter,
    bodies: &mut [Body; 3],
    shapes: &[Shape],
    dt_coef: f64,
) {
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

pub(super) fn apply_impulse(arb: &mut Arbiter, bodies: &mut [Body; 3], shapes: &[Shape]) {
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
