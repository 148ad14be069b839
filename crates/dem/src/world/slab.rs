//! One run split over ranks as slabs along x (docs/PARALLEL.md).
//!
//! The decomposition follows the storage order. After every neighbour-list
//! build the particles of the whole run are in one global order, by cell
//! (x slowest) and, within a cell, by their previous global order; rank q
//! holds the positions `bounds[q]..bounds[q+1]` of that order, cut at
//! multiples of `BLOCK` and balanced by count. Its share is a slab along x
//! (with ragged faces: a boundary cell may be split between two ranks).
//!
//! Between two builds a rank keeps its particles, wherever they go: the
//! list (and so the set of pairs) is fixed until the next build, and a
//! particle moves at most skin/2 relative to the common motion, so the
//! slab streams with the flow and its ghosts remain the right ones. At the
//! build the particles are sorted again, the cuts are placed anew (the load
//! balance, `next_bounds`: they follow the particles until the shares drift
//! 2 % of the mean beyond the balanced ones, then are balanced by count),
//! and the particles that changed owner migrate.
//!
//! The global blocks of `BLOCK` positions are the same at any rank count,
//! and every sum is either within one block in a fixed order, or over the
//! pairs reaching a particle in owner order, or exact (`ExactSum`), or an
//! integer or a maximum. So a run split over ranks performs, particle by
//! particle, the same floating-point operations as one process: its state
//! is bit for bit the same at any rank count and any thread count.
//!
//! The half list (j > i in the global order) reads, for an owned particle,
//! only particles later in the order: those of later ranks in the same and
//! the next x-layer of cells, and across a periodic x face the last layer.
//! These are the rank's ghosts, copied from their owners before every force
//! pass; the pair forces on them go back to the owners, which add them in
//! rank order before their own (the order one process would use).

use super::neighbors::{CellGrid, CellSearch, ListPart};
use super::*;
use ductmix_core::comm::{Communicator, from_bytes};

/// The share of the run this rank holds, and what it exchanges.
#[derive(Clone)]
pub struct Slab<const D: usize> {
    pub(crate) comm: Arc<dyn Communicator>,
    /// Per rank, the first global position it holds; then the total.
    pub(crate) bounds: Vec<usize>,
    /// The foreign particles this rank's pairs read, in global order.
    pub(crate) ghosts: Ghosts<D>,
    /// Per reader rank, the owned particles (local indices, in order) whose
    /// x, v and liveness it reads.
    pub(crate) send: Vec<Vec<u32>>,
    /// Per owned block, whether another rank reads it (it is then finished
    /// only after that rank's contributions have arrived).
    pub(crate) remote_read: Vec<bool>,
    /// Per rank, the number of the first pool tracer it holds and advances;
    /// then the pool's size (empty without a tracer pool). The shares are
    /// fixed for the run: a tracer's state stays with its rank, and the
    /// particles bound to it read it through their caches.
    pub(crate) pool_bounds: Vec<usize>,
    /// What the builds did to the cuts.
    pub(crate) balance: BalanceStats,
}

/// What the builds of a split run did to the cuts (this rank's view; the
/// build and rebalance counts are the same on every rank).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BalanceStats {
    /// Neighbour-list builds since the split [-].
    pub builds: u64,
    /// Builds that balanced the cuts anew (the imbalance of the cuts that
    /// follow the particles exceeded `REBALANCE_ABOVE`) [-].
    pub rebalances: u64,
    /// Particles this rank handed to other ranks at builds [-].
    pub migrants: u64,
}

impl<const D: usize> std::fmt::Debug for Slab<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Slab {{ rank {} of {}, bounds {:?}, {} ghosts }}",
            self.comm.rank(),
            self.comm.size(),
            self.bounds,
            self.ghosts.x.len()
        )
    }
}

/// Copies of foreign particles, refreshed before every force pass.
#[derive(Clone, Default)]
pub(crate) struct Ghosts<const D: usize> {
    pub(crate) x: Vec<Vect<D>>,
    pub(crate) v: Vec<Vect<D>>,
    pub(crate) alive: Vec<bool>,
    pub(crate) species: Vec<u8>,
    pub(crate) id: Vec<u64>,
    /// Owner rank of each ghost.
    pub(crate) owner: Vec<u32>,
    /// Global position of each ghost.
    pub(crate) pos: Vec<u64>,
    /// Per source rank, the ghosts it sends (a contiguous range).
    pub(crate) from: Vec<std::ops::Range<usize>>,
}

impl<const D: usize> Slab<D> {
    pub(crate) fn rank(&self) -> usize {
        self.comm.rank()
    }
    pub(crate) fn size(&self) -> usize {
        self.comm.size()
    }
    /// Global position of local particle 0.
    pub(crate) fn offset(&self) -> usize {
        self.bounds[self.rank()]
    }
}

/// What the ranks agreed on with a step's drift (`World::across_ranks`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct StepAgreement {
    /// Whether some rank failed in the step (`None` once `agree` used it).
    any_failure: bool,
    failure_used: bool,
    /// Whether some rank needs the list rebuilt (or 1/8 of the rows are dead).
    rebuild: bool,
    /// Whether a stop was asked for on some rank.
    stop: bool,
    /// Whether some rank's particles were bound to new pool tracers in the
    /// step's drift (their cache entries are then fetched).
    pub(crate) rebinds: bool,
}

impl StepAgreement {
    /// The failure flag, once.
    fn take_failure(&mut self) -> Option<bool> {
        if self.failure_used {
            return None;
        }
        self.failure_used = true;
        Some(self.any_failure)
    }
}

/// Column-wise byte messages (values of plain types, copied).
#[derive(Default)]
pub(crate) struct Message(pub(crate) Vec<u8>);

impl Message {
    pub(crate) fn put<T: bytemuck::Pod>(&mut self, v: &[T]) {
        self.0.extend_from_slice(&(v.len() as u64).to_le_bytes());
        self.0.extend_from_slice(bytemuck::cast_slice(v));
    }
}

/// Reads a [`Message`] column by column.
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Self { buf, at: 0 }
    }
    pub(crate) fn take<T: bytemuck::Pod>(&mut self) -> Vec<T> {
        let n = u64::from_le_bytes(self.buf[self.at..self.at + 8].try_into().expect("8 bytes"));
        self.at += 8;
        let bytes = n as usize * std::mem::size_of::<T>();
        let v = from_bytes::<T>(&self.buf[self.at..self.at + bytes]);
        self.at += bytes;
        v
    }
    pub(crate) fn is_done(&self) -> bool {
        self.at >= self.buf.len()
    }
}

fn bools(v: &[bool]) -> Vec<u8> {
    v.iter().map(|&b| b as u8).collect()
}

/// The first position of each rank's share of `total` particles on
/// `ranks` ranks: balanced by count, cut at multiples of `BLOCK`.
pub(crate) fn balanced_bounds(total: usize, ranks: usize) -> Vec<usize> {
    let mut b: Vec<usize> = (0..ranks)
        .map(|q| (q * total / ranks) / BLOCK * BLOCK)
        .collect();
    b.push(total);
    b
}

/// Imbalance of the shares' particle counts above which a build moves the
/// cuts back to equal counts [-]: how far the largest share exceeds that of
/// the balanced cuts, over the mean share. Below it the cuts follow the
/// particles: each rank keeps the ones it held, and only those that crossed
/// a slab face relative to their neighbours, entered from the reservoir or
/// were refilled into it migrate.
/// Balanced cuts would also shift every cut q by the entries and exits
/// before it, about (P − 1)/2 times the entries of a build interval in all,
/// a cost that grows with the rank count. Two per cent: a rank's step is at
/// most that much longer than the mean's (its cost is its particles').
pub(crate) const REBALANCE_ABOVE: f64 = 0.02;

/// The cuts of a build from each rank's live particles `[box, reservoir]`
/// before it (same on every rank: deterministic). The cuts that follow the
/// particles put the reservoir first (its cells lie upstream of x = 0, at
/// the front of the order) and then each rank's box particles in rank order,
/// rounded to the nearest multiple of `BLOCK`; they are kept while their
/// largest share exceeds that of the balanced cuts by at most
/// `REBALANCE_ABOVE` of the mean, otherwise the cuts are balanced by count.
/// Returns the cuts and whether they were balanced anew.
pub(crate) fn next_bounds(counts: &[[u64; 2]]) -> (Vec<usize>, bool) {
    let ranks = counts.len();
    let total: u64 = counts.iter().map(|c| c[0] + c[1]).sum();
    let total = total as usize;
    let reservoir: u64 = counts.iter().map(|c| c[1]).sum();
    let mut b = Vec::with_capacity(ranks + 1);
    let mut at = reservoir as usize;
    b.push(0);
    for c in &counts[..ranks - 1] {
        at += c[0] as usize;
        let cut = ((at + BLOCK / 2) / BLOCK * BLOCK).min(total);
        b.push(cut.max(*b.last().unwrap()));
    }
    b.push(total);
    // Against the balanced cuts' own largest share: cut at whole blocks,
    // a small run cannot be balanced better than to a block.
    let largest = |b: &[usize]| b.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0) as f64;
    let balanced = balanced_bounds(total, ranks);
    let mean = total as f64 / ranks as f64;
    if b != balanced && largest(&b) > largest(&balanced) + REBALANCE_ABOVE * mean {
        (balanced, true)
    } else {
        (b, false)
    }
}

