//! The broad phase (cpBBTree.c): it fixes the order in which pairs collide, and so the solver
//! order.

use super::vect::*;

#[derive(Clone, Copy, Debug)]
pub(super) struct Thread {
    pub(super) prev: Option<usize>,
    pub(super) leaf: usize,
    pub(super) next: Option<usize>,
}

#[derive(Clone, Copy, Debug)]
pub(super) struct TreePair {
    pub(super) a: Thread,
    pub(super) b: Thread,
    pub(super) id: u32,
}

#[derive(Clone, Copy, Debug)]
pub(super) enum NodeKind {
    Leaf { stamp: u32, pairs: Option<usize> },
    Inner { a: usize, b: usize },
}

#[derive(Clone, Copy, Debug)]
pub(super) struct Node {
    pub(super) bb: Bb,
    pub(super) parent: Option<usize>,
    pub(super) kind: NodeKind,
}

/// The static and the dynamic tree in one arena. Node `i < SHAPES` is the leaf of shape `i`.
#[derive(Clone, Debug)]
pub(super) struct Trees {
    pub(super) nodes: Vec<Node>,
    pub(super) free_nodes: Vec<usize>,
    pub(super) pairs: Vec<TreePair>,
    pub(super) free_pairs: Vec<usize>,
    pub(super) static_root: Option<usize>,
    pub(super) dynamic_root: Option<usize>,
    /// The dynamic tree's stamp, which the static tree shares.
    pub(super) stamp: u32,
}

/// The margin factor of the dynamic tree's fat boxes (`0.1f` widened to f64).
pub(super) const BB_COEF: f64 = 0.1f32 as f64;

impl Trees {
    pub(super) fn leaf_stamp(&self, n: usize) -> u32 {
        match self.nodes[n].kind {
            NodeKind::Leaf { stamp, .. } => stamp,
            NodeKind::Inner { .. } => unreachable!("not a leaf"),
        }
    }
    pub(super) fn set_leaf_stamp(&mut self, n: usize, s: u32) {
        if let NodeKind::Leaf { stamp, .. } = &mut self.nodes[n].kind {
            *stamp = s;
        }
    }
    pub(super) fn leaf_pairs(&self, n: usize) -> Option<usize> {
        match self.nodes[n].kind {
            NodeKind::Leaf { pairs, .. } => pairs,
            NodeKind::Inner { .. } => unreachable!("not a leaf"),
        }
    }
    pub(super) fn set_leaf_pairs(&mut self, n: usize, p: Option<usize>) {
        if let NodeKind::Leaf { pairs, .. } = &mut self.nodes[n].kind {
            *pairs = p;
        }
    }
    pub(super) fn children(&self, n: usize) -> Option<(usize, usize)> {
        match self.nodes[n].kind {
            NodeKind::Inner { a, b } => Some((a, b)),
            NodeKind::Leaf { .. } => None,
        }
    }
    pub(super) fn set_child(&mut self, node: usize, first: bool, child: usize) {
        if let NodeKind::Inner { a, b } = &mut self.nodes[node].kind {
            if first {
                *a = child;
            } else {
                *b = child;
            }
        }
        self.nodes[child].parent = Some(node);
    }

    pub(super) fn new_inner(&mut self, a: usize, b: usize) -> usize {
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

    pub(super) fn subtree_insert(&mut self, sub: Option<usize>, leaf: usize) -> usize {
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

    pub(super) fn other(&self, node: usize, child: usize) -> usize {
        let (a, b) = self.children(node).expect("inner node");
        if a == child {
            b
        } else {
            a
        }
    }

    pub(super) fn subtree_remove(&mut self, sub: usize, leaf: usize) -> Option<usize> {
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

    pub(super) fn thread_of_mut(&mut self, pair: usize, leaf: usize) -> &mut Thread {
        let p = &mut self.pairs[pair];
        if p.a.leaf == leaf {
            &mut p.a
        } else {
            &mut p.b
        }
    }

    pub(super) fn pair_insert(&mut self, a: usize, b: usize) {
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

    pub(super) fn thread_unlink(&mut self, t: Thread) {
        if let Some(n) = t.next {
            self.thread_of_mut(n, t.leaf).prev = t.prev;
        }
        match t.prev {
            Some(p) => self.thread_of_mut(p, t.leaf).next = t.next,
            None => self.set_leaf_pairs(t.leaf, t.next),
        }
    }

    pub(super) fn pairs_clear(&mut self, leaf: usize) {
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
    pub(super) fn mark_leaf_query(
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

    pub(super) fn mark_leaf(
        &mut self,
        leaf: usize,
        collide: &mut dyn FnMut(usize, usize, u32) -> u32,
    ) {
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

    pub(super) fn mark_subtree(
        &mut self,
        sub: usize,
        collide: &mut dyn FnMut(usize, usize, u32) -> u32,
    ) {
        match self.children(sub) {
            None => self.mark_leaf(sub, collide),
            Some((a, b)) => {
                self.mark_subtree(a, collide);
                self.mark_subtree(b, collide);
            }
        }
    }

    /// `cpBBTreeInsert` of shape `leaf` with box `bb`, into the static or the dynamic tree.
    pub(super) fn insert(&mut self, leaf: usize, bb: Bb, is_static: bool) {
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
pub(super) fn fat_bb(bb: &Bb, vel: Vect) -> Bb {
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
