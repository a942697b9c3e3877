//! Unit tests of thinning: the simple-point kernel, the schedule, the
//! snapshots and the pruning.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::sync::Mutex;

use crate::test_util::{ball, raster, Rng};
use crate::tiles::Snapshots;
use crate::topology::{betti, Betti};
use crate::tree::Coord;
use crate::voxelset::VoxelSet;

use super::pages::*;
use super::prune::*;
use super::schedule::*;
use super::simple::*;
use super::*;

fn b(b0: u64, b1: u64, b2: u64) -> Betti {
    Betti { b0, b1, b2 }
}

fn bit(d: [i32; 3]) -> u32 {
    1 << ((d[0] + 1) * 9 + (d[1] + 1) * 3 + (d[2] + 1))
}

fn mask_of(f: impl Fn([i32; 3]) -> bool) -> u32 {
    let mut m = 0;
    for dx in -1..=1 {
        for dy in -1..=1 {
            for dz in -1..=1 {
                if f([dx, dy, dz]) {
                    m |= bit([dx, dy, dz]);
                }
            }
        }
    }
    m
}

fn cube_offsets() -> Vec<[i32; 3]> {
    let mut v = Vec::new();
    for dx in -1..=1 {
        for dy in -1..=1 {
            for dz in -1..=1 {
                v.push([dx, dy, dz]);
            }
        }
    }
    v
}

/// Components (plain BFS over coordinates) of `cells`, with adjacency
/// `adj`, that contain a cell satisfying `seed`.
fn bfs_count(cells: &[[i32; 3]], adj: impl Fn([i32; 3], [i32; 3]) -> bool, seed: impl Fn([i32; 3]) -> bool) -> u32 {
    let mut seen = vec![false; cells.len()];
    let mut n = 0;
    for s in 0..cells.len() {
        if seen[s] || !seed(cells[s]) {
            continue;
        }
        n += 1;
        seen[s] = true;
        let mut q = VecDeque::from([s]);
        while let Some(a) = q.pop_front() {
            for t in 0..cells.len() {
                if !seen[t] && adj(cells[a], cells[t]) {
                    seen[t] = true;
                    q.push_back(t);
                }
            }
        }
    }
    n
}

fn adj26(a: [i32; 3], b: [i32; 3]) -> bool {
    a != b && (0..3).all(|k| (a[k] - b[k]).abs() <= 1)
}

fn adj6(a: [i32; 3], b: [i32; 3]) -> bool {
    (0..3).map(|k| (a[k] - b[k]).abs()).sum::<i32>() == 1
}

fn l1(d: [i32; 3]) -> i32 {
    d[0].abs() + d[1].abs() + d[2].abs()
}

/// Brute-force (T26, T̄6) by BFS over coordinates. `complement_in_n26`
/// takes the complement's 6-components inside N26* instead of N18*.
fn brute_numbers(nb: u32, complement_in_n26: bool) -> (u32, u32) {
    let inx = |d: [i32; 3]| nb & bit(d) != 0;
    let xs: Vec<_> = cube_offsets().into_iter().filter(|&d| d != [0, 0, 0] && inx(d)).collect();
    let ys: Vec<_> = cube_offsets().into_iter().filter(|&d| d != [0, 0, 0] && !inx(d) && (complement_in_n26 || l1(d) <= 2)).collect();
    (bfs_count(&xs, adj26, |_| true), bfs_count(&ys, adj6, |d| l1(d) == 1))
}

fn brute_simple(nb: u32) -> bool {
    brute_numbers(nb, false) == (1, 1)
}

/// The configuration as a voxel set at `at`, centre forced to `centre`.
fn config(nb: u32, at: Coord, centre: bool) -> VoxelSet {
    cube_offsets().into_iter().filter(|&d| if d == [0, 0, 0] { centre } else { nb & bit(d) != 0 }).map(|d| [at[0] + d[0], at[1] + d[1], at[2] + d[2]]).collect()
}

fn random_nb(rng: &mut Rng) -> u32 {
    let density = rng.unit();
    let mut m = 0;
    for i in 0..27 {
        if rng.unit() < density {
            m |= 1 << i;
        }
    }
    m
}

#[test]
fn a_layer_neighbourhood_and_a_neighbour_s_border_equal_reads_voxel_by_voxel() {
    let mut rng = Rng::new(23);
    // Across page edges (pages are 16³) and full, empty and partial pages.
    let (lo, hi) = ([-20, -3, 5], [21, 30, 40]);
    let mut g = Grid::new(lo, hi, 0.25);
    // Ω full below x = 0 (whole pages there stay unallocated, as full
    // pages), anchors and queued voxels scattered above it.
    let domain = raster(lo, hi, |x, _, _| x < 0 || rng.unit() < 0.7);
    let anchors = raster(lo, hi, |x, _, _| x >= 0 && rng.unit() < 0.1);
    load(&mut g, &mut ThinStats::default(), &domain, &anchors);
    let queued = raster(lo, hi, |x, _, _| x >= 0 && rng.unit() < 0.2);
    for (o, b) in queued.blocks() {
        g.load_block(Layer::Queued, o, b);
    }
    assert!((0..g.pages.len()).any(|p| g.page(p).is_none() && g.full[p].load(Relaxed)), "a full page");
    let n27 = cube_offsets();
    for _ in 0..20_000 {
        let c = [0, 1, 2].map(|a| lo[a] + 2 + (rng.next() % (hi[a] - lo[a] - 3) as u64) as i32);
        let i = g.index(c);
        let nb = g.neighbourhood(i);
        for layer in [Layer::X, Layer::Queued, Layer::Anchor] {
            let want = mask_of(|d| g.get(layer, g.index([c[0] + d[0], c[1] + d[1], c[2] + d[2]])));
            assert_eq!(g.layer_neighbourhood(layer, i), want, "{c:?}");
        }
        for (j, d) in n27.iter().enumerate() {
            // Neighbours in `X` off the faces, as thinning asks.
            if d.iter().map(|v| v.abs()).sum::<i32>() < 2 || nb & bit(*d) == 0 {
                continue;
            }
            let q = g.index([c[0] + d[0], c[1] + d[1], c[2] + d[2]]);
            assert_eq!(g.borders_beyond(q, bit(*d).trailing_zeros(), nb), g.is_border(q), "{c:?} + {d:?}, position {j}");
        }
    }
}

