//! Parallel loops that stay on the calling thread when the work is small. The trainer's thread
//! is not one of rayon's workers, so every parallel call hands its work to the pool and waits
//! on a futex; for the U-Net's small layers that hand-off costs more than the second core
//! saves (docs/training-speed.md).

use rayon::prelude::*;

/// Work (multiply-adds, or element operations) below which a loop runs here.
pub const PARALLEL_MIN_WORK: usize = 1 << 21;

/// `f(scratch, index, chunk)` over the `size`-long chunks of `out`, with one `init()` scratch
/// per thread.
pub fn each_chunk<S>(
    out: &mut [f32],
    size: usize,
    work: usize,
    init: impl Fn() -> S + Sync + Send,
    f: impl Fn(&mut S, usize, &mut [f32]) + Sync + Send,
) {
    if work >= PARALLEL_MIN_WORK {
        out.par_chunks_mut(size)
            .enumerate()
            .for_each_init(init, |s, (i, c)| f(s, i, c));
    } else {
        let mut s = init();
        for (i, c) in out.chunks_mut(size).enumerate() {
            f(&mut s, i, c);
        }
    }
}

/// `step` folded over `0..n` from `init()` (once per thread), the threads' results combined
/// by `merge`.
pub fn fold<A: Send>(
    n: usize,
    work: usize,
    init: impl Fn() -> A + Sync + Send,
    step: impl Fn(A, usize) -> A + Sync + Send,
    merge: impl Fn(A, A) -> A + Sync + Send,
) -> A {
    if work >= PARALLEL_MIN_WORK {
        (0..n)
            .into_par_iter()
            .fold(&init, &step)
            .reduce(&init, &merge)
    } else {
        (0..n).fold(init(), step)
    }
}
