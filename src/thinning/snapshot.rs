//! Snapshots of the whole thinning state (pages, heaps, counters, phase)
//! between distance buckets, written to and resumed from a [`Snapshots`].

use std::collections::BinaryHeap;
use std::sync::atomic::Ordering::Relaxed;
use std::sync::Mutex;

use crate::tiles::Snapshots;
use crate::tree::Coord;

use super::pages::{Bits, Grid, LAYERS};
use super::ThinStats;

/// A [`Snapshots`] and when it last took a snapshot.
pub(super) struct Snapshotter<'a> {
    pub(super) to: &'a dyn Snapshots,
    pub(super) last: std::time::Instant,
}

/// The layout of a thinning snapshot: record 0 a header (written last, so
/// a snapshot without one is incomplete), record 1 the full-page flags,
/// then the allocated pages and the heaps in chunks.
pub(super) struct Snapshot;

const SNAPSHOT_MAGIC: u32 = u32::from_le_bytes(*b"MZTH");
const SNAPSHOT_VERSION: u32 = 1;
/// Words of the header: magic, version, phase, the domain box (6), the
/// bucket width, then as u64: pages, tiles, the end of the page records,
/// the end of all records, the two peaks and six counters.
const SNAPSHOT_HEADER_WORDS: usize = 10 + 2 * 12;
/// Pages per snapshot record (about 2 MiB), and heap keys (8 MiB).
const SNAPSHOT_PAGES: usize = 2048;
const SNAPSHOT_KEYS: usize = 1 << 20;

fn push64(w: &mut Vec<u32>, v: u64) {
    w.extend([v as u32, (v >> 32) as u32]);
}

fn take64(w: &[u32], at: &mut usize) -> Option<u64> {
    let v = *w.get(*at)? as u64 | (*w.get(*at + 1)? as u64) << 32;
    *at += 2;
    Some(v)
}

impl Snapshot {
    /// Writes the state of `g` between two buckets of phase `phase`.
    pub(super) fn save(g: &Grid, to: &dyn Snapshots, stats: &ThinStats, phase: u32, queues: &[Mutex<BinaryHeap<u64>>]) {
        let write = || -> bool {
            if !to.begin() {
                return false;
            }
            let mut full = vec![0u32; g.pages.len().div_ceil(32)];
            for (p, f) in g.full.iter().enumerate() {
                full[p / 32] |= (f.load(Relaxed) as u32) << (p % 32);
            }
            if !to.put(1, &full) {
                return false;
            }
            drop(full);
            let mut next = 2;
            let mut w = vec![0];
            let mut flush = |w: &mut Vec<u32>, last: bool| -> bool {
                if w[0] == 0 || (!last && w[0] < SNAPSHOT_PAGES as u32) {
                    return true;
                }
                let ok = to.put(next, w);
                next += 1;
                w.clear();
                w.push(0);
                ok
            };
            for p in 0..g.pages.len() {
                let Some(page) = g.page(p) else { continue };
                push64(&mut w, p as u64);
                let mask = (1..4).filter(|&l| page.layer(LAYERS[l]).is_some()).fold(0, |m, l| m | 1 << l);
                w.push(mask);
                for l in (0..4).filter(|&l| l == 0 || mask >> l & 1 == 1) {
                    for word in page.layer(LAYERS[l]).expect("layer in the mask") {
                        push64(&mut w, word.load(Relaxed));
                    }
                }
                w[0] += 1;
                if !flush(&mut w, false) {
                    return false;
                }
            }
            if !flush(&mut w, true) {
                return false;
            }
            let pages_end = next;
            let mut keys = 0;
            for (t, q) in queues.iter().enumerate() {
                let heap = q.lock().expect("thinning heap");
                if heap.is_empty() {
                    continue;
                }
                push64(&mut w, t as u64);
                w.push(heap.len() as u32);
                for &k in heap.iter() {
                    push64(&mut w, k);
                }
                w[0] += 1;
                keys += heap.len();
                if keys >= SNAPSHOT_KEYS {
                    keys = 0;
                    if !to.put(next, &w) {
                        return false;
                    }
                    next += 1;
                    w.clear();
                    w.push(0);
                }
            }
            if w[0] > 0 {
                if !to.put(next, &w) {
                    return false;
                }
                next += 1;
            }
            let mut h = vec![SNAPSHOT_MAGIC, SNAPSHOT_VERSION, phase];
            let (lo, hi) = g.domain_box;
            h.extend(lo.iter().chain(&hi).map(|&v| v as u32));
            h.push(g.step.to_bits());
            for v in [g.pages.len(), queues.len(), pages_end as usize, next as usize] {
                push64(&mut h, v as u64);
            }
            for v in [g.peak.load(Relaxed), g.peak_bytes.load(Relaxed)] {
                push64(&mut h, v as u64);
            }
            for v in [stats.domain, stats.anchors, stats.deleted, stats.deleted_second, stats.frozen, stats.pops] {
                push64(&mut h, v);
            }
            to.put(0, &h) && to.finish()
        };
        // Best effort: a snapshot that could not be written is skipped.
        let _ = write();
    }