/// Every rank's pair of numbers, in rank order.
fn allgather_pair(comm: &dyn Communicator, mine: [u64; 2]) -> Vec<[u64; 2]> {
    comm.allgather(bytemuck::cast_slice(&mine))
        .iter()
        .map(|m| {
            let v = from_bytes::<u64>(m);
            [v[0], v[1]]
        })
        .collect()
}

/// A failure on some rank, as every rank reports it.
/// The x-layers whose cell starts the search of a rank reads: its own
/// layers and one on each side (across a periodic face), as ranges of
/// layers in increasing order.
fn read_layers(
    own_cells: &[u32],
    per_layer: usize,
    layers: usize,
    periodic: bool,
) -> Vec<std::ops::Range<usize>> {
    let (Some(&a), Some(&b)) = (own_cells.first(), own_cells.last()) else {
        return Vec::new();
    };
    let (lf, ll) = (a as usize / per_layer, b as usize / per_layer);
    let around = lf.saturating_sub(1)..(ll + 2).min(layers);
    let mut r = Vec::from([around]);
    if periodic && lf == 0 {
        r.push(layers - 1..layers);
    }
    if periodic && ll + 1 == layers {
        r.insert(0, 0..1);
    }
    // Merge overlaps (the ranges are few).
    r.sort_by_key(|x| x.start);
    let mut out: Vec<std::ops::Range<usize>> = Vec::new();
    for x in r {
        match out.last_mut() {
            Some(l) if x.start <= l.end => l.end = l.end.max(x.end),
            _ => out.push(x),
        }
    }
    out
}

/// The first search position of each cell (and the end) for the cells of
/// the layers `read`, where the search can look; the other entries are
/// never read and stay zero, so that a rank does not touch the cells of the
/// whole box (a zeroed allocation is not written until used).
fn search_starts(
    cells: impl Iterator<Item = u32> + Clone,
    ncells: usize,
    per_layer: usize,
    read: Vec<std::ops::Range<usize>>,
) -> Vec<u32> {
    let mut cstart = vec![0u32; ncells + 1];
    let mut total = 0u32;
    for c in cells.clone() {
        cstart[c as usize + 1] += 1;
        total += 1;
    }
    for range in read {
        let (lo, hi) = (range.start * per_layer, range.end * per_layer);
        // The particles in cells before this range.
        let before = cells.clone().filter(|&c| (c as usize) < lo).count() as u32;
        cstart[lo] = before;
        for c in lo..hi {
            cstart[c + 1] += cstart[c];
        }
    }
    cstart[ncells] = total;
    cstart
}

/// The global position of each of this rank's live particles (`cells[i]`,
/// `u32::MAX` for a dead one) in the stable sort by cell over all ranks: the
/// particles of every rank in earlier cells, those of earlier ranks in the
/// same cell, then this rank's before it in the same cell.
///
/// Without a histogram of all cells: each rank counts its particles over
/// the runs of x-layers it occupies and tells the ranks the runs; then each
/// rank sends every other one, for each of that rank's runs, how many of
/// its particles lie in cells before the run and its counts inside it. The
/// messages are a few numbers between ranks that do not overlap, and the
/// counts of the overlap between those that do (neighbouring slabs): O(P)
/// plus the slab's own cells per build, instead of O(all cells).
pub(crate) fn global_positions(
    comm: &dyn Communicator,
    cells: &[u32],
    per_layer: usize,
    layers: usize,
) -> Vec<u64> {
    let me = comm.rank();
    // The runs of occupied layers, [l0, l1) each.
    let mut occupied = vec![false; layers];
    for &c in cells {
        if c != u32::MAX {
            occupied[c as usize / per_layer] = true;
        }
    }
    let mut runs: Vec<[u32; 2]> = Vec::new();
    for (l, &o) in occupied.iter().enumerate() {
        if o {
            match runs.last_mut() {
                Some(r) if r[1] as usize == l => r[1] += 1,
                _ => runs.push([l as u32, l as u32 + 1]),
            }
        }
    }
    // This rank's counts per cell over its runs, and their prefix sums.
    let mut offset = Vec::with_capacity(runs.len() + 1);
    let mut acc = 0usize;
    for r in &runs {
        offset.push(acc);
        acc += (r[1] - r[0]) as usize * per_layer;
    }
    offset.push(acc);
    let run_of_layer = {
        let mut v = vec![u32::MAX; layers];
        for (k, r) in runs.iter().enumerate() {
            for l in r[0]..r[1] {
                v[l as usize] = k as u32;
            }
        }
        v
    };
    let slot = |c: u32| {
        let k = run_of_layer[c as usize / per_layer] as usize;
        offset[k] + c as usize - runs[k][0] as usize * per_layer
    };
    let mut counts = vec![0u32; acc];
    for &c in cells {
        if c != u32::MAX {
            counts[slot(c)] += 1;
        }
    }
    // Particles of this rank in cells before cell `c` (any c).
    let mut prefix = vec![0u64; acc + 1];
    for k in 0..acc {
        prefix[k + 1] = prefix[k] + counts[k] as u64;
    }
    let below = |c: usize| -> u64 {
        // The last run starting at or before c's layer.
        let l = c / per_layer;
        let k = runs.partition_point(|r| (r[0] as usize) <= l);
        if k == 0 {
            return 0;
        }
        let r = runs[k - 1];
        let end = r[1] as usize * per_layer;
        let at = offset[k - 1] + c.min(end) - r[0] as usize * per_layer;
        prefix[at]
    };
    let all_runs: Vec<Vec<[u32; 2]>> = comm
        .allgather(bytemuck::cast_slice(&runs))
        .iter()
        .map(|m| from_bytes::<[u32; 2]>(m))
        .collect();
    // To each rank: for each of its runs, the count below the run, then
    // the segments where one of this rank's runs overlaps it (start cell,
    // length, this rank's counts there); between slabs that do not overlap
    // a message is one number per run.
    let send: Vec<Vec<u8>> = all_runs
        .iter()
        .enumerate()
        .map(|(q, theirs)| {
            if q == me {
                // Its own counts stay here (added below).
                return Vec::new();
            }
            let mut m: Vec<u64> = Vec::new();
            for r in theirs {
                let lo = r[0] as usize * per_layer;
                m.push(below(lo));
                let segs_at = m.len();
                m.push(0);
                for (k, o) in runs.iter().enumerate() {
                    let (a, b) = (o[0].max(r[0]), o[1].min(r[1]));
                    if a >= b {
                        continue;
                    }
                    let (ca, cb) = (a as usize * per_layer, b as usize * per_layer);
                    let from = offset[k] + ca - o[0] as usize * per_layer;
                    m.push(ca as u64);
                    m.push((cb - ca) as u64);
                    m.extend(counts[from..from + cb - ca].iter().map(|&n| n as u64));
                    m[segs_at] += 1;
                }
            }
            bytemuck::cast_slice(&m).to_vec()
        })
        .collect();
    let got = comm.exchange(send);
    // Per own run: the particles of all ranks before it, and per cell the
    // counts of all ranks and of the earlier ranks.
    let mut base: Vec<u64> = runs
        .iter()
        .map(|r| below(r[0] as usize * per_layer))
        .collect();
    let mut all: Vec<u64> = counts.iter().map(|&n| n as u64).collect();
    let mut earlier = vec![0u64; acc];
    for (q, m) in got.iter().enumerate() {
        if q == me {
            continue;
        }
        let v = from_bytes::<u64>(m);
        let mut at = 0;
        for (k, r) in runs.iter().enumerate() {
            base[k] += v[at];
            let segs = v[at + 1] as usize;
            at += 2;
            for _ in 0..segs {
                let (ca, len) = (v[at] as usize, v[at + 1] as usize);
                at += 2;
                let from = offset[k] + ca - r[0] as usize * per_layer;
                for j in 0..len {
                    let n = v[at + j];
                    all[from + j] += n;
                    if q < me {
                        earlier[from + j] += n;
                    }
                }
                at += len;
            }
        }
    }
    // The first position of this rank's particles in each cell.
    let mut first = vec![0u64; acc];
    for (k, _) in runs.iter().enumerate() {
        let mut p = base[k];
        for j in offset[k]..offset[k + 1] {
            first[j] = p + earlier[j];
            p += all[j];
        }
    }
    cells
        .iter()
        .map(|&c| {
            if c == u32::MAX {
                u64::MAX
            } else {
                let j = slot(c);
                let p = first[j];
                first[j] += 1;
                p
            }
        })
        .collect()
}

fn failure_on(rank: usize, f: NumericalFailure) -> NumericalFailure {
    NumericalFailure {
        entity: format!("{} (on rank {rank})", f.entity),
        ..f
    }
}