#[test]
fn the_voxels_page_by_page_are_the_set() {
    let mut rng = Rng::new(29);
    // Full, partial and empty pages, across page edges and negative
    // coordinates.
    let (lo, hi) = ([-20, -3, 5], [21, 30, 40]);
    let mut g = Grid::new(lo, hi, 0.25);
    let domain = raster(lo, hi, |x, y, _| x < 0 || (y > 12 && rng.unit() < 0.3));
    load(&mut g, &mut ThinStats::default(), &domain, &VoxelSet::new());
    assert!((0..g.pages.len()).any(|p| g.page(p).is_none() && g.full[p].load(Relaxed)), "a full page");
    let mut seen = Vec::new();
    let mut voxels = Vec::new();
    for p in g.pages_with_x() {
        g.x_in_page(p, &mut voxels);
        assert!(voxels.windows(2).all(|w| w[0] < w[1]), "page {p} not ascending");
        seen.extend(voxels.iter().map(|&i| g.coord(i)));
    }
    seen.sort_unstable();
    let want: Vec<Coord> = domain.iter().collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    assert_eq!(seen, want);
}

#[test]
fn masks() {
    assert_eq!(N6.count_ones(), 6);
    assert_eq!(N18_STAR.count_ones(), 18);
    for d in cube_offsets() {
        let one = bit(d);
        // A single bit dilates to its closed 26 / 6 neighbourhood.
        assert_eq!(dilate26(one), mask_of(|e| (0..3).all(|k| (e[k] - d[k]).abs() <= 1)));
        assert_eq!(dilate6(one), mask_of(|e| l1([e[0] - d[0], e[1] - d[1], e[2] - d[2]]) <= 1));
    }
}

#[test]
fn simple_hand_cases() {
    // Isolated voxel.
    assert!(!is_simple(0));
    assert!(!is_simple(CENTRE));
    // Interior voxel.
    assert!(!is_simple(FULL27));
    assert!(!is_simple(N26_STAR));
    // On a flat face: the half space z ≤ 0.
    assert!(is_simple(mask_of(|d| d[2] <= 0)));
    assert!(is_simple(mask_of(|d| d[0] >= 0)));
    // Middle of a straight line, of a diagonal line; end of a line.
    assert!(!is_simple(bit([0, 0, -1]) | bit([0, 0, 1])));
    assert!(!is_simple(bit([-1, -1, -1]) | bit([1, 1, 1])));
    assert!(!is_simple(bit([-1, 0, 0]) | bit([1, 1, 0])));
    assert!(is_simple(bit([0, 0, 1])));
    assert!(is_simple(bit([1, -1, 1])));
    assert!(is_end_point(bit([1, -1, 1]) | CENTRE));
    // Inside a one-voxel sheet: the two sides are separate.
    assert!(!is_simple(mask_of(|d| d[1] == 0)));
    assert_eq!(topological_numbers(mask_of(|d| d[1] == 0)), (1, 2));
    // The rim of a sheet, and a corner of a cube.
    assert!(is_simple(mask_of(|d| d[1] == 0 && d[0] <= 0)));
    assert!(is_simple(mask_of(|d| d.iter().all(|&v| v >= 0))));
    // Cube minus centre: deleting the centre would open a cavity.
    assert_eq!(topological_numbers(N26_STAR), (1, 0));
    // Two opposite faces only: deleting would split.
    assert_eq!(topological_numbers(bit([0, 0, -1]) | bit([0, 0, 1])), (2, 1));
}

#[test]
fn simple_matches_brute_force_on_random_neighbourhoods() {
    let mut rng = Rng::new(7);
    let mut simple = 0;
    for n in 0..200_000 {
        let nb = random_nb(&mut rng);
        let want = brute_numbers(nb, false);
        assert_eq!(topological_numbers(nb), want, "numbers of {nb:#x}");
        assert_eq!(is_simple(nb), brute_simple(nb), "case {n}: {nb:#x}");
        // The centre bit is ignored.
        assert_eq!(is_simple(nb ^ CENTRE), is_simple(nb));
        simple += is_simple(nb) as u32;
    }
    // Both outcomes are well represented.
    assert!(simple > 20_000 && simple < 180_000, "{simple}");
}

/// Simple points must keep the Betti numbers of the configuration; a
/// non-simple one must change them in all but rare configurations. And
/// counting the complement in N26* rather than N18* is a different (and
/// wrong) criterion.
#[test]
fn simple_agrees_with_betti_numbers() {
    let mut rng = Rng::new(99);
    let (mut differ_n26, mut n26_wrong, mut equal_betti_nonsimple) = (0u32, 0u32, 0u32);
    for n in 0..20_000 {
        let nb = random_nb(&mut rng);
        let at = [n % 17 - 8, 7, -1];
        let with = betti(&config(nb, at, true));
        let without = betti(&config(nb, at, false));
        let s = is_simple(nb);
        if s {
            assert_eq!(with, without, "simple {nb:#x} changes topology");
        } else if with == without {
            equal_betti_nonsimple += 1;
        }
        let n26 = brute_numbers(nb, true) == (1, 1);
        if n26 != s {
            differ_n26 += 1;
            if n26 && with != without {
                n26_wrong += 1;
            }
        }
    }
    assert!(equal_betti_nonsimple < 20, "{equal_betti_nonsimple}");
    eprintln!("N26-complement variant differs on {differ_n26}, of which {n26_wrong} change Betti numbers");
    // Every disagreement is the N26* variant calling a point simple whose
    // deletion changes the Betti numbers.
    assert!(differ_n26 > 0 && n26_wrong == differ_n26);
    // A hand-built case where the two criteria differ: the loop of X
    // voxels around the +y face encloses it (T̄6 = 2 in N18*), but the
    // corner (1, 1, 1) joins both sides in N26*.
    let nb = [[1, 0, 0], [0, 1, 1], [-1, 1, 0], [0, 1, -1], [-1, 0, 1], [0, -1, 1]].iter().fold(0, |m, &d| m | bit(d));
    assert_eq!(topological_numbers(nb), (1, 3));
    assert_eq!(brute_numbers(nb, true), (1, 1));
    assert!(!is_simple(nb));
    assert_ne!(betti(&config(nb, [0; 3], true)), betti(&config(nb, [0; 3], false)));
}

