//! Work spread over all cores: one item at a time from a shared counter, results in order.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::Result;

/// `f` over `items` on every core, in input order. The first error stops the remaining work
/// and is returned.
pub fn par_map<T: Sync, R: Send>(
    items: &[T],
    progress: Option<&indicatif::ProgressBar>,
    f: impl Fn(&T) -> Result<R> + Sync,
) -> Result<Vec<R>> {
    let next = AtomicUsize::new(0);
    let results = Mutex::new(Vec::with_capacity(items.len()));
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(items.len().max(1));
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(item) = items.get(i) else { break };
                let r = f(item);
                if r.is_err() {
                    next.store(items.len(), Ordering::Relaxed);
                }
                results
                    .lock()
                    .expect("no panic holds the lock")
                    .push((i, r));
                if let Some(p) = progress {
                    p.inc(1);
                }
            });
        }
    });
    let mut results = results.into_inner().expect("threads joined");
    results.sort_by_key(|r| r.0);
    results.into_iter().map(|(_, r)| r).collect()
}