impl<const D: usize> World<D> {
    /// This world's share on rank `comm.rank()` of `comm.size()`: every rank
    /// calls it on the same whole world (built the same way from the same
    /// scene), and keeps the particles at its positions of the current
    /// storage order. Refuses what the slabs do not handle yet, and a rank
    /// count that leaves a slab narrower than one cutoff.
    pub fn split(mut self, comm: Arc<dyn Communicator>) -> Result<Self, String> {
        let ranks = comm.size();
        if self.slab.is_some() {
            return Err("the world is split already".into());
        }
        if self
            .cfg
            .multirate
            .is_some_and(|m| m.max_ratio > 1 && self.cfg.contact.is_some())
        {
            return Err("multi-rate stepping cannot be split over ranks yet: set time.scheme = \"fixed\" or run on one rank".into());
        }
        if self.cfg.sizes.is_some() && ranks > 1 {
            return Err("a size spread (particles.size_spread) cannot be split over ranks yet (the ghosts and migrating particles do not carry their radii): run on one rank".into());
        }
        let rc = self.cutoff();
        let width = self.cfg.lengths[0] / ranks as f64;
        if ranks > 1 && self.cfg.contact.is_some() && width < rc {
            return Err(format!(
                "{ranks} ranks leave slabs {width:.3e} m wide along x, narrower than one cutoff (2r + skin = {rc:.3e} m; box {:.3e} m): use at most {} ranks",
                self.cfg.lengths[0],
                ((self.cfg.lengths[0] / rc).floor() as usize).max(1)
            ));
        }
        // Removed particles stay in storage until the next build, as in one
        // process (an outflow's checkpoint holds them): the blocks and the
        // list are those of one process's rows, dead ones included.
        let n = self.p.len();
        let dead = self.p.alive.iter().filter(|a| !**a).count();
        // The additive statistics are counted once: by rank 0 for what came
        // before the split, by every rank for its share after it (`gather`
        // adds them up).
        if comm.rank() != 0 {
            let c = &mut self.contacts;
            c.contact_sum = 0.0;
            c.onsets = Onsets::default();
            c.onset_sums = [ExactSum::new(); 2];
            c.overlap_hist.fill(0);
            self.inserted = 0;
            self.removed = 0;
            self.insertions_skipped = 0;
            if let Some(e) = &mut self.exits {
                e.clear();
            }
        }
        let bounds = balanced_bounds(n, ranks);
        let (lo, hi) = (bounds[comm.rank()], bounds[comm.rank() + 1]);
        // A world whose list is current (a checkpoint taken between two
        // builds) keeps it: each rank takes its rows of the list, and the
        // partners beyond its share become its ghosts. Building it anew
        // would reorder storage at another step than the run that wrote
        // the checkpoint.
        let list_current =
            self.cfg.contact.is_some() && !self.need_rebuild && self.nbr.start.len() == n + 1;
        let (ghosts, send, local_list) = if list_current {
            self.distribute_list(&*comm, &bounds)
        } else {
            (Ghosts::default(), vec![Vec::new(); ranks], None)
        };
        let keep: Vec<usize> = (lo..hi).collect();
        self.p.permute(&keep);
        self.dead = self.p.alive.iter().filter(|a| !**a).count();
        self.dead_everywhere = dead;
        let mut remote_read = vec![false; (hi - lo).div_ceil(BLOCK)];
        for list in &send {
            for &i in list {
                remote_read[i as usize / BLOCK] = true;
            }
        }
        // Each rank keeps its share of the tracer pool.
        let pool_bounds = match self.pool.as_mut() {
            Some(pool) => {
                let pb = balanced_bounds(pool.len(), ranks);
                let (a, b) = (pb[comm.rank()], pb[comm.rank() + 1]);
                *pool = pool.slice(a, b);
                self.pool_prev = self.pool_prev[a * D..b * D].to_vec();
                pb
            }
            None => Vec::new(),
        };
        self.slab = Some(Box::new(Slab {
            comm,
            bounds,
            ghosts,
            send,
            remote_read,
            pool_bounds,
            balance: BalanceStats::default(),
        }));
        // The pool's fluctuations per particle, gathered again for the new
        // order (a stale cache would send every particle to the pool).
        self.gather_seen();
        match local_list {
            Some((start, index)) => {
                self.nbr.start = start;
                self.nbr.index = index;
                self.nbr.owner.clear();
                self.nbr.first_reader.clear();
            }
            None => self.need_rebuild = true,
        }
        Ok(self)
    }

    /// This rank's rows of the whole world's current list, in local
    /// indices (partners beyond the share as ghosts n, n+1, ...), the
    /// ghosts, and the send lists (from the partners' owners, who learn
    /// which of theirs are read). Every rank holds the whole world here.
    #[allow(clippy::type_complexity)]
    fn distribute_list(
        &self,
        comm: &dyn Communicator,
        bounds: &[usize],
    ) -> (Ghosts<D>, Vec<Vec<u32>>, Option<(Vec<u32>, Vec<u32>)>) {
        let (me, ranks) = (comm.rank(), comm.size());
        let (lo, hi) = (bounds[me], bounds[me + 1]);
        let (e0, e1) = (self.nbr.start[lo] as usize, self.nbr.start[hi] as usize);
        let mut foreign: Vec<u32> = self.nbr.index[e0..e1]
            .iter()
            .copied()
            .filter(|&j| j as usize >= hi)
            .collect();
        foreign.sort_unstable();
        foreign.dedup();
        let n = hi - lo;
        let owner_of = |j: usize| bounds.partition_point(|&b| b <= j) - 1;
        let start: Vec<u32> = self.nbr.start[lo..=hi]
            .iter()
            .map(|&s| s - e0 as u32)
            .collect();
        let index: Vec<u32> = self.nbr.index[e0..e1]
            .iter()
            .map(|&j| {
                if (j as usize) < hi {
                    j - lo as u32
                } else {
                    (n + foreign
                        .binary_search(&j)
                        .expect("a partner beyond the share")) as u32
                }
            })
            .collect();
        let mut g = Ghosts::<D> {
            from: vec![0..0; ranks],
            ..Default::default()
        };
        let mut asks: Vec<Vec<u32>> = vec![Vec::new(); ranks];
        for (k, &j) in foreign.iter().enumerate() {
            let j = j as usize;
            let q = owner_of(j);
            g.x.push(self.p.x[j]);
            g.v.push(self.p.v[j]);
            g.alive.push(self.p.alive[j]);
            g.species.push(self.p.species[j]);
            g.id.push(self.p.id[j]);
            g.pos.push(j as u64);
            g.owner.push(q as u32);
            if g.from[q].is_empty() {
                g.from[q] = k..k + 1;
            } else {
                g.from[q].end = k + 1;
            }
            asks[q].push((j - bounds[q]) as u32);
        }
        let send: Vec<Vec<u8>> = asks
            .iter()
            .map(|a| bytemuck::cast_slice(a).to_vec())
            .collect();
        let send_lists: Vec<Vec<u32>> = comm
            .exchange(send)
            .iter()
            .map(|m| from_bytes::<u32>(m))
            .collect();
        (g, send_lists, Some((start, index)))
    }

    /// Particles held here and ghosts read from other ranks (`None` for a
    /// world that is not split).
    pub fn slab_counts(&self) -> Option<(usize, usize)> {
        self.slab.as_ref().map(|s| (self.p.len(), s.ghosts.x.len()))
    }

    /// What the builds did to the cuts (`None` unless split).
    pub fn balance(&self) -> Option<BalanceStats> {
        self.slab.as_ref().map(|s| s.balance)
    }

    /// What this rank has exchanged with the others so far (`None` for a
    /// world that is not split).
    pub fn traffic(&self) -> Option<ductmix_core::comm::Traffic> {
        self.slab.as_ref().map(|s| s.comm.traffic())
    }

    /// Rank and rank count (0 of 1 for a world that is not split).
    pub fn rank_of(&self) -> (usize, usize) {
        self.slab
            .as_ref()
            .map(|s| (s.rank(), s.size()))
            .unwrap_or((0, 1))
    }

    /// The common velocity sums, the row count and the largest deviation
    /// over all ranks (the identity without slabs), in one sum and one
    /// maximum over the ranks that also agree on whether any rank failed in this step (`failed`: this
    /// rank did), on the rebuild (`removed`: particles this step removes)
    /// and on a stop request; the agreement is kept for `agree` and
    /// `agree_rebuild` of the same step.
    pub(crate) fn across_ranks(
        &mut self,
        sum: [ExactSum; D],
        rows: usize,
        dev: f64,
        failed: bool,
        removed: usize,
        rebinds: usize,
    ) -> (Vect<D>, usize, f64) {
        let Some(slab) = &self.slab else {
            return (Vect::<D>::from_fn(|k, _| sum[k].value()), rows, dev);
        };
        // One sum over the ranks (exact: integers; an MPI all-reduce, whose
        // cost grows with log P, not an all-gather, which grows with P) and
        // one maximum. The limbs of the exact sums add as integers; their
        // flags of a NaN or an infinity are counted and OR-ed after.
        let mut tot: Vec<i64> = Vec::with_capacity(D * (ExactSum::PARTS + 2) + 7);
        for s in &sum {
            let parts = s.to_parts();
            let special = parts[ExactSum::PARTS - 1];
            tot.extend_from_slice(&parts[..ExactSum::PARTS - 1]);
            tot.extend([special & 1, (special >> 1) & 1, (special >> 2) & 1]);
        }
        let k = D * (ExactSum::PARTS + 2);
        tot.extend([
            rows as i64,
            failed as i64,
            self.need_rebuild as i64,
            (self.dead + removed) as i64,
            self.p.len() as i64,
            self.stop_asked as i64,
            rebinds as i64,
        ]);
        slab.comm.allreduce_sum_i64(&mut tot);
        let mut dev_max = [dev];
        slab.comm.allreduce_max_f64(&mut dev_max);
        let dev_max = dev_max[0];
        self.dead_everywhere = tot[k + 3] as usize;
        self.agreed = Some(StepAgreement {
            any_failure: tot[k + 1] > 0,
            failure_used: false,
            rebuild: tot[k + 2] > 0 || tot[k + 3] * 8 > tot[k + 4],
            stop: tot[k + 5] > 0,
            rebinds: tot[k + 6] > 0,
        });
        let stride = ExactSum::PARTS + 2;
        let v = Vect::<D>::from_fn(|c, _| {
            let t = &tot[c * stride..(c + 1) * stride];
            let mut parts = t[..ExactSum::PARTS - 1].to_vec();
            let flags = &t[ExactSum::PARTS - 1..];
            parts.push(
                (flags[0] > 0) as i64 | ((flags[1] > 0) as i64) << 1 | ((flags[2] > 0) as i64) << 2,
            );
            ExactSum::from_parts(&parts).value()
        });
        (v, tot[k] as usize, dev_max)
    }