// --- thinning ---------------------------------------------------------

fn nb_in(s: &VoxelSet, c: Coord) -> u32 {
    mask_of(|d| s.contains([c[0] + d[0], c[1] + d[1], c[2] + d[2]]))
}

/// Exact squared-Euclidean distance to the nearest voxel outside `s`
/// (brute force over the padded box's complement), square-rooted.
fn brute_df(s: &VoxelSet) -> impl Fn([i32; 3]) -> f32 + Sync {
    let (lo, hi) = s.bbox().unwrap();
    let out: Vec<Coord> = raster(lo.map(|v| v - 1), hi.map(|v| v + 1), |x, y, z| !s.contains([x, y, z])).iter().collect();
    let vals: std::collections::HashMap<Coord, f32> = s
        .iter()
        .map(|c| {
            let d2 = out.iter().map(|o| (0..3).map(|k| ((o[k] - c[k]) as i64).pow(2)).sum::<i64>()).min().unwrap();
            (c, (d2 as f32).sqrt())
        })
        .collect();
    move |c| vals.get(&c).copied().unwrap_or(0.0)
}

/// Checks the invariants of an anchored thinning.
fn check(domain: &VoxelSet, anchors: &VoxelSet, df: &(dyn Fn([i32; 3]) -> f32 + Sync), protect: Protect) -> Thinned {
    check_sharded(domain, anchors, df, protect, None)
}

/// Checks the invariants of an anchored thinning by shards of `shard`:
/// the domain's topology, and a fixed point of the whole set (no voxel
/// left that the phase could still delete).
fn check_sharded(domain: &VoxelSet, anchors: &VoxelSet, df: &(dyn Fn([i32; 3]) -> f32 + Sync), protect: Protect, shard: Option<u32>) -> Thinned {
    let t = thin(domain, anchors, df, &ThinOptions { shard, ..ThinOptions::new(protect) });
    let r = &t.set;
    assert_eq!(betti(r), betti(domain), "topology");
    assert!(r.difference(domain).is_empty(), "result within domain");
    for c in r.iter() {
        let nb = nb_in(r, c);
        match protect {
            Protect::Anchors => assert!(anchors.contains(c) || !is_simple(nb), "simple connector at {c:?}"),
            _ => assert!(!is_simple(nb) || is_end_point(nb | CENTRE) || protect == Protect::AnchorsEndsAndSurfaces),
        }
    }
    if protect == Protect::Anchors {
        assert!(anchors.intersection(domain).difference(r).is_empty(), "anchors kept");
    }
    let s = t.stats;
    assert_eq!(s.domain, domain.len());
    assert_eq!(s.anchors, anchors.intersection(domain).len());
    assert_eq!(s.kept, r.len());
    assert_eq!(s.kept + s.deleted + s.deleted_second, s.domain);
    assert_eq!(s.connectors, r.difference(anchors).len());
    t
}

fn random_solid(rng: &mut Rng, kind: u64) -> VoxelSet {
    let o = [0; 3].map(|_: i32| (rng.next() % 20) as i32 - 10);
    let n = 12;
    match kind {
        // A union of random balls.
        0 => {
            let balls: Vec<([f64; 3], f64)> =
                (0..(2 + rng.next() % 4)).map(|_| ([0; 3].map(|_: i32| 2.0 + rng.unit() * 8.0), 1.5 + rng.unit() * 3.0)).collect();
            raster(o, o.map(|v| v + n - 1), |x, y, z| {
                let p = [x - o[0], y - o[1], z - o[2]].map(|v| v as f64);
                balls.iter().any(|(c, r)| (0..3).map(|k| (p[k] - c[k]).powi(2)).sum::<f64>() <= r * r)
            })
        }
        // A solid torus, tilted or not.
        1 => {
            let (big, small) = (3.0 + rng.unit() * 1.5, 1.0 + rng.unit() * 1.2);
            let tilt = rng.unit();
            raster(o, o.map(|v| v + n - 1), |x, y, z| {
                let p = [x - o[0], y - o[1], z - o[2]].map(|v| v as f64 - 5.5);
                let (py, pz) = (p[1] * tilt.cos() - p[2] * tilt.sin(), p[1] * tilt.sin() + p[2] * tilt.cos());
                let q = (p[0] * p[0] + py * py).sqrt() - big;
                q * q + pz * pz <= small * small
            })
        }
        // A ball with cavities.
        2 => {
            let holes: Vec<[f64; 3]> = (0..(1 + rng.next() % 3)).map(|_| [0; 3].map(|_: i32| 3.5 + rng.unit() * 4.0)).collect();
            raster(o, o.map(|v| v + n - 1), |x, y, z| {
                let p = [x - o[0], y - o[1], z - o[2]].map(|v| v as f64);
                let d2 = |c: [f64; 3]| (0..3).map(|k| (p[k] - c[k]).powi(2)).sum::<f64>();
                d2([5.5; 3]) <= 30.0 && holes.iter().all(|&h| d2(h) > 1.1)
            })
        }
        // Random noise, smoothed by a majority vote.
        _ => {
            let density = 0.35 + 0.3 * rng.unit();
            let noise = raster(o, o.map(|v| v + n - 1), |_, _, _| rng.unit() < density);
            raster(o, o.map(|v| v + n - 1), |x, y, z| {
                let k = cube_offsets().iter().filter(|d| noise.contains([x + d[0], y + d[1], z + d[2]])).count();
                k >= 13
            })
        }
    }
}