    /// The state of the last complete snapshot in `from`, if it is of a
    /// run on the domain box `lo..=hi` with buckets `step` wide: the grid,
    /// the counters, the phase and its heap keys (one list per tile).
    pub(super) fn load(from: &dyn Snapshots, lo: Coord, hi: Coord, step: f32) -> Option<(Grid, ThinStats, u32, Vec<Vec<u64>>)> {
        let h = from.record(0)?;
        if h.len() != SNAPSHOT_HEADER_WORDS || h[0] != SNAPSHOT_MAGIC || h[1] != SNAPSHOT_VERSION || !(1..=2).contains(&h[2]) {
            return None;
        }
        let phase = h[2];
        let boxed: Vec<i32> = lo.iter().chain(&hi).copied().collect();
        if h[3..9].iter().map(|&v| v as i32).ne(boxed) || h[9] != step.to_bits() {
            return None;
        }
        let mut at = 10;
        let mut next = || take64(&h, &mut at);
        let (npages, ntiles, pages_end, end) = (next()? as usize, next()? as usize, next()? as u32, next()? as u32);
        let (peak, peak_bytes) = (next()? as usize, next()? as usize);
        let mut stats = ThinStats::default();
        for v in [&mut stats.domain, &mut stats.anchors, &mut stats.deleted, &mut stats.deleted_second, &mut stats.frozen, &mut stats.pops] {
            *v = next()?;
        }
        let mut g = Grid::new(lo, hi, step);
        if g.pages.len() != npages || g.tiles.iter().product::<usize>() != ntiles {
            return None;
        }
        let full = from.record(1)?;
        if full.len() != npages.div_ceil(32) {
            return None;
        }
        for (p, f) in g.full.iter_mut().enumerate() {
            *f.get_mut() = full[p / 32] >> (p % 32) & 1 == 1;
        }
        drop(full);
        let words64 = |w: &[u32], at: &mut usize, bits: &Bits| -> Option<()> {
            for word in bits {
                word.store(take64(w, at)?, Relaxed);
            }
            Some(())
        };
        for r in 2..pages_end {
            let w = from.record(r)?;
            let mut at = 1;
            for _ in 0..*w.first()? {
                let p = take64(&w, &mut at)? as usize;
                let mask = *w.get(at)?;
                at += 1;
                if p >= npages || mask & !0b1110 != 0 || g.page(p).is_some() {
                    return None;
                }
                let page = g.live(p);
                words64(&w, &mut at, &page.x)?;
                for l in (1..4).filter(|&l| mask >> l & 1 == 1) {
                    let (bits, n) = page.live_layer(LAYERS[l]);
                    g.count_bytes(n);
                    words64(&w, &mut at, bits)?;
                }
            }
            if at != w.len() {
                return None;
            }
        }
        let mut heaps = g.tile_lists();
        for r in pages_end..end {
            let w = from.record(r)?;
            let mut at = 1;
            for _ in 0..*w.first()? {
                let t = take64(&w, &mut at)? as usize;
                let n = *w.get(at)? as usize;
                at += 1;
                let list = heaps.get_mut(t)?;
                list.reserve_exact(n);
                for _ in 0..n {
                    list.push(take64(&w, &mut at)?);
                }
            }
            if at != w.len() {
                return None;
            }
        }
        g.peak.fetch_max(peak, Relaxed);
        g.peak_bytes.fetch_max(peak_bytes, Relaxed);
        Some((g, stats, phase, heaps))
    }
}