    /// Every rank's outcome of a phase, agreed: the failure of the lowest
    /// failing rank on every rank (naming it), or success everywhere. With
    /// slabs no rank may leave the step alone, or the others would wait for
    /// it forever.
    pub(crate) fn agree(
        &mut self,
        r: Result<(), NumericalFailure>,
    ) -> Result<(), NumericalFailure> {
        if self.slab.is_none() {
            return r;
        }
        // This step's drift has agreed that no rank failed (every failure
        // of the step is known by then): nothing to exchange.
        if let Some(a) = self.agreed.as_mut()
            && let Some(false) = a.take_failure()
        {
            debug_assert!(r.is_ok(), "a failure the drift did not count");
            return r;
        }
        self.agree_now(r)
    }

    /// A phase's outcome on every rank, agreed now (whatever the step's
    /// drift agreed): the lowest failing rank's failure, naming it, on every
    /// rank, or success everywhere. Every rank must call it.
    pub(crate) fn agree_now(
        &mut self,
        r: Result<(), NumericalFailure>,
    ) -> Result<(), NumericalFailure> {
        let Some(slab) = &self.slab else {
            return r;
        };
        let mut flag = [r.is_err() as i64];
        slab.comm.allreduce_sum_i64(&mut flag);
        if flag[0] == 0 {
            return Ok(());
        }
        let mine = match &r {
            Ok(()) => Vec::new(),
            Err(f) => serde_json::to_vec(f).unwrap_or_else(|_| b"{}".to_vec()),
        };
        let all = slab.comm.allgather(&mine);
        for (q, m) in all.iter().enumerate() {
            if !m.is_empty() {
                let f: NumericalFailure = serde_json::from_slice(m).unwrap_or(NumericalFailure {
                    step: self.step,
                    time: self.time,
                    entity: String::new(),
                    quantity: "a numerical failure".into(),
                    cause: "its report could not be read".into(),
                });
                return Err(failure_on(q, f));
            }
        }
        unreachable!("a failure was counted but none was sent")
    }

    /// The seen-velocity cache of a split world with a shared pool: each
    /// rank asks the owners of the tracers its particles are bound to (of
    /// `rows`, or of every particle: a fresh cache) for their fluctuations
    /// at the two tracer times, and answers the others' requests from its
    /// share. The entries are those one process gathers from the whole pool.
    /// Every rank must call it.
    pub(crate) fn fetch_seen(&mut self, rows: Option<&[usize]>) {
        let (Some(slab), Some(pool)) = (&self.slab, &self.pool) else {
            return;
        };
        let comm = slab.comm.clone();
        let pb = &slab.pool_bounds;
        let (me, ranks) = (comm.rank(), comm.size());
        let n = self.p.len();
        let all: Vec<usize>;
        let rows = match rows {
            Some(r) => r,
            None => {
                all = (0..n).collect();
                &all
            }
        };
        let owner = |t: u32| pb.partition_point(|&b| b <= t as usize) - 1;
        let mut ask: Vec<Vec<u32>> = vec![Vec::new(); ranks];
        let mut slot = Vec::with_capacity(rows.len());
        for &i in rows {
            let t = self.p.tracer[i];
            let q = owner(t);
            slot.push((q, ask[q].len()));
            ask[q].push(t);
        }
        let asks: Vec<Vec<u8>> = ask
            .iter()
            .map(|a| bytemuck::cast_slice(a).to_vec())
            .collect();
        let got = comm.exchange(asks);
        let first = pb[me];
        let prev = &self.pool_prev;
        let answers: Vec<Vec<u8>> = got
            .iter()
            .map(|m| {
                let ts: Vec<u32> = from_bytes(m);
                let mut v: Vec<f64> = Vec::with_capacity(ts.len() * 2 * D);
                for t in ts {
                    let l = t as usize - first;
                    v.extend_from_slice(&prev[l * D..l * D + D]);
                    v.extend_from_slice(&pool.u[l * D..l * D + D]);
                }
                bytemuck::cast_slice(&v).to_vec()
            })
            .collect();
        let replies: Vec<Vec<f64>> = comm
            .exchange(answers)
            .iter()
            .map(|m| from_bytes(m))
            .collect();
        let steps_done = pool.steps_done;
        let c = &mut self.seen;
        // Entries of another pool step match nothing (rows not asked for
        // would otherwise keep old fluctuations under a current tracer).
        if c.pool_step != Some(steps_done) {
            c.rows.clear();
        }
        c.rows.resize(n, SeenRow::NONE);
        for (&i, &(q, j)) in rows.iter().zip(&slot) {
            let r = &replies[q][j * 2 * D..(j + 1) * 2 * D];
            c.rows[i] = SeenRow::new(self.p.tracer[i], &r[..D], &r[D..]);
        }
        c.pool_step = Some(steps_done);
    }

    /// Whether the list must be built before the next step, as all ranks
    /// decide it, and whether a stop was asked for on any rank.
    pub(crate) fn agree_rebuild(&mut self, half_skin: f64, stop: bool) -> (bool, bool) {
        let local = self.need_rebuild;
        let Some(slab) = &self.slab else {
            return (
                local || self.dead * 8 > self.p.len() || self.drift_bound > half_skin,
                stop,
            );
        };
        // Agreed with this step's drift.
        // The one reason set after the drift is the reservoir's refill,
        // which every rank decides alike (its state is replicated).
        if let Some(a) = self.agreed.take() {
            return (
                a.rebuild || self.need_rebuild || self.drift_bound > half_skin,
                a.stop,
            );
        }
        let mut v = [
            local as i64,
            self.dead as i64,
            self.p.len() as i64,
            stop as i64,
        ];
        slab.comm.allreduce_sum_i64(&mut v);
        (
            v[0] > 0 || v[1] * 8 > v[2] || self.drift_bound > half_skin,
            v[3] > 0,
        )
    }

    /// Before a force pass: the ghosts' x, v and liveness from their owners.
    pub(crate) fn refresh_ghosts(&mut self) {
        let Some(slab) = self.slab.as_mut() else {
            return;
        };
        let send: Vec<Vec<u8>> = slab
            .send
            .iter()
            .map(|list| {
                if list.is_empty() {
                    return Vec::new();
                }
                let mut m = Message::default();
                let x: Vec<Vect<D>> = list.iter().map(|&i| self.p.x[i as usize]).collect();
                let v: Vec<Vect<D>> = list.iter().map(|&i| self.p.v[i as usize]).collect();
                let a: Vec<u8> = list
                    .iter()
                    .map(|&i| self.p.alive[i as usize] as u8)
                    .collect();
                m.put(&x);
                m.put(&v);
                m.put(&a);
                m.0
            })
            .collect();
        // Point to point: to the ranks that read this rank's particles, from
        // those whose particles this rank reads.
        let to: Vec<bool> = slab.send.iter().map(|l| !l.is_empty()).collect();
        let from: Vec<bool> = (0..slab.size())
            .map(|q| slab.ghosts.from.get(q).is_some_and(|r| !r.is_empty()))
            .collect();
        let got = slab.comm.exchange_with(send, &to, &from);
        let g = &mut slab.ghosts;
        for (q, m) in got.iter().enumerate() {
            let range = g.from.get(q).cloned().unwrap_or(0..0);
            if range.is_empty() {
                continue;
            }
            let mut r = Reader::new(m);
            let (x, v, a) = (r.take::<Vect<D>>(), r.take::<Vect<D>>(), r.take::<u8>());
            g.x[range.clone()].copy_from_slice(&x);
            g.v[range.clone()].copy_from_slice(&v);
            for (dst, src) in g.alive[range].iter_mut().zip(a) {
                *dst = src != 0;
            }
        }
    }

    /// After the pairs: the contributions to ghosts (`(j, f)` in owner order,
    /// j = n + ghost index) go to their owners; returns those received for
    /// the owned particles, from every rank in rank order.
    pub(crate) fn exchange_contributions(
        &self,
        remote: Vec<(u32, Vect<D>)>,
    ) -> Vec<(u32, Vect<D>)> {
        let Some(slab) = &self.slab else {
            return Vec::new();
        };
        let n = self.p.len();
        let g = &slab.ghosts;
        let mut per: Vec<(Vec<u32>, Vec<Vect<D>>)> = vec![(Vec::new(), Vec::new()); slab.size()];
        for (j, f) in remote {
            let k = j as usize - n;
            let q = g.owner[k] as usize;
            per[q].0.push((g.pos[k] as usize - slab.bounds[q]) as u32);
            per[q].1.push(f);
        }
        let send = per
            .into_iter()
            .map(|(idx, fs)| {
                if idx.is_empty() {
                    return Vec::new();
                }
                let mut m = Message::default();
                m.put(&idx);
                m.put(&fs);
                m.0
            })
            .collect();
        // Back to the owners of this rank's ghosts, from the ranks that read
        // this rank's particles (the reverse of the ghost refresh).
        let to: Vec<bool> = (0..slab.size())
            .map(|q| g.from.get(q).is_some_and(|r| !r.is_empty()))
            .collect();
        let from: Vec<bool> = slab.send.iter().map(|l| !l.is_empty()).collect();
        let mut out = Vec::new();
        for m in slab.comm.exchange_with(send, &to, &from) {
            if m.is_empty() {
                continue;
            }
            let mut r = Reader::new(&m);
            let (idx, fs) = (r.take::<u32>(), r.take::<Vect<D>>());
            out.extend(idx.into_iter().zip(fs));
        }
        out
    }