#[test]
fn random_solids_keep_topology_and_anchors() {
    let mut rng = Rng::new(2024);
    let mut seen = std::collections::HashSet::new();
    for case in 0..64 {
        let domain = random_solid(&mut rng, case % 4);
        if domain.is_empty() {
            continue;
        }
        let df = brute_df(&domain);
        // A few random anchors, some outside the domain.
        let (lo, hi) = domain.bbox().unwrap();
        let nanchors = rng.next() % 6;
        let mut anchors: VoxelSet = (0..nanchors).map(|_| [0, 1, 2].map(|k| lo[k] - 1 + (rng.next() % (hi[k] - lo[k] + 3) as u64) as i32)).collect();
        if case % 3 == 2 {
            // Many anchors: every k-th voxel of the domain.
            for c in domain.iter().step_by(5 + (rng.next() % 20) as usize) {
                anchors.insert(c);
            }
        }
        let bt = betti(&domain);
        seen.insert((bt.b0, bt.b1, bt.b2));
        for protect in [Protect::Anchors, Protect::AnchorsAndEnds, Protect::AnchorsEndsAndSurfaces] {
            let t = check(&domain, &anchors, &df, protect);
            assert!(t.set.len() < domain.len() || domain.len() <= 1, "case {case}");
        }
        // Phase 2 only ever removes voxels from the phase-1 result.
        let one = thin(&domain, &anchors, &df, &ThinOptions::new(Protect::Anchors)).set;
        assert!(thin(&domain, &anchors, &df, &ThinOptions::new(Protect::AnchorsAndEnds)).set.difference(&one).is_empty());
    }
    assert!(seen.iter().any(|s| s.0 > 1) && seen.iter().any(|s| s.1 > 0) && seen.iter().any(|s| s.2 > 0), "{seen:?}");
}

#[test]
fn shards_keep_topology_anchors_and_a_fixed_point() {
    // Domains of 12³ in shards of 8: seams through every one, and passes
    // whose seams cross.
    let mut rng = Rng::new(77);
    let mut cut = 0;
    for case in 0..48 {
        let domain = random_solid(&mut rng, case % 4);
        if domain.is_empty() {
            continue;
        }
        let df = brute_df(&domain);
        let anchors: VoxelSet = domain.iter().step_by(7 + (rng.next() % 30) as usize).collect();
        let (lo, hi) = domain.bbox().unwrap();
        cut += (0..3).any(|a| hi[a] - lo[a] >= 8) as u32;
        for protect in [Protect::Anchors, Protect::AnchorsAndEnds, Protect::AnchorsEndsAndSurfaces] {
            let t = check_sharded(&domain, &anchors, &df, protect, Some(8));
            assert!(t.set.len() < domain.len() || domain.len() <= 1, "case {case}");
        }
    }
    assert!(cut > 30, "{cut} domains cut by seams");
}

#[test]
fn a_torus_in_shards_thins_to_its_anchored_core_on_any_pool() {
    // Anchored at a tube about its core circle, as the feature rule marks
    // a curve-like axis: the loop stays in it whatever the seams. (Without
    // anchors the loop may follow the seams: a frozen border is thinned
    // after the voxels beside it, out of the global distance order.)
    let (domain, df) = torus(30.0, 7.0);
    let core = |c: Coord| {
        let q = ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt() - 30.0;
        (q * q + (c[2] * c[2]) as f32).sqrt()
    };
    let anchors: VoxelSet = domain.iter().filter(|&c| core(c) <= 1.5).collect();
    let on = |threads: usize, shard: Option<u32>| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| check_sharded(&domain, &anchors, &df, Protect::AnchorsAndEnds, shard))
    };
    let whole = on(2, None);
    for shard in [16, 24, 40] {
        let (one, two) = (on(1, Some(shard)), on(2, Some(shard)));
        assert_eq!(one, two, "shards of {shard}");
        assert_eq!(betti(&one.set), b(1, 1, 0));
        for c in one.set.iter() {
            assert!(core(c) <= 1.5, "shards of {shard}: {c:?}");
            let k = (nb_in(&one.set, c) & N26_STAR).count_ones();
            assert!((2..=4).contains(&k), "shards of {shard}: {c:?} has {k} neighbours");
        }
        // A curve about as long as one global order gives.
        let (n, m) = (one.set.len() as f64, whole.set.len() as f64);
        assert!((n - m).abs() <= 0.1 * m, "shards of {shard}: {n} voxels against {m}");
        // Anchored only: every anchor kept, the connectors few.
        let anchored = check_sharded(&domain, &anchors, &df, Protect::Anchors, Some(shard));
        assert_eq!(anchored.set, anchors);
    }
    // Without anchors the topology and the fixed point still hold.
    check_sharded(&domain, &VoxelSet::new(), &df, Protect::AnchorsAndEnds, Some(16));
}

#[test]
fn a_domain_within_one_shard_is_thinned_in_one_global_order() {
    let (domain, df) = torus(30.0, 7.0);
    let (lo, hi) = domain.bbox().unwrap();
    let span = (0..3).map(|a| hi[a] - lo[a] + 1).max().unwrap() as u32;
    let span = span.next_multiple_of(4);
    for protect in [Protect::Anchors, Protect::AnchorsEndsAndSurfaces] {
        let whole = thin(&domain, &VoxelSet::new(), &df, &ThinOptions::new(protect));
        let one = thin(&domain, &VoxelSet::new(), &df, &ThinOptions { shard: Some(span), ..ThinOptions::new(protect) });
        let cut = thin(&domain, &VoxelSet::new(), &df, &ThinOptions { shard: Some(span - 4), ..ThinOptions::new(protect) });
        assert_eq!(one, whole);
        assert_ne!(cut.stats, whole.stats, "shards of {} cut the torus", span - 4);
    }
}

#[test]
fn ball_thins_to_its_centre() {
    let domain = ball([0.0; 3], 15.0);
    let anchors: VoxelSet = [[0, 0, 0]].into_iter().collect();
    let df = |c: [i32; 3]| 15.0 - ((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) as f32).sqrt();
    for protect in [Protect::Anchors, Protect::AnchorsAndEnds] {
        let t = check(&domain, &anchors, &df, protect);
        assert_eq!(t.set.iter().collect::<Vec<_>>(), vec![[0, 0, 0]]);
        assert_eq!(t.stats.connectors, 0);
    }
    // Without anchors a ball still thins to one voxel.
    let t = check(&domain, &VoxelSet::new(), &df, Protect::Anchors);
    assert_eq!(t.set.len(), 1);
}

/// A solid torus about the z axis (radii `big`, `small`, voxels) and
/// its exact depth.
fn torus(big: f32, small: f32) -> (VoxelSet, impl Fn([i32; 3]) -> f32 + Sync) {
    let (r, h) = ((big + small) as i32 + 1, small as i32 + 1);
    let domain = raster([-r, -r, -h], [r, r, h], |x, y, z| {
        let q = ((x * x + y * y) as f32).sqrt() - big;
        q * q + (z * z) as f32 <= small * small
    });
    let df = move |c: [i32; 3]| {
        let q = ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt() - big;
        small - (q * q + (c[2] * c[2]) as f32).sqrt()
    };
    (domain, df)
}

#[test]
fn torus_thins_to_a_closed_curve() {
    let big = 16.0f32;
    let (domain, df) = torus(big, 5.0);
    assert_eq!(betti(&domain), b(1, 1, 0));
    let t = check(&domain, &VoxelSet::new(), &df, Protect::Anchors);
    assert_eq!(betti(&t.set), b(1, 1, 0));
    // A thin closed curve near the core circle: every voxel has two or
    // three 26-neighbours, none is simple, and it lies near radius 16.
    for c in t.set.iter() {
        let k = (nb_in(&t.set, c) & N26_STAR).count_ones();
        assert!((2..=3).contains(&k), "{c:?} has {k} neighbours");
        let r = ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt();
        assert!((r - big).abs() <= 1.5 && c[2].abs() <= 1, "{c:?}");
    }
    let len = t.set.len() as f32;
    assert!(len > 2.0 * std::f32::consts::PI * big * 0.7 && len < 2.0 * std::f32::consts::PI * big * 1.3, "{len}");
}

/// A torus spanning 4 × 4 × 1 tiles: the tiled schedule keeps the
/// topology, gives a thin closed curve near the core circle, and the
/// same voxels on one thread as on two.
#[test]
fn tiled_schedule_is_thread_count_invariant() {
    let (big, small) = (44.0f32, 12.0f32);
    let n = (big + small) as i32 + 1;
    let domain = raster([-n, -n, -13], [n, n, 13], |x, y, z| {
        let q = ((x * x + y * y) as f32).sqrt() - big;
        q * q + (z * z) as f32 <= small * small
    });
    let df = |c: [i32; 3]| {
        let q = ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt() - big;
        small - (q * q + (c[2] * c[2]) as f32).sqrt()
    };
    let on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| check(&domain, &VoxelSet::new(), &df, Protect::AnchorsAndEnds))
    };
    let (one, two) = (on(1), on(2));
    assert_eq!(one, two);
    assert_eq!(betti(&one.set), b(1, 1, 0));
    for c in one.set.iter() {
        let r = ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt();
        assert!((r - big).abs() <= 1.5 && c[2].abs() <= 1, "{c:?}");
    }
    let len = one.set.len() as f32;
    assert!(len < 2.0 * std::f32::consts::PI * big * 1.3, "{len}");
}

#[test]
fn hollow_sphere_thins_to_a_closed_surface() {
    let (r1, r2) = (8.0f32, 14.0f32);
    let domain = raster([-15; 3], [15; 3], |x, y, z| {
        let r = ((x * x + y * y + z * z) as f32).sqrt();
        r >= r1 && r <= r2
    });
    assert_eq!(betti(&domain), b(1, 0, 1));
    let df = |c: [i32; 3]| {
        let r = ((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) as f32).sqrt();
        (r - r1).min(r2 - r) + 1.0
    };
    for protect in [Protect::Anchors, Protect::AnchorsAndEnds, Protect::AnchorsEndsAndSurfaces] {
        let t = check(&domain, &VoxelSet::new(), &df, protect);
        assert_eq!(betti(&t.set), b(1, 0, 1));
        // Near the mid sphere, and thin: far fewer voxels than the shell.
        for c in t.set.iter() {
            let r = ((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) as f32).sqrt();
            assert!((r - 11.0).abs() <= 1.8, "{protect:?}: {c:?} at radius {r}");
        }
        let area = 4.0 * std::f32::consts::PI * 11.0 * 11.0;
        assert!((t.set.len() as f32) < 2.0 * area, "{protect:?}: {}", t.set.len());
    }
}

/// Box [-12, 12] × [-8, 8] × [-4, 4] with its mid-plane z = 0 marked.
fn box_and_midplane(thick: i32) -> (VoxelSet, VoxelSet, impl Fn([i32; 3]) -> f32 + Sync) {
    let domain = raster([-12, -8, -4], [12, 8, 4], |_, _, _| true);
    let anchors = raster([-12, -8, -thick], [12, 8, thick], |_, _, _| true);
    let df = |c: [i32; 3]| (12 - c[0].abs()).min(8 - c[1].abs()).min(4 - c[2].abs()) as f32 + 1.0;
    (domain, anchors, df)
}

#[test]
fn box_keeps_its_anchored_mid_plane() {
    let (domain, mid, df) = box_and_midplane(0);
    let t = check(&domain, &mid, &df, Protect::Anchors);
    assert_eq!(t.set, mid, "exactly the mid-plane (a disc needs no connector)");
    // Curve ends only: the sheet erodes from its rim.
    let ends = check(&domain, &mid, &df, Protect::AnchorsAndEnds);
    assert!(ends.set.len() < mid.len() / 4, "{}", ends.set.len());
    // With surfaces frozen the sheet loses at most its rim.
    let surf = check(&domain, &mid, &df, Protect::AnchorsEndsAndSurfaces);
    let inner = raster([-11, -7, 0], [11, 7, 0], |_, _, _| true);
    assert!(surf.set.difference(&mid).is_empty() && inner.difference(&surf.set).is_empty());
    // A three-voxel-thick anchor slab thins to a one-voxel sheet.
    let (domain, slab, df) = box_and_midplane(1);
    let t = check(&domain, &slab, &df, Protect::Anchors);
    assert_eq!(t.set, slab);
    let surf = check(&domain, &slab, &df, Protect::AnchorsEndsAndSurfaces);
    // Near the box's sides the distance order peels the slab before it is
    // thin (the true MA leaves the mid-plane there); inside it is a sheet.
    let core = raster([-7, -3, 0], [7, 3, 0], |_, _, _| true);
    assert!(core.difference(&surf.set).is_empty(), "{}", surf.set.len());
    let ends = check(&domain, &slab, &df, Protect::AnchorsAndEnds);
    assert!(ends.set.len() < core.len() / 2, "{}", ends.set.len());
    for c in surf.set.iter() {
        assert!(!(surf.set.contains([c[0], c[1], c[2] + 1]) && surf.set.contains([c[0], c[1], c[2] - 1])), "thick at {c:?}");
    }
}