    /// The neighbour-list build of a split world: the global sort by cell,
    /// the new cuts, the migration, the ghosts and the list of the owned
    /// particles (see the module documentation).
    pub(crate) fn rebuild_slab(&mut self) {
        let slab = self.slab.take().expect("a split world");
        let comm = slab.comm.clone();
        let pool_bounds = slab.pool_bounds.clone();
        let (me, ranks) = (comm.rank(), comm.size());
        // Each rank's live box and reservoir particles, for the cuts.
        let mut mine = [0u64; 2];
        for (a, s) in self.p.alive.iter().zip(&self.p.species) {
            if *a {
                mine[(*s == RESERVOIR) as usize] += 1;
            }
        }
        let counts = allgather_pair(comm.as_ref(), mine);
        let total: usize = counts.iter().map(|c| (c[0] + c[1]) as usize).sum();
        let rc = self.cutoff();
        let periodic = self.periodic();
        // The grid of one process: with an inflow, it reaches three
        // reservoir lengths upstream of x = 0.
        let upstream = self
            .reservoir
            .as_ref()
            .map(|r| r.length * 3.0)
            .unwrap_or(0.0);
        let grid = CellGrid::new(self.cfg.lengths, periodic, rc, upstream, total);
        let ncells = grid.cells();
        let cells: Vec<u32> = self
            .p
            .x
            .par_iter()
            .zip(self.p.alive.par_iter())
            .map(|(x, &a)| if a { grid.cell_of(x) as u32 } else { u32::MAX })
            .collect();
        // The global position of each live particle in the new order (a
        // stable sort by cell over all ranks), from the counts of the layers
        // the ranks occupy (no histogram of all cells).
        let per_layer: usize = ncells / grid.nc[0];
        let pos = global_positions(comm.as_ref(), &cells, per_layer, grid.nc[0]);
        let (bounds, rebalanced) = next_bounds(&counts);
        let mut balance = slab.balance;
        balance.builds += 1;
        balance.rebalances += rebalanced as u64;
        // Migration: every live particle to the rank of its position.
        let dest_of = |p: u64| bounds.partition_point(|&b| b as u64 <= p) - 1;
        let mut pick: Vec<Vec<usize>> = vec![Vec::new(); ranks];
        for (i, &p) in pos.iter().enumerate() {
            if p != u64::MAX {
                let mut q = dest_of(p);
                // Empty shares (bounds equal) hold nothing.
                while bounds[q + 1] as u64 <= p {
                    q += 1;
                }
                pick[q].push(i);
            }
        }
        // The particles that stay are moved directly; only the migrants
        // travel as messages.
        let send: Vec<Vec<u8>> = pick
            .iter()
            .enumerate()
            .map(|(q, idx)| {
                if q == me {
                    Vec::new()
                } else {
                    self.pack(idx, &pos, &cells)
                }
            })
            .collect();
        balance.migrants += pick
            .iter()
            .enumerate()
            .filter(|(q, _)| *q != me)
            .map(|(_, idx)| idx.len() as u64)
            .sum::<u64>();
        let got = comm.exchange(send);
        let n_new = bounds[me + 1] - bounds[me];
        let mut newp = Particles::<D> {
            bound: self.p.bound.as_ref().map(|_| BoundTracers::default()),
            ..Default::default()
        };
        let mut new_cells = vec![0u32; n_new];
        newp.resize_for_slab(n_new);
        self.keep(
            &pick[me],
            &pos,
            &cells,
            bounds[me],
            &mut newp,
            &mut new_cells,
        );
        for m in &got {
            if !m.is_empty() {
                self.unpack(m, bounds[me], &mut newp, &mut new_cells);
            }
        }
        // The cache entries of the particles that stay move with them; the
        // migrants' are fetched once the slab is set up.
        let old = std::mem::take(&mut self.seen);
        if old.pool_step.is_some() && self.pool.is_some() {
            let c = &mut self.seen;
            c.pool_step = old.pool_step;
            c.rows = vec![SeenRow::NONE; n_new];
            for &i in &pick[me] {
                if let Some(&row) = old.rows.get(i) {
                    let k = pos[i] as usize - bounds[me];
                    c.rows[k] = row;
                }
            }
        }
        self.p = newp;
        self.dead = 0;
        self.dead_everywhere = 0;
        // The ghosts: each rank asks for the particles of later ranks in its
        // x-layers and the next one (and across a periodic x face, the last).
        let layers = grid.nc[0];
        let (lf, ll) = match (new_cells.first(), new_cells.last()) {
            (Some(&a), Some(&b)) => (a as usize / per_layer, b as usize / per_layer),
            _ => (usize::MAX, 0),
        };
        let ranges = allgather_pair(comm.as_ref(), [lf as u64, ll as u64]);
        let wants = |r: usize, layer: usize| {
            let [a, b] = ranges[r];
            if a == u64::MAX {
                return false;
            }
            let (a, b) = (a as usize, b as usize);
            (layer >= a && layer <= b + 1) || (periodic[0] && a == 0 && layer + 1 == layers)
        };
        let mut send_lists: Vec<Vec<u32>> = vec![Vec::new(); ranks];
        for (r, list) in send_lists.iter_mut().enumerate().take(me) {
            for (i, &c) in new_cells.iter().enumerate() {
                if wants(r, c as usize / per_layer) {
                    list.push(i as u32);
                }
            }
        }
        let offset = bounds[me];
        let send: Vec<Vec<u8>> = send_lists
            .iter()
            .map(|list| {
                if list.is_empty() {
                    return Vec::new();
                }
                let mut m = Message::default();
                let sel = |f: &dyn Fn(usize) -> Vect<D>| {
                    list.iter().map(|&i| f(i as usize)).collect::<Vec<_>>()
                };
                m.put(&sel(&|i| self.p.x[i]));
                m.put(&sel(&|i| self.p.v[i]));
                m.put(
                    &list
                        .iter()
                        .map(|&i| self.p.alive[i as usize] as u8)
                        .collect::<Vec<_>>(),
                );
                m.put(
                    &list
                        .iter()
                        .map(|&i| self.p.species[i as usize])
                        .collect::<Vec<_>>(),
                );
                m.put(
                    &list
                        .iter()
                        .map(|&i| self.p.id[i as usize])
                        .collect::<Vec<_>>(),
                );
                m.put(
                    &list
                        .iter()
                        .map(|&i| (offset + i as usize) as u64)
                        .collect::<Vec<_>>(),
                );
                m.put(
                    &list
                        .iter()
                        .map(|&i| new_cells[i as usize])
                        .collect::<Vec<_>>(),
                );
                m.0
            })
            .collect();
        let got = comm.exchange(send);
        let mut g = Ghosts::<D> {
            from: vec![0..0; ranks],
            ..Default::default()
        };
        let mut ghost_cells = Vec::new();
        for (q, m) in got.iter().enumerate() {
            if m.is_empty() {
                continue;
            }
            let mut r = Reader::new(m);
            let at = g.x.len();
            g.x.extend(r.take::<Vect<D>>());
            g.v.extend(r.take::<Vect<D>>());
            g.alive.extend(r.take::<u8>().into_iter().map(|a| a != 0));
            g.species.extend(r.take::<u8>());
            g.id.extend(r.take::<u64>());
            g.pos.extend(r.take::<u64>());
            ghost_cells.extend(r.take::<u32>());
            g.owner
                .extend(std::iter::repeat_n(q as u32, g.x.len() - at));
            g.from[q] = at..g.x.len();
        }
        let n = self.p.len();
        assert!(
            g.x.is_empty() || n % BLOCK == 0,
            "rank {me} holds {n} particles, not a multiple of {BLOCK}, and reads ghosts"
        );
        // The search over the owned particles and the ghosts after them (in
        // cell order together), with only the owned ones as owners.
        let cstart = search_starts(
            new_cells.iter().chain(&ghost_cells).copied(),
            ncells,
            per_layer,
            read_layers(&new_cells, per_layer, layers, periodic[0]),
        );
        let mut x_all = self.p.x.clone();
        x_all.extend_from_slice(&g.x);
        let mut v_all = self.p.v.clone();
        v_all.extend_from_slice(&g.v);
        let rows = grid.forward_rows();
        let search = CellSearch {
            grid,
            cstart: &cstart,
            x: &x_all,
            v: &v_all,
            images: Images::new(self.cfg.lengths, periodic),
            rows: &rows,
            rc2: rc * rc,
            dedupe: (0..D).any(|k| periodic[k] && grid.nc[k] < 3),
            owners_end: n,
        };
        let (c_lo, c_hi) = match (new_cells.first(), new_cells.last()) {
            (Some(&a), Some(&b)) => (a as usize, b as usize + 1),
            _ => (0, 0),
        };
        let parts: Vec<ListPart> = (c_lo..c_hi)
            .step_by(CELLS_PER_BLOCK)
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|c| search.block(c, (c + CELLS_PER_BLOCK).min(c_hi)))
            .collect();
        let mut fastest = (0.0f64, 0usize, 0usize);
        for (_, _, f) in &parts {
            if f.0 > fastest.0 {
                fastest = *f;
            }
        }
        self.nbr.assemble(n, &parts);
        let id_of = |k: usize| if k < n { self.p.id[k] } else { g.id[k - n] };
        let local_fastest = (fastest.0, id_of(fastest.1), id_of(fastest.2));
        // The fastest approach of all ranks (the first rank's on a tie).
        let all = comm.allgather(bytemuck::cast_slice(&[
            local_fastest.0.to_bits(),
            local_fastest.1,
            local_fastest.2,
        ]));
        let mut best = (0.0f64, 0u64, 0u64);
        for m in &all {
            let v = from_bytes::<u64>(m);
            let s = f64::from_bits(v[0]);
            if s > best.0 {
                best = (s, v[1], v[2]);
            }
        }
        self.fastest_approach = (best.0 > 0.0).then_some(best);
        self.nbr.builds += 1;
        self.drift_bound = 0.0;
        self.need_rebuild = false;
        let nb = n.div_ceil(BLOCK);
        let mut remote_read = vec![false; nb];
        for list in &send_lists {
            for &i in list {
                remote_read[i as usize / BLOCK] = true;
            }
        }
        self.slab = Some(Box::new(Slab {
            comm,
            bounds,
            ghosts: g,
            send: send_lists,
            remote_read,
            pool_bounds,
            balance,
        }));
        // The pool's fluctuations per particle for the new order: with a
        // shared pool the entries that did not move with their particles
        // are fetched; otherwise gathered again (a stale cache would send
        // every particle to the pool).
        let current = self.pool.as_ref().map(|p| p.steps_done) == self.seen.pool_step;
        if self.pool_is_shared() && current {
            let stale: Vec<usize> = (0..self.p.len())
                .filter(|&i| self.seen.tracer(i) != Some(self.p.tracer[i]))
                .collect();
            self.fetch_seen(Some(&stale));
        } else {
            self.gather_seen();
        }
    }

    /// The particles `idx` with their new global positions and cells, as
    /// one message (every per-particle array, column by column).
    fn pack(&self, idx: &[usize], pos: &[u64], cells: &[u32]) -> Vec<u8> {
        if idx.is_empty() {
            return Vec::new();
        }
        let p = &self.p;
        let mut m = Message::default();
        let col = |m: &mut Message, f: &dyn Fn(usize) -> u64| {
            m.put(&idx.iter().map(|&i| f(i)).collect::<Vec<u64>>())
        };
        col(&mut m, &|i| pos[i]);
        m.put(&idx.iter().map(|&i| cells[i]).collect::<Vec<u32>>());
        col(&mut m, &|i| p.id[i]);
        m.put(&idx.iter().map(|&i| p.species[i]).collect::<Vec<u8>>());
        for a in [&p.x, &p.v, &p.f] {
            m.put(&idx.iter().map(|&i| a[i]).collect::<Vec<Vect<D>>>());
        }
        m.put(&idx.iter().map(|&i| p.tracer[i]).collect::<Vec<u32>>());
        m.put(&idx.iter().map(|&i| p.binds[i]).collect::<Vec<u32>>());
        m.put(&idx.iter().map(|&i| p.entry_time[i]).collect::<Vec<f64>>());
        m.put(&idx.iter().map(|&i| p.entry_y[i]).collect::<Vec<f64>>());
        m.put(&bools(
            &idx.iter().map(|&i| p.alive[i]).collect::<Vec<bool>>(),
        ));
        if let Some(b) = &p.bound {
            for a in [&b.w, &b.beta, &b.u_prev, &b.u_now] {
                m.put(&idx.iter().map(|&i| a[i]).collect::<Vec<Vect<D>>>());
            }
            m.put(&idx.iter().map(|&i| b.zeta[i]).collect::<Vec<f64>>());
            m.put(
                &idx.iter()
                    .map(|&i| b.rng[i].state())
                    .collect::<Vec<[u64; 2]>>(),
            );
        }
        m.0
    }

    /// Place the particles `idx` that stay on this rank at their new local
    /// rows (what `pack` and `unpack` do for a migrant, without the copies).
    fn keep(
        &self,
        idx: &[usize],
        pos: &[u64],
        cells: &[u32],
        offset: usize,
        q: &mut Particles<D>,
        new_cells: &mut [u32],
    ) {
        let p = &self.p;
        for &i in idx {
            let k = pos[i] as usize - offset;
            new_cells[k] = cells[i];
            q.id[k] = p.id[i];
            q.species[k] = p.species[i];
            q.x[k] = p.x[i];
            q.v[k] = p.v[i];
            q.f[k] = p.f[i];
            q.tracer[k] = p.tracer[i];
            q.binds[k] = p.binds[i];
            q.entry_time[k] = p.entry_time[i];
            q.entry_y[k] = p.entry_y[i];
            q.alive[k] = p.alive[i];
        }
        if let (Some(b), Some(nb)) = (&p.bound, &mut q.bound) {
            for &i in idx {
                let k = pos[i] as usize - offset;
                nb.w[k] = b.w[i];
                nb.beta[k] = b.beta[i];
                nb.u_prev[k] = b.u_prev[i];
                nb.u_now[k] = b.u_now[i];
                nb.zeta[k] = b.zeta[i];
                nb.rng[k] = b.rng[i];
            }
        }
    }

    /// Place the particles of one migration message at their local rows.
    fn unpack(&self, m: &[u8], offset: usize, p: &mut Particles<D>, cells: &mut [u32]) {
        let mut r = Reader::new(m);
        let pos = r.take::<u64>();
        let at: Vec<usize> = pos.iter().map(|&q| q as usize - offset).collect();
        fn put<T: Copy>(dst: &mut [T], at: &[usize], src: Vec<T>) {
            for (&k, v) in at.iter().zip(src) {
                dst[k] = v;
            }
        }
        put(cells, &at, r.take::<u32>());
        put(&mut p.id, &at, r.take::<u64>());
        put(&mut p.species, &at, r.take::<u8>());
        put(&mut p.x, &at, r.take::<Vect<D>>());
        put(&mut p.v, &at, r.take::<Vect<D>>());
        put(&mut p.f, &at, r.take::<Vect<D>>());
        put(&mut p.tracer, &at, r.take::<u32>());
        put(&mut p.binds, &at, r.take::<u32>());
        put(&mut p.entry_time, &at, r.take::<f64>());
        put(&mut p.entry_y, &at, r.take::<f64>());
        let alive: Vec<bool> = r.take::<u8>().into_iter().map(|a| a != 0).collect();
        put(&mut p.alive, &at, alive);
        if let Some(b) = &mut p.bound {
            put(&mut b.w, &at, r.take::<Vect<D>>());
            put(&mut b.beta, &at, r.take::<Vect<D>>());
            put(&mut b.u_prev, &at, r.take::<Vect<D>>());
            put(&mut b.u_now, &at, r.take::<Vect<D>>());
            put(&mut b.zeta, &at, r.take::<f64>());
            let rng: Vec<CounterRng> = r
                .take::<[u64; 2]>()
                .into_iter()
                .map(CounterRng::from_state)
                .collect();
            put(&mut b.rng, &at, rng);
        }
        debug_assert!(r.is_done());
    }

    /// The whole world as one process would hold it, on rank 0 (`None` on
    /// the others; a world that is not split is returned as it is): the
    /// particles in global order, the list in global indices, the counters
    /// and the contact statistics of all ranks. Every rank must call it.
    pub fn gather(&self) -> Option<World<D>> {
        self.gather_parts(true, true)
    }

    /// The particles and statistics of the whole world on rank 0, for the
    /// observers: without the neighbour list (the ranks sample the overlaps
    /// themselves, `sample_overlaps`), and with the tracer pool only if
    /// `pool` (the particle files' seen velocities need it). Cheaper than
    /// [`World::gather`] by the list and the pool. Every rank must call it.
    pub fn gather_for_observers(&mut self, pool: bool) -> Option<World<D>> {
        if self.slab.is_none() {
            return Some(self.clone());
        }
        let mut g = self.gather_parts(false, pool);
        if let Some(g) = &mut g {
            g.sampled_by_ranks = true;
        }
        g
    }

    fn gather_parts(&self, list: bool, pool: bool) -> Option<World<D>> {
        let Some(slab) = &self.slab else {
            return Some(self.clone());
        };
        let head = self.head();
        let share = self.share_bytes(list, pool);
        let send: Vec<Vec<u8>> = (0..slab.size())
            .map(|q| if q == 0 { share.clone() } else { Vec::new() })
            .collect();
        let got = slab.comm.exchange(send);
        Some(World::assemble(head?, &got, list))
    }

    /// This rank's share of a split world as bytes: its particles at their
    /// global positions, with `list` its neighbour-list rows in global
    /// indices, with `pool` its share of the tracer pool. [`World::assemble`]
    /// reads the shares of every rank back into one process's world (a
    /// gather sends them to rank 0, a checkpoint writes one file per rank).
    pub fn share_bytes(&self, list: bool, pool: bool) -> Vec<u8> {
        let Some(slab) = &self.slab else {
            return Vec::new();
        };
        let n = self.p.len();
        let all_idx: Vec<usize> = (0..n).collect();
        let pos: Vec<u64> = (0..n).map(|i| (slab.offset() + i) as u64).collect();
        let cells = vec![0u32; n];
        let m = self.pack(&all_idx, &pos, &cells);
        let mut lists = Message::default();
        let gpos = |j: u32| -> u32 {
            let j = j as usize;
            if j < n {
                (slab.offset() + j) as u32
            } else {
                slab.ghosts.pos[j - n] as u32
            }
        };
        if list {
            let counts: Vec<u32> = self.nbr.start.windows(2).map(|w| w[1] - w[0]).collect();
            lists.put(&counts);
            lists.put(
                &self
                    .nbr
                    .index
                    .iter()
                    .map(|&j| gpos(j))
                    .collect::<Vec<u32>>(),
            );
        } else {
            lists.put::<u32>(&[]);
            lists.put::<u32>(&[]);
        }
        let tracers = match (&self.pool, pool) {
            (Some(p), true) => postcard::to_stdvec(&(p, &self.pool_prev)).unwrap_or_default(),
            _ => Vec::new(),
        };
        let mut all = Message::default();
        all.put(&m);
        all.put(&lists.0);
        all.put(&tracers);
        all.0
    }

    /// The state of a split world that is not its particles and list, with
    /// the counters and contact statistics totalled over the ranks: one
    /// process's world without particles, on rank 0 (`None` on the others;
    /// a world that is not split is cloned without its particles). Every
    /// rank must call it. [`World::assemble`] adds the particles.
    pub fn head(&self) -> Option<World<D>> {
        let Some(slab) = &self.slab else {
            let mut w = self.clone();
            w.p = Particles {
                bound: self.p.bound.as_ref().map(|_| BoundTracers::default()),
                ..Default::default()
            };
            w.nbr = NeighborList::default();
            return Some(w);
        };
        let comm = &slab.comm;
        let c = &self.contacts;
        let mut stats: Vec<i64> = vec![
            c.contact_sum as i64,
            c.onsets.count as i64,
            self.inserted as i64,
            self.removed as i64,
            self.insertions_skipped as i64,
        ];
        stats.extend(c.onset_sums[0].to_parts());
        stats.extend(c.onset_sums[1].to_parts());
        stats.extend(c.overlap_hist.iter().map(|&h| h as i64));
        comm.allreduce_sum_i64(&mut stats);
        let mut maxo = [c.max_overlap_ratio];
        comm.allreduce_max_f64(&mut maxo);
        if slab.rank() != 0 {
            return None;
        }
        // The rest of the world is rank 0's (the same on every rank), cloned
        // without the particles and the list, which come from the shares.
        let mut w = World {
            cfg: self.cfg.clone(),
            time: self.time,
            step: self.step,
            p: Particles::default(),
            nbr: NeighborList::default(),
            // The pool's shares come with the particles (`assemble`).
            pool: None,
            pool_prev: Vec::new(),
            pool_time: self.pool_time,
            seen: Default::default(),
            field: self.field.clone(),
            local_time: self.local_time,
            insertions_skipped: self.insertions_skipped,
            exits: self.exits.clone(),
            reservoir: self.reservoir.clone(),
            next_id: self.next_id,
            contacts: self.contacts.clone(),
            inserted: self.inserted,
            removed: self.removed,
            need_rebuild: self.need_rebuild,
            dead: 0,
            mean_velocity: self.mean_velocity,
            drift_bound: self.drift_bound,
            last_deviation: self.last_deviation,
            fastest_approach: self.fastest_approach,
            multirate: self.multirate.clone(),
            fixed_left: self.fixed_left,
            ratio_hint: self.ratio_hint,
            profile: None,
            inbox: Vec::new(),
            slab: None,
            sampled_by_ranks: false,
            agreed: None,
            failing: false,
            stop_asked: false,
            dead_everywhere: 0,
        };
        w.p = Particles {
            bound: self.p.bound.as_ref().map(|_| BoundTracers::default()),
            ..Default::default()
        };
        w.nbr.builds = self.nbr.builds;
        w.contacts.contact_sum = stats[0] as f64;
        w.contacts.onsets.count = stats[1] as f64;
        w.inserted = stats[2] as u64;
        w.removed = stats[3] as u64;
        w.insertions_skipped = stats[4] as u64;
        let e = 5;
        w.contacts.onset_sums[0] = ExactSum::from_parts(&stats[e..e + ExactSum::PARTS]);
        w.contacts.onset_sums[1] =
            ExactSum::from_parts(&stats[e + ExactSum::PARTS..e + 2 * ExactSum::PARTS]);
        w.contacts.sync_onsets();
        w.contacts.overlap_hist = stats[e + 2 * ExactSum::PARTS..]
            .iter()
            .map(|&h| h as u64)
            .collect();
        w.contacts.max_overlap_ratio = maxo[0];
        Some(w)
    }

    /// One process's world from its head ([`World::head`]) and the shares
    /// of every rank in rank order ([`World::share_bytes`], with the list
    /// if `list`): the particles in global order, the list in global
    /// indices.
    pub fn assemble(mut w: World<D>, shares: &[Vec<u8>], list: bool) -> World<D> {
        let parts: Vec<(Vec<u8>, Vec<u8>)> = shares
            .iter()
            .map(|msg| {
                let mut r = Reader::new(msg);
                (r.take::<u8>(), r.take::<u8>())
            })
            .collect();
        // The pool from its shares, in rank order (tracer order).
        let pools: Vec<(TracerPool<D>, Vec<f64>)> = shares
            .iter()
            .filter_map(|msg| {
                let mut r = Reader::new(msg);
                let (_, _, t) = (r.take::<u8>(), r.take::<u8>(), r.take::<u8>());
                (!t.is_empty())
                    .then(|| postcard::from_bytes(&t).ok())
                    .flatten()
            })
            .collect();
        if !pools.is_empty() {
            let (ps, prevs): (Vec<_>, Vec<_>) = pools.into_iter().unzip();
            w.pool = TracerPool::concat(&ps);
            w.pool_prev = prevs.concat();
        }
        let total: usize = parts
            .iter()
            .map(|(part, _)| {
                if part.is_empty() {
                    0
                } else {
                    Reader::new(part).take::<u64>().len()
                }
            })
            .sum();
        let mut p = std::mem::take(&mut w.p);
        p.resize_for_slab(total);
        let mut cells = vec![0u32; total];
        let mut start = vec![0u32];
        let mut index = Vec::new();
        for (part, list) in &parts {
            if !part.is_empty() {
                w.unpack(part, 0, &mut p, &mut cells);
            }
            let mut lr = Reader::new(list);
            let (cnt, idx) = (lr.take::<u32>(), lr.take::<u32>());
            for c in cnt {
                start.push(start.last().copied().unwrap_or(0) + c);
            }
            index.extend(idx);
        }
        w.p = p;
        let builds = w.nbr.builds;
        if list {
            w.nbr.start = start;
            w.nbr.index = index;
            w.nbr.fill_owner();
            w.nbr.fill_readers(total);
        }
        w.nbr.builds = builds;
        w.dead = w.p.alive.iter().filter(|a| !**a).count();
        w.inbox = Vec::new();
        w.seen = Default::default();
        w
    }
}