#[test]
fn thick_anchor_tube_thins_to_a_curve() {
    // A cylinder along x of radius 6; anchors: everything within 2 of the axis.
    let domain = raster([-20, -7, -7], [20, 7, 7], |_, y, z| y * y + z * z <= 36);
    let anchors = raster([-18, -2, -2], [18, 2, 2], |_, y, z| y * y + z * z <= 4);
    let df = |c: [i32; 3]| (6.0 - ((c[1] * c[1] + c[2] * c[2]) as f32).sqrt()).min((20 - c[0].abs()) as f32 + 1.0);
    let one = check(&domain, &anchors, &df, Protect::Anchors);
    assert_eq!(one.set, anchors);
    let t = check(&domain, &anchors, &df, Protect::AnchorsAndEnds);
    assert_eq!(betti(&t.set), b(1, 0, 0));
    // A simple curve along the axis: two ends, every other voxel has two neighbours.
    let counts: Vec<u32> = t.set.iter().map(|c| (nb_in(&t.set, c) & N26_STAR).count_ones()).collect();
    assert_eq!(counts.iter().filter(|&&k| k == 1).count(), 2, "{counts:?}");
    assert!(counts.iter().all(|&k| k <= 2), "{counts:?}");
    assert!(t.set.len() >= 28 && t.set.len() <= 40, "{}", t.set.len());
    assert!(t.set.iter().all(|c| c[1].abs() <= 1 && c[2].abs() <= 1));
}

#[test]
fn empty_and_tiny_inputs() {
    let df = |_: [i32; 3]| 0.0f32;
    assert!(thin(&VoxelSet::new(), &VoxelSet::new(), &df, &ThinOptions::new(Protect::AnchorsAndEnds)).set.is_empty());
    let one: VoxelSet = [[-8, 0, 7]].into_iter().collect();
    assert_eq!(thin(&one, &VoxelSet::new(), &df, &ThinOptions::new(Protect::Anchors)).set, one);
    let two: VoxelSet = [[-8, 0, 7], [-7, 1, 8]].into_iter().collect();
    assert_eq!(thin(&two, &VoxelSet::new(), &df, &ThinOptions::new(Protect::Anchors)).set.len(), 1);
    // Ties by coordinate: the first voxel in lexicographic order goes first.
    assert_eq!(thin(&two, &VoxelSet::new(), &df, &ThinOptions::new(Protect::Anchors)).set.iter().collect::<Vec<_>>(), vec![[-7, 1, 8]]);
    // Anchors outside the domain are ignored.
    let far: VoxelSet = [[100, 100, 100]].into_iter().collect();
    let t = thin(&two, &far, &df, &ThinOptions::new(Protect::Anchors));
    assert_eq!((t.stats.anchors, t.set.len()), (0, 1));
    // Negative and equal distances order correctly.
    assert!(key(-1.0, 5) < key(-0.5, 0) && key(-0.0, 9) < key(0.0, 0) && key(0.0, 1) < key(0.0, 2));
    assert!(key(1.0, 0) < key(2.0, 0) && key(f32::INFINITY, 0) > key(1e30, 7));
}

#[test]
fn deterministic_across_thread_pools() {
    let mut rng = Rng::new(5);
    let domain = random_solid(&mut rng, 3);
    let df = brute_df(&domain);
    let anchors: VoxelSet = domain.iter().step_by(37).collect();
    let run = |n: usize| {
        rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap().install(|| {
            [Protect::Anchors, Protect::AnchorsAndEnds, Protect::AnchorsEndsAndSurfaces].map(|p| thin(&domain, &anchors, &df, &ThinOptions::new(p)))
        })
    };
    assert_eq!(run(1), run(2));
}

/// Snapshots in memory: every complete one is kept, and the one
/// [`Snapshots::record`] reads is chosen by the test.
#[derive(Default)]
struct Memory {
    every: bool,
    pending: Mutex<std::collections::HashMap<u32, Vec<u32>>>,
    history: Mutex<Vec<std::collections::HashMap<u32, Vec<u32>>>>,
    chosen: Option<std::collections::HashMap<u32, Vec<u32>>>,
    resumed: AtomicBool,
}

impl Snapshots for Memory {
    fn interval(&self) -> std::time::Duration {
        if self.every {
            std::time::Duration::ZERO
        } else {
            std::time::Duration::MAX
        }
    }
    fn record(&self, i: u32) -> Option<Vec<u32>> {
        self.chosen.as_ref()?.get(&i).cloned()
    }
    fn begin(&self) -> bool {
        self.pending.lock().unwrap().clear();
        true
    }
    fn put(&self, i: u32, words: &[u32]) -> bool {
        self.pending.lock().unwrap().insert(i, words.to_vec());
        true
    }
    fn finish(&self) -> bool {
        let done = std::mem::take(&mut *self.pending.lock().unwrap());
        self.history.lock().unwrap().push(done);
        true
    }
    fn resumed(&self) {
        self.resumed.store(true, Relaxed);
    }
}

#[test]
fn resumes_from_any_snapshot_to_the_same_result() {
    // A thick torus over several thinning tiles, anchors scattered in
    // it, both phases.
    let (domain, df) = torus(30.0, 9.0);
    let anchors: VoxelSet = domain.iter().step_by(97).collect();
    let sheet = |c: [i32; 3]| c[0] > 0;
    for protect in [Protect::Anchors, Protect::AnchorsEndsAndSurfaces] {
        let want = thin(&domain, &anchors, &df, &ThinOptions { sheet: Some(&sheet), snapshots: None, ..ThinOptions::new(protect) });
        let every = Memory { every: true, ..Memory::default() };
        let got = thin(&domain, &anchors, &df, &ThinOptions { sheet: Some(&sheet), snapshots: Some(&every), ..ThinOptions::new(protect) });
        assert_eq!(got, want, "snapshotting changed the result");
        assert!(!every.resumed.load(Relaxed));
        let history = every.history.into_inner().unwrap();
        assert!(history.len() > 20, "{} snapshots", history.len());
        let phases: std::collections::BTreeSet<u32> = history.iter().map(|h| h[&0][2]).collect();
        let want_phases = if protect == Protect::Anchors { vec![1] } else { vec![1, 2] };
        assert_eq!(phases.into_iter().collect::<Vec<_>>(), want_phases);
        for k in [0, 1, history.len() / 3, history.len() / 2, history.len() - 1] {
            let from = Memory { chosen: Some(history[k].clone()), ..Memory::default() };
            let got = thin(&domain, &anchors, &df, &ThinOptions { sheet: Some(&sheet), snapshots: Some(&from), ..ThinOptions::new(protect) });
            assert!(from.resumed.load(Relaxed), "snapshot {k} not used");
            assert_eq!(got, want, "resumed from snapshot {k} of {}", history.len());
        }
        // A snapshot of another box, or one without its header (not
        // finished), or with a damaged record, is not used.
        let mut other = history[history.len() / 2].clone();
        other.get_mut(&0).unwrap()[3] += 1;
        let mut headless = history[history.len() / 2].clone();
        headless.remove(&0);
        let mut damaged = history[history.len() / 2].clone();
        damaged.get_mut(&2).unwrap().pop();
        for bad in [other, headless, damaged] {
            let from = Memory { chosen: Some(bad), ..Memory::default() };
            assert_eq!(thin(&domain, &anchors, &df, &ThinOptions { sheet: Some(&sheet), snapshots: Some(&from), ..ThinOptions::new(protect) }), want);
            assert!(!from.resumed.load(Relaxed));
        }
    }
}