impl<const D: usize> Particles<D> {
    /// `n` rows of zeros (filled by migration messages).
    pub(crate) fn resize_for_slab(&mut self, n: usize) {
        self.id.resize(n, 0);
        self.species.resize(n, 0);
        self.x.resize(n, Vect::zeros());
        self.v.resize(n, Vect::zeros());
        self.f.resize(n, Vect::zeros());
        self.tracer.resize(n, 0);
        self.binds.resize(n, 0);
        self.entry_time.resize(n, 0.0);
        self.entry_y.resize(n, 0.0);
        self.alive.resize(n, false);
        if let Some(b) = &mut self.bound {
            b.w.resize(n, Vect::zeros());
            b.beta.resize(n, Vect::zeros());
            b.zeta.resize(n, 0.0);
            b.rng
                .resize(n, CounterRng::new(0, StreamKind::ParticleTracer, 0));
            b.u_prev.resize(n, Vect::zeros());
            b.u_now.resize(n, Vect::zeros());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ductmix_core::comm::ThreadComm;
    use ductmix_core::rng::{CounterRng, StreamKind};

    /// A particle that migrates (`pack`, `unpack`) or stays (`keep`) at a
    /// build arrives with every column of the storage: the copy equals the
    /// original in every serialised field, bound tracers included. A column
    /// added to `Particles` or `BoundTracers` and forgotten in one of them
    /// fails here, instead of silently breaking runs over ranks.
    #[test]
    fn every_particle_column_migrates() {
        let faces = vec![[FaceKind::Periodic; 2]; 3];
        let cfg = WorldConfig::collisions_only([1e-3; 3], faces, 1e-5, 1e-11, 1e-7, None);
        let mut w = World::<3>::new(cfg).unwrap();
        w.p = Particles {
            bound: Some(BoundTracers::default()),
            ..Default::default()
        };
        let n = 7;
        for i in 0..n {
            let a = i as f64 + 1.0;
            let x = Vect::<3>::new(1e-4 * a, 2e-4 * a, 3e-4 * a);
            w.p.push(100 + i as u64, (i % 3) as u8, x, -x, 0.5 * a);
            w.p.f[i] = 3.0 * x;
            w.p.tracer[i] = 11 * i as u32;
            w.p.binds[i] = 2 + i as u32;
            w.p.entry_y[i] = 0.25 * a;
            w.p.alive[i] = i % 4 != 1;
            let b = w.p.bound.as_mut().unwrap();
            b.w[i] = 5.0 * x;
            b.beta[i] = 6.0 * x;
            b.u_prev[i] = 7.0 * x;
            b.u_now[i] = 8.0 * x;
            b.zeta[i] = 9.0 * a;
            b.rng[i] = CounterRng::new(3, StreamKind::ParticleTracer, i as u64);
            b.rng[i].set_position(i as u64 + 4);
        }
        let idx: Vec<usize> = (0..n).collect();
        let pos: Vec<u64> = (0..n as u64).collect();
        let cells: Vec<u32> = (0..n as u32).map(|c| 3 * c).collect();
        let fresh = || {
            let mut q = Particles::<3> {
                bound: Some(BoundTracers::default()),
                ..Default::default()
            };
            q.resize_for_slab(n);
            q
        };
        let json = |p: &Particles<3>| serde_json::to_value(p).unwrap();
        let (mut moved, mut moved_cells) = (fresh(), vec![0u32; n]);
        let m = w.pack(&idx, &pos, &cells);
        w.unpack(&m, 0, &mut moved, &mut moved_cells);
        assert_eq!(json(&moved), json(&w.p), "pack and unpack");
        assert_eq!(moved_cells, cells);
        let (mut kept, mut kept_cells) = (fresh(), vec![0u32; n]);
        w.keep(&idx, &pos, &cells, 0, &mut kept, &mut kept_cells);
        assert_eq!(json(&kept), json(&w.p), "keep");
        assert_eq!(kept_cells, cells);
    }

    /// The cuts follow the particles while the shares stay within
    /// `REBALANCE_ABOVE` of the mean, and are balanced anew beyond it.
    #[test]
    fn cuts_follow_the_particles_until_the_imbalance_exceeds_the_threshold() {
        let check = |b: &[usize], total: usize| {
            assert_eq!(b[0], 0);
            assert_eq!(*b.last().unwrap(), total);
            assert!(b.windows(2).all(|w| w[0] <= w[1]), "{b:?}");
            assert!(b[1..b.len() - 1].iter().all(|c| c % BLOCK == 0), "{b:?}");
        };
        // A periodic box after a build: the shares of the balanced cuts.
        let total = 300 * BLOCK + 17;
        let even = balanced_bounds(total, 3);
        let counts: Vec<[u64; 2]> = even.windows(2).map(|w| [(w[1] - w[0]) as u64, 0]).collect();
        let (b, re) = next_bounds(&counts);
        assert_eq!(
            (b.clone(), re),
            (even.clone(), false),
            "unchanged counts keep the cuts"
        );
        check(&b, total);
        // A channel: the reservoir on rank 0 (upstream, first in the order),
        // 1 % more box particles on rank 0 (entries), fewer on the last
        // (exits): rank 0 holds one block (1 % of the mean) more than the
        // balanced cuts' largest share. The cuts follow:
        // rank 0 keeps its reservoir and its box particles, rank 1 starts
        // after them.
        let share = 100 * BLOCK as u64;
        let blocks = |k: u64| k * BLOCK as u64;
        let counts = vec![
            [share + blocks(1), blocks(1)],
            [share, 0],
            [share - blocks(1), 0],
        ];
        let (b, re) = next_bounds(&counts);
        assert!(!re);
        assert_eq!(b[1], (1 + 101) * BLOCK);
        assert_eq!(b[2], (1 + 101 + 100) * BLOCK);
        check(&b, (1 + 101 + 100 + 99) * BLOCK);
        // Rounding: a cut falls on the nearest multiple of a block.
        let (b, _) = next_bounds(&[[share + 100, 0], [share - 100, 0]]);
        assert_eq!(b[1], 100 * BLOCK);
        let (b, _) = next_bounds(&[[share + 300, 0], [share - 300, 0]]);
        assert_eq!(b[1], 101 * BLOCK);
        // Beyond the threshold (rank 0 holds 3 % of the mean more than the
        // balanced cuts' largest share): the balanced cuts.
        let counts = vec![[share + 3 * BLOCK as u64, 0], [share - 3 * BLOCK as u64, 0]];
        let (b, re) = next_bounds(&counts);
        assert!(re);
        assert_eq!(b, balanced_bounds(200 * BLOCK, 2));
        // A run of a few blocks: the balanced cuts are a block apart from
        // equal shares; cuts that follow the particles to within a block of
        // them are kept.
        let (b, re) = next_bounds(&[[1500, 0], [1500, 0]]);
        assert_eq!((b, re), (vec![0, 3 * BLOCK, 3000], false));
        // Nothing to hold: empty shares, no rebalance.
        let (b, re) = next_bounds(&[[0, 0], [0, 0], [0, 0]]);
        assert_eq!((b, re), (vec![0, 0, 0, 0], false));
    }

    /// The positions of the distributed sort equal those of one global
    /// stable sort by cell (rank order, then storage order within a rank),
    /// for slabs that overlap their neighbours, wrap round a periodic face
    /// (a rank holding the first and the last layers), hold dead particles,
    /// hold nothing, or hold stray particles far from their slab.
    #[test]
    fn distributed_positions_are_those_of_one_global_stable_sort() {
        let (layers, per_layer) = (40usize, 7usize);
        for (ranks, seed) in [(2usize, 1u64), (3, 2), (4, 3), (5, 4)] {
            let mut rng = CounterRng::new(seed, StreamKind::Test, 0);
            // Rank q's particles: mostly in its band of layers (ragged edges
            // overlapping the neighbours), the last rank's partly wrapped
            // onto the first layers, a few strays anywhere, some dead; the
            // third rank of four holds nothing.
            let cells: Vec<Vec<u32>> = (0..ranks)
                .map(|q| {
                    if ranks == 4 && q == 2 {
                        return Vec::new();
                    }
                    let band = layers / ranks;
                    (0..60)
                        .map(|_| {
                            let u = rng.uniform();
                            if u < 0.05 {
                                return u32::MAX;
                            }
                            let layer = if u < 0.1 {
                                (rng.uniform() * layers as f64) as usize
                            } else {
                                let l = q as f64 * band as f64 - 1.0
                                    + rng.uniform() * (band as f64 + 2.0);
                                (l.floor() as isize).rem_euclid(layers as isize) as usize
                            };
                            (layer * per_layer + (rng.uniform() * per_layer as f64) as usize) as u32
                        })
                        .collect()
                })
                .collect();
            // The reference: every live particle keyed by (cell, rank, index).
            let mut keys: Vec<(u32, usize, usize)> = Vec::new();
            for (q, cs) in cells.iter().enumerate() {
                for (i, &c) in cs.iter().enumerate() {
                    if c != u32::MAX {
                        keys.push((c, q, i));
                    }
                }
            }
            keys.sort();
            let mut want: Vec<Vec<u64>> = cells.iter().map(|c| vec![u64::MAX; c.len()]).collect();
            for (p, &(_, q, i)) in keys.iter().enumerate() {
                want[q][i] = p as u64;
            }
            let got: Vec<Vec<u64>> = std::thread::scope(|s| {
                let hs: Vec<_> = ThreadComm::group(ranks)
                    .into_iter()
                    .zip(&cells)
                    .map(|(comm, cs)| {
                        s.spawn(move || global_positions(&comm, cs, per_layer, layers))
                    })
                    .collect();
                hs.into_iter().map(|h| h.join().expect("rank")).collect()
            });
            assert_eq!(got, want, "{ranks} ranks");
        }
    }

    /// The search starts are right wherever the search reads: own layers,
    /// one on each side, and across a periodic face.
    #[test]
    fn search_starts_are_right_on_the_layers_that_are_read() {
        let (layers, per_layer) = (12usize, 5usize);
        let ncells = layers * per_layer;
        for (own, periodic) in [((0usize, 3usize), true), ((4, 7), false), ((9, 11), true)] {
            let own_cells: Vec<u32> = (own.0 * per_layer..(own.1 + 1) * per_layer)
                .step_by(2)
                .map(|c| c as u32)
                .collect();
            let read = read_layers(&own_cells, per_layer, layers, periodic);
            // Ghosts on the next layer and on the periodic neighbours.
            let mut all = own_cells.clone();
            let next = (own.1 + 1) % layers;
            all.extend((0..3).map(|k| (next * per_layer + k) as u32));
            if periodic && own.0 == 0 {
                all.push(((layers - 1) * per_layer + 1) as u32);
            }
            all.sort();
            let cs = search_starts(all.iter().copied(), ncells, per_layer, read.clone());
            for range in &read {
                for c in range.start * per_layer..=range.end * per_layer {
                    let want = all.iter().filter(|&&x| (x as usize) < c).count() as u32;
                    assert_eq!(cs[c], want, "cell {c} (own layers {own:?})");
                }
            }
            assert_eq!(cs[ncells] as usize, all.len());
            let lf = own.0;
            assert!(read.iter().any(|r| r.contains(&lf.saturating_sub(1))));
            assert!(
                read.iter()
                    .any(|r| r.contains(&((own.1 + 1).min(layers - 1))))
            );
        }
    }
}