/// A 256³ ball with its centre voxel as the only anchor.
#[test]
fn ball_256() {
    let r2 = 128.0f64 * 128.0;
    let s = VoxelSet::from_fn([0; 3], [255; 3], |c| {
        let d = c.map(|v| v as f64 - 127.5);
        d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= r2
    });
    let anchors: VoxelSet = [[128, 128, 128]].into_iter().collect();
    let df = |c: [i32; 3]| {
        let d = c.map(|v| v as f32 - 127.5);
        128.0 - (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    };
    let t0 = std::time::Instant::now();
    let t = thin(&s, &anchors, &df, &ThinOptions::new(Protect::Anchors));
    let dt = t0.elapsed();
    eprintln!("256³ ball: {} voxels thinned in {dt:?}; {:?}", s.len(), t.stats);
    assert_eq!(t.set, anchors);
    assert_eq!(t.stats.deleted, s.len() - 1);
    // The bits live in pages near the thinning front only: the interior
    // starts unallocated (full) and pages behind the front are freed.
    let touched: std::collections::HashSet<Coord> = s.iter().map(|c| c.map(|v| v.div_euclid(PAGE as i32))).collect();
    eprintln!("pages: {} touched by the ball, at most {} allocated", touched.len(), t.stats.peak_pages);
    assert!(t.stats.peak_pages > 0 && t.stats.peak_pages * 2 < touched.len() as u64, "{} of {} pages", t.stats.peak_pages, touched.len());
    // Layers other than `X` only where used: here the queued bits, and
    // the anchor layer of one page (nothing is frozen in this mode).
    let most = t.stats.peak_pages as usize * (PAGE_BYTES + LAYER_BYTES) + LAYER_BYTES;
    assert!(t.stats.peak_page_bytes > 0 && t.stats.peak_page_bytes as usize <= most, "{} bytes, {most} at most", t.stats.peak_page_bytes);
}

/// A sheet (z = 0, df 10) with a spur along +z from its centre.
fn sheet_with_spur(spur_df: impl Fn(i32) -> f32) -> (VoxelSet, impl Fn(Coord) -> f32) {
    let mut set = VoxelSet::new();
    for x in -5..=5 {
        for y in -5..=5 {
            set.insert([x, y, 0]);
        }
    }
    for z in 1..=6 {
        set.insert([0, 0, z]);
    }
    let df = move |c: Coord| if c[2] == 0 { 10.0 } else { spur_df(c[2]) };
    (set, df)
}

#[test]
fn nested_spur_is_pruned_and_topology_kept() {
    // df falls by one per step up the spur: every ball lies in the
    // sheet's centre ball (|v − j| + df(v) = 10).
    let (set, df) = sheet_with_spur(|z| 10.0 - z as f32);
    let (out, stats) = prune_spurs(&set, &df, 0.0);
    assert_eq!(stats.branches, 1);
    // The spur goes but for the voxel that touches the sheet.
    assert_eq!(stats.voxels, 5);
    assert!(out.contains([0, 0, 1]) && !out.contains([0, 0, 2]));
    assert_eq!(betti(&out), betti(&set));
}

#[test]
fn pruning_indexes_only_the_balls_that_can_cover() {
    // A plate (df 10 at its centre, falling outwards) with random spurs
    // going up from it, their df falling at random rates: some are
    // nested in the plate's balls and go, some stick out and stay. At
    // every slack the result is that of the index over the whole set.
    let mut rng = Rng::new(77);
    let (mut pruned, mut kept) = (0, 0);
    for case in 0..16 {
        let mut set = VoxelSet::new();
        let mut spur = std::collections::HashMap::new();
        for x in -10..=10 {
            for y in -10..=10 {
                set.insert([x, y, 0]);
            }
        }
        for _ in 0..6 {
            let (x, y) = ((rng.next() % 17) as i32 - 8, (rng.next() % 17) as i32 - 8);
            let rate = (rng.next() % 5) as f32 * 0.5;
            for z in 1..=(2 + (rng.next() % 6) as i32) {
                set.insert([x, y, z]);
                spur.insert([x, y, z], rate);
            }
        }
        let df = |c: Coord| {
            let plate = 10.0 - ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt() * 0.5;
            spur.get(&[c[0], c[1], c[2]]).map_or(plate, |&r| plate + 1.0 - r * c[2] as f32)
        };
        for slack in [0.0, 0.5, 2.0] {
            let (out, stats) = prune_spurs(&set, &df, slack);
            pruned += stats.branches;
            kept += stats.ends - stats.branches;
            assert_eq!((out.clone(), stats), prune_spurs_indexed(&set, &df, slack, false), "case {case}, slack {slack}");
            assert_eq!(betti(&out), betti(&set));
        }
    }
    assert!(pruned > 10 && kept > 10, "{pruned} branches pruned, {kept} ends kept");
}

/// A one-voxel sheet (a 21 × 13 plate) with a curve hanging off it and
/// a closed loop: erosion removes the shallow rim band and the shallow
/// tail, keeps the deep core, and keeps the topology (the loop stays).
#[test]
fn shallow_rims_erode_and_topology_stays() {
    let plate = raster([-10, -6, 0], [10, 6, 0], |_, _, _| true);
    let tail = raster([11, 0, 0], [16, 0, 0], |_, _, _| true);
    let ring = raster([-3, -3, 5], [3, 3, 5], |x, y, _| x.abs() == 3 || y.abs() == 3);
    let stem = raster([3, 0, 1], [3, 0, 4], |_, _, _| true);
    let set: VoxelSet = plate.iter().chain(tail.iter()).chain(ring.iter()).chain(stem.iter()).collect();
    // Depth grows away from the plate's rim; the tail and the ring are shallow.
    let df = |c: Coord| if c[2] == 0 && c[0] <= 10 { (10 - c[0].abs()).min(6 - c[1].abs()) as f32 + 1.0 } else { 1.0 };
    let (out, deleted) = erode_shallow(&set, &df, 3.0, &|_| 3.0);
    assert_eq!(betti(&out), betti(&set));
    assert_eq!(betti(&out), b(1, 1, 0));
    assert!(tail.iter().all(|c| !out.contains(c)), "the shallow tail goes");
    let core = raster([-8, -4, 0], [8, 4, 0], |_, _, _| true);
    assert!(core.iter().all(|c| out.contains(c)), "the deep core stays");
    assert!(raster([-10, -6, 0], [10, 6, 0], |x, y, _| x.abs() == 10 || y.abs() == 6).iter().all(|c| !out.contains(c)));
    assert_eq!(deleted, set.len() - out.len());
    // Nothing is shallower than 0: nothing goes.
    assert_eq!(erode_shallow(&set, &df, 0.0, &|_| 0.0).0, set);
}

/// A free curve of constant depth keeps its length; a chain of balls
/// each nested in the next, bent off its end, goes; a loop stays.
#[test]
fn nested_ends_of_free_curves_are_trimmed() {
    let line = raster([0, 0, 0], [20, 0, 0], |_, _, _| true);
    let chain = raster([20, 1, 0], [20, 4, 0], |_, _, _| true);
    // Out of the line's balls (whose corners, nested, would go).
    let ring = raster([-3, -3, 20], [3, 3, 20], |x, y, _| x.abs() == 3 || y.abs() == 3);
    let set: VoxelSet = line.iter().chain(chain.iter()).chain(ring.iter()).collect();
    let df = |c: Coord| if c[2] == 0 { 10.0 - c[1] as f32 } else { 2.0 };
    let (out, deleted) = trim_nested_ends(&set, &df, 0.3);
    let want: VoxelSet = line.iter().chain(ring.iter()).collect();
    assert_eq!(out, want);
    assert_eq!(deleted, chain.len());
    // Depth falling by less than 1 − slack a voxel: the end stays.
    let slope = |c: Coord| if c[2] == 0 { 10.0 - 0.6 * c[1] as f32 } else { 2.0 };
    assert_eq!(trim_nested_ends(&set, &slope, 0.3).0, set);
}

/// A depth of its own per voxel: the plate's right half erodes to depth
/// 5, its left half to 3, and each voxel is asked once.
#[test]
fn shallow_rims_erode_to_each_voxels_depth() {
    let plate = raster([-10, -6, 0], [10, 6, 0], |_, _, _| true);
    let df = |c: Coord| (10 - c[0].abs()).min(6 - c[1].abs()) as f32 + 1.0;
    let asked = std::sync::Mutex::new(Vec::new());
    let depth = |c: Coord| {
        asked.lock().unwrap().push(c);
        if c[0] >= 0 {
            5.0
        } else {
            3.0
        }
    };
    let (out, deleted) = erode_shallow(&plate, &df, 5.0, &depth);
    assert_eq!(betti(&out), b(1, 0, 0));
    assert_eq!(deleted, plate.len() - out.len());
    for c in plate.iter() {
        let keep = df(c) >= if c[0] >= 0 { 5.0 } else { 3.0 };
        assert_eq!(out.contains(c), keep, "{c:?} (df {})", df(c));
    }
    let mut asked = asked.into_inner().unwrap();
    let n = asked.len();
    asked.sort();
    asked.dedup();
    assert_eq!(asked.len(), n, "each voxel's depth is asked once");
    assert!(asked.iter().all(|&c| df(c) < 5.0), "only voxels shallower than the cap are asked");
}

#[test]
fn branches_that_carry_shape_stay() {
    // Constant df: the spur is a tube sticking out of the sheet's balls.
    let (set, df) = sheet_with_spur(|_| 10.0);
    let (out, stats) = prune_spurs(&set, &df, 1.5);
    assert_eq!((stats.branches, stats.voxels), (0, 0));
    assert_eq!(out, set);
    // Nested up to a protrusion of 1 voxel above z = 1 (whose voxel
    // stays, touching the sheet): kept at slack 0.5, pruned at 1.5.
    let (set, df) = sheet_with_spur(|z| if z == 1 { 9.0 } else { 11.0 - z as f32 });
    assert_eq!(prune_spurs(&set, &df, 0.5).1.voxels, 0);
    assert_eq!(prune_spurs(&set, &df, 1.5).1.voxels, 5);
    // A free curve (no junction) stays whatever its balls.
    let line: VoxelSet = (0..10).map(|x| [x, 0, 0]).collect();
    let (out, _) = prune_spurs(&line, &|_| 1.0, 100.0);
    assert_eq!(out, line);
}
