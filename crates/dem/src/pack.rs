//! Non-overlapping packings of equal particles: random sequential addition
//! (RSA) below its jamming limit, a jittered simple lattice above it, and a
//! close-packed lattice (triangular in 2D, face-centred cubic in 3D) where
//! the simple one cannot hold the particles.
//!
//! RSA jams at ρv ≈ 0.547 (disks) and 0.384 (spheres) (docs/MODEL.md §2); the
//! paper's ρv up to 0.6 (2D) and 0.5 (3D) therefore use a lattice whose sites
//! are jittered by as much as the spacing allows without contact. The
//! simple lattice holds at most π/4 ≈ 0.785 (square) and π/6 ≈ 0.524
//! (cubic); the close-packed one π/(2√3) ≈ 0.907 and π/(3√2) ≈ 0.740, above
//! random close packing (0.84, 0.64), the largest ρv a scene accepts.
//! Existing packings are unchanged: the close-packed lattice is used only
//! where the simple one fails.

use ductmix_core::rng::CounterRng;
use ductmix_core::space::{Vect, rsa_jamming};
use rayon::prelude::*;

/// The region to fill: [lo, hi] per axis; centres keep a distance r from
/// every non-periodic bound.
#[derive(Debug, Clone, Copy)]
pub struct Region<const D: usize> {
    pub lo: [f64; D],
    pub hi: [f64; D],
    pub periodic: [bool; D],
}

/// Fraction of the RSA jamming limit above which the lattice is used.
pub const RSA_FRACTION: f64 = 0.85;

/// Place `n` particles of radius `r` without overlap. `volume_fraction` tells
/// which method is used. Deterministic for a given stream.
pub fn pack<const D: usize>(
    region: &Region<D>,
    r: f64,
    n: usize,
    volume_fraction: f64,
    rng: &mut CounterRng,
) -> Result<Vec<Vect<D>>, String> {
    if n == 0 {
        return Ok(Vec::new());
    }
    if volume_fraction < RSA_FRACTION * rsa_jamming(D) {
        if let Some(p) = rsa(region, r, n, rng) {
            return Ok(p);
        }
    }
    lattice(region, r, n, rng).or_else(|simple| {
        close_packed(region, r, n, rng).map_err(|close| format!("{simple}; {close}"))
    })
}

/// The close-packed lattice: the sites of a grid with spacings c_k whose
/// indices sum to an even number (a checkerboard). With c_y = √3 c_x in 2D
/// it is the triangular lattice (nearest distance 2 c_x), with equal c_k in
/// 3D the face-centred cubic one (nearest distance √2 c). A periodic axis
/// takes an even number of sites so that the parity holds across the wrap.
/// `n` of the sites are chosen at random and jittered within the gap.
fn close_packed<const D: usize>(
    region: &Region<D>,
    r: f64,
    n: usize,
    rng: &mut CounterRng,
) -> Result<Vec<Vect<D>>, String> {
    let (m, c, _, dmin) = close_sites(region, r, n)?;
    let sites: Vec<usize> = (0..m.iter().product())
        .filter(|&q| parity(q, &m) == 0)
        .collect();
    // `sites` is increasing, so the chosen indices map to sites in order.
    let chosen: Vec<usize> = choose(sites.len(), n, rng)
        .into_iter()
        .map(|i| sites[i])
        .collect();
    let jit = 0.5 * (dmin - 2.0 * r) / (D as f64).sqrt() * 0.999;
    let mut pts = Vec::with_capacity(n);
    for q in chosen {
        let mut rem = q;
        let mut x = Vect::<D>::zeros();
        for k in 0..D {
            let i = rem % m[k];
            rem /= m[k];
            let (a0, wk) = span(region, r, k);
            let centre = if m[k] == 1 && !region.periodic[k] {
                a0 + 0.5 * wk
            } else {
                a0 + c[k] * i as f64
            };
            x[k] = centre + jit * (2.0 * rng.uniform() - 1.0);
            if !region.periodic[k] {
                x[k] = x[k].clamp(a0, a0 + wk);
            }
        }
        pts.push(x);
    }
    Ok(pts)
}

/// The close-packed lattice's sites per axis, spacings, number of sites and
/// nearest distance for `n` particles.
#[allow(clippy::type_complexity)]
fn close_sites<const D: usize>(
    region: &Region<D>,
    r: f64,
    n: usize,
) -> Result<([usize; D], [f64; D], usize, f64), String> {
    // Nominal spacing ratios and the smallest scale s without contact.
    let ratio: [f64; D] = std::array::from_fn(|k| if D == 2 && k == 1 { 3f64.sqrt() } else { 1.0 });
    let s_min = if D == 2 { r } else { 2f64.sqrt() * r };
    let sites_of = |s: f64| -> ([usize; D], [f64; D]) {
        let mut m = [0usize; D];
        let mut c = [0.0; D];
        for k in 0..D {
            let (_, wk) = span(region, r, k);
            let ck = s * ratio[k];
            if region.periodic[k] {
                // An even number of sites, spacing ≥ c_k.
                let mk = (((wk / ck) * (1.0 + 1e-9)).floor() as usize / 2 * 2).max(2);
                m[k] = mk;
                c[k] = wk / mk as f64;
            } else {
                let mk = ((wk / ck) * (1.0 + 1e-9)).floor() as usize + 1;
                m[k] = mk;
                c[k] = if mk > 1 {
                    wk / (mk - 1) as f64
                } else {
                    f64::INFINITY
                };
            }
        }
        (m, c)
    };
    let count = |m: &[usize; D]| -> usize {
        let total: usize = m.iter().product();
        (0..total).filter(|&q| parity(q, m) == 0).count()
    };
    let mut s = {
        let vol: f64 = (0..D).map(|k| span(region, r, k).1.max(2.0 * r)).product();
        let cell: f64 = ratio.iter().product();
        (2.0 * vol / (n as f64 * cell)).powf(1.0 / D as f64)
    };
    let (m, c) = loop {
        let (m, c) = sites_of(s);
        if count(&m) >= n {
            break (m, c);
        }
        if s == s_min {
            return Err(format!(
                "nor in a close-packed lattice: {n} particles of radius {r:e} m need more room than this region's {} sites",
                count(&m)
            ));
        }
        s = (s * 0.995).max(s_min);
    };
    // The nearest distance: 2 c_k along an axis, √(c_a² + c_b²) across two.
    let mut dmin = f64::INFINITY;
    for a in 0..D {
        dmin = dmin.min(2.0 * c[a]);
        for b in a + 1..D {
            dmin = dmin.min((c[a] * c[a] + c[b] * c[b]).sqrt());
        }
    }
    if dmin < 2.0 * r * (1.0 - 1e-12) {
        return Err(format!(
            "cannot place {n} particles without overlap: close-packed spacing {dmin:e} m < 2r"
        ));
    }
    let total = count(&m);
    Ok((m, c, total, dmin))
}

/// `n` of the indices 0..total drawn without replacement (a partial
/// Fisher-Yates shuffle), in increasing order.
fn choose(total: usize, n: usize, rng: &mut CounterRng) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..total).collect();
    for i in 0..n {
        let j = i + rng.below((total - i) as u64) as usize;
        idx.swap(i, j);
    }
    let mut chosen = idx[..n].to_vec();
    chosen.sort_unstable();
    chosen
}

/// The parity of the index sum of grid site `q` (axis 0 fastest).
fn parity<const D: usize>(mut q: usize, m: &[usize; D]) -> usize {
    let mut sum = 0;
    for &mk in m {
        sum += q % mk;
        q /= mk;
    }
    sum % 2
}

fn span<const D: usize>(region: &Region<D>, r: f64, k: usize) -> (f64, f64) {
    if region.periodic[k] {
        (region.lo[k], region.hi[k] - region.lo[k])
    } else {
        (region.lo[k] + r, region.hi[k] - region.lo[k] - 2.0 * r)
    }
}

fn rsa<const D: usize>(
    region: &Region<D>,
    r: f64,
    n: usize,
    rng: &mut CounterRng,
) -> Option<Vec<Vect<D>>> {
    let d = 2.0 * r;
    let mut ncell = [1usize; D];
    let mut cs = [0.0; D];
    for k in 0..D {
        let l = region.hi[k] - region.lo[k];
        ncell[k] = ((l / d).floor().min(1e9) as usize).max(1);
    }
    // Cells at least 2r wide and at most four per particle: a large dilute
    // region gets wider cells, not more (the same points are accepted; a
    // wider cell only tests more of them).
    let cap = 4 * n + 1024;
    while ncell
        .iter()
        .try_fold(1usize, |a, &c| a.checked_mul(c))
        .is_none_or(|t| t > cap)
    {
        let k = (0..D).max_by_key(|&k| ncell[k]).unwrap_or(0);
        ncell[k] = (ncell[k] / 2).max(1);
    }
    let mut total = 1usize;
    for k in 0..D {
        cs[k] = (region.hi[k] - region.lo[k]) / ncell[k] as f64;
        total *= ncell[k];
    }
    let mut head: Vec<Vec<u32>> = vec![Vec::new(); total];
    let mut pts: Vec<Vect<D>> = Vec::with_capacity(n);
    let cell_of = |x: &Vect<D>| -> [usize; D] {
        let mut c = [0; D];
        for k in 0..D {
            c[k] = (((x[k] - region.lo[k]) / cs[k]) as usize).min(ncell[k] - 1);
        }
        c
    };
    let flat = |c: &[usize; D]| -> usize {
        let mut f = 0;
        for k in (0..D).rev() {
            f = f * ncell[k] + c[k];
        }
        f
    };
    let mut tries = 0usize;
    while pts.len() < n {
        tries += 1;
        if tries > 200 * n + 1000 {
            return None;
        }
        let mut x = Vect::<D>::zeros();
        for k in 0..D {
            let (a, w) = span(region, r, k);
            if w < 0.0 {
                return None;
            }
            x[k] = a + w * rng.uniform();
        }
        let c = cell_of(&x);
        let mut ok = true;
        let mut off = [0i64; D];
        let combos = 3usize.pow(D as u32);
        'outer: for m in 0..combos {
            let mut mm = m;
            let mut cc = [0usize; D];
            for k in 0..D {
                off[k] = (mm % 3) as i64 - 1;
                mm /= 3;
                let j = c[k] as i64 + off[k];
                let nk = ncell[k] as i64;
                if region.periodic[k] {
                    cc[k] = j.rem_euclid(nk) as usize;
                } else if j < 0 || j >= nk {
                    continue 'outer;
                } else {
                    cc[k] = j as usize;
                }
            }
            for &q in &head[flat(&cc)] {
                let mut dd = x - pts[q as usize];
                for k in 0..D {
                    if region.periodic[k] {
                        let l = region.hi[k] - region.lo[k];
                        dd[k] -= l * (dd[k] / l).round();
                    }
                }
                if dd.norm_squared() < d * d {
                    ok = false;
                    break 'outer;
                }
            }
        }
        if ok {
            head[flat(&c)].push(pts.len() as u32);
            pts.push(x);
        }
    }
    Some(pts)
}

/// How `pack` fills a region with `n` particles, in words: the method, and
/// for a lattice the share of its sites taken and the largest jitter of a
/// centre about its site (a lattice with little room is a crystal).
pub fn describe_packing<const D: usize>(
    region: &Region<D>,
    r: f64,
    n: usize,
    volume_fraction: f64,
) -> String {
    if n == 0 {
        return "empty".into();
    }
    if volume_fraction < RSA_FRACTION * rsa_jamming(D) {
        return "random sequential addition".into();
    }
    // The largest jitter per axis: the simple lattice's from each axis's
    // spacing (as `lattice` draws it), the close-packed one's from the
    // nearest distance (as `close_packed` draws it).
    let (name, sites, jitter): (&str, usize, Vec<f64>) = match simple_sites(region, r, n) {
        Ok((m, spacing)) => (
            if D == 2 {
                "a square lattice"
            } else {
                "a simple cubic lattice"
            },
            m.iter().product::<usize>(),
            spacing
                .iter()
                .map(|a| (0.5 * (a - 2.0 * r) / (D as f64).sqrt() * 0.999 / r).max(0.0))
                .collect(),
        ),
        Err(_) => match close_sites(region, r, n) {
            Ok((_, _, count, dmin)) => (
                if D == 2 {
                    "a triangular lattice"
                } else {
                    "a face-centred cubic lattice"
                },
                count,
                vec![(0.5 * (dmin - 2.0 * r) / (D as f64).sqrt() * 0.999 / r).max(0.0); D],
            ),
            Err(e) => return format!("none: {e}"),
        },
    };
    let axes = ["x", "y", "z"];
    let per_axis: Vec<String> = jitter
        .iter()
        .enumerate()
        .map(|(k, j)| format!("±{j:.3} r in {}", axes[k]))
        .collect();
    format!(
        "{name} ({:.0} % of its {sites} sites taken, each centre within {} of its site{})",
        100.0 * n as f64 / sites as f64,
        per_axis.join(", "),
        if jitter.iter().all(|j| *j < 0.1) {
            ": a crystal"
        } else {
            ""
        }
    )
}

/// The simple lattice's sites per axis and spacings for `n` particles.
fn simple_sites<const D: usize>(
    region: &Region<D>,
    r: f64,
    n: usize,
) -> Result<([usize; D], [f64; D]), String> {
    // Simple lattice with spacing a ≥ 2r: sites per axis m_k, Π m_k ≥ n.
    let mut w = [0.0; D];
    for k in 0..D {
        let (_, wk) = span(region, r, k);
        w[k] = if region.periodic[k] { wk } else { wk + 2.0 * r };
    }
    let vol: f64 = w.iter().product();
    let mut a = (vol / n as f64).powf(1.0 / D as f64);
    let mut m = [0usize; D];
    loop {
        let mut count = 1usize;
        for k in 0..D {
            // (1e-9: w/a of an exact fit, e.g. 3e-4/2e-5, must not floor to 14.)
            m[k] = ((w[k] / a * (1.0 + 1e-9)).floor() as usize).max(1);
            count *= m[k];
        }
        if count >= n {
            break;
        }
        if a == 2.0 * r {
            return Err(format!(
                "cannot place {n} particles of radius {r:e} m without overlap in this region (lattice spacing would fall below 2r)"
            ));
        }
        a = (a * 0.995).max(2.0 * r);
    }
    let mut spacing = [0.0; D];
    for k in 0..D {
        spacing[k] = w[k] / m[k] as f64;
        if spacing[k] < 2.0 * r * (1.0 - 1e-12) {
            return Err(format!(
                "cannot place {n} particles without overlap: lattice spacing {:e} m < 2r",
                spacing[k]
            ));
        }
    }
    Ok((m, spacing))
}

fn lattice<const D: usize>(
    region: &Region<D>,
    r: f64,
    n: usize,
    rng: &mut CounterRng,
) -> Result<Vec<Vect<D>>, String> {
    let (m, spacing) = simple_sites(region, r, n)?;
    let total: usize = m.iter().product();
    // Choose n of the sites by a partial Fisher-Yates shuffle, in site order.
    let chosen = choose(total, n, rng);
    let mut pts = Vec::with_capacity(n);
    for s in chosen {
        let mut rem = s;
        let mut x = Vect::<D>::zeros();
        for k in 0..D {
            let i = rem % m[k];
            rem /= m[k];
            let jit = 0.5 * (spacing[k] - 2.0 * r) / (D as f64).sqrt() * 0.999;
            let centre = if region.periodic[k] {
                region.lo[k] + (i as f64 + 0.5) * spacing[k]
            } else {
                // Sites from lo + r to hi − r.
                let (a0, wk) = span(region, r, k);
                if m[k] == 1 {
                    a0 + 0.5 * wk
                } else {
                    a0 + wk * i as f64 / (m[k] - 1) as f64
                }
            };
            x[k] = centre + jit * (2.0 * rng.uniform() - 1.0);
            if !region.periodic[k] {
                let (a0, wk) = span(region, r, k);
                x[k] = x[k].clamp(a0, a0 + wk);
            }
        }
        pts.push(x);
    }
    Ok(pts)
}

/// Residual overlap a compressed packing may keep, in units of the
/// smallest radius: its contact force is k × 1e-6 r, far below any drag or
/// contact force of a run (at the paper's k = 1 N/m and r = 10 µm, 1e-11 N).
pub const PACKING_OVERLAP_TOLERANCE: f64 = 1e-6;

/// The most relaxation iterations a compressed packing may take (each is
/// one pass over the particles' neighbours).
const RELAX_ITERATIONS: usize = 200_000;

/// Relaxation iterations over which the largest overlap must fall by 0.1 %,
/// or the packing is taken as jammed (a jammed packing settles to fixed
/// overlaps; one below jamming may creep for a while, then loses them).
const STALL_ITERATIONS: usize = 10_000;

/// Place particles of the given radii (a size spread) without overlap, to
/// within `PACKING_OVERLAP_TOLERANCE` of the smallest radius: random
/// sequential addition below its jamming limit (the largest particles
/// first), above it a compressed random packing: random centres whose
/// overlaps relax to zero by FIRE minimisation (Bitzek et al., 2006) of the
/// harmonic overlap energy Σ ½ (r_i + r_j − d)², with each centre kept r_i
/// from the non-periodic bounds. Below the spread's jamming point (ρv ≈
/// 0.84-0.85 for disks with s = 0.2-0.3) the energy reaches zero; at or
/// above it the error says how far the overlaps stayed. Deterministic for a
/// given stream (one thread, a fixed order).
pub fn pack_sized<const D: usize>(
    region: &Region<D>,
    radii: &[f64],
    volume_fraction: f64,
    rng: &mut CounterRng,
) -> Result<Vec<Vect<D>>, String> {
    let n = radii.len();
    if n == 0 {
        return Ok(Vec::new());
    }
    let r_max = radii.iter().cloned().fold(0.0, f64::max);
    let r_min = radii.iter().cloned().fold(f64::INFINITY, f64::min);
    for k in 0..D {
        if !region.periodic[k] && region.hi[k] - region.lo[k] < 2.0 * r_max {
            return Err(format!(
                "the region is {:e} m wide along axis {k}, narrower than the largest particle ({:e} m across)",
                region.hi[k] - region.lo[k],
                2.0 * r_max
            ));
        }
    }
    let grid = SizedGrid::new(region, r_max, n);
    // Random sequential addition, the largest first.
    if volume_fraction < RSA_FRACTION * rsa_jamming(D) {
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| radii[b].total_cmp(&radii[a]).then(a.cmp(&b)));
        let mut pts = vec![Vect::<D>::zeros(); n];
        let mut placed: Vec<usize> = Vec::with_capacity(n);
        let mut cells: Vec<Vec<u32>> = vec![Vec::new(); grid.total];
        let mut tries = 0usize;
        'next: for &i in &order {
            loop {
                tries += 1;
                if tries > 200 * n + 1000 {
                    break 'next;
                }
                let mut x = Vect::<D>::zeros();
                for k in 0..D {
                    let (a, w) = span(region, radii[i], k);
                    x[k] = a + w * rng.uniform();
                }
                let c = grid.cell(&x);
                let mut free = true;
                grid.around(c, |q| {
                    for &j in &cells[q] {
                        let j = j as usize;
                        let d = grid.separation(&x, &pts[j]);
                        free &= d.norm_squared() >= (radii[i] + radii[j]).powi(2);
                    }
                });
                if free {
                    pts[i] = x;
                    cells[grid.flat(c)].push(i as u32);
                    placed.push(i);
                    continue 'next;
                }
            }
        }
        if placed.len() == n {
            return Ok(pts);
        }
    }
    // A compressed random packing: uniform centres at a lower density
    // (radii scaled down), relaxed, then compressed in small steps of ρv
    // (radii grown), relaxed after each: a slow compression jams later than
    // one quench from the final density.
    // Jamming is a matter of chance near the jamming point (more so in a
    // small region between walls): new random centres, alternately
    // compressed and quenched at once, before giving up.
    let (mut start, mut phi, mut worst) = (0.0, 0.0, f64::INFINITY);
    for attempt in 0..PACKING_ATTEMPTS {
        let mut x: Vec<Vect<D>> = (0..n)
            .map(|i| {
                let mut p = Vect::<D>::zeros();
                for k in 0..D {
                    let (a, w) = span(region, radii[i], k);
                    p[k] = a + w * rng.uniform();
                }
                p
            })
            .collect();
        start = if attempt % 2 == 0 {
            COMPRESSION_START[D - 2].min(volume_fraction)
        } else {
            volume_fraction
        };
        phi = start;
        loop {
            let last = phi >= volume_fraction;
            let scale = (phi / volume_fraction).powf(1.0 / D as f64);
            let scaled: Vec<f64> = radii.iter().map(|r| r * scale).collect();
            let tol = if last {
                PACKING_OVERLAP_TOLERANCE
            } else {
                COMPRESSION_TOLERANCE
            } * r_min;
            let converged;
            (converged, worst) = relax(region, &grid, &mut x, &scaled, tol);
            if last && converged {
                // Within the bounds exactly (a move of at most the tolerance).
                for (xi, &ri) in x.iter_mut().zip(radii) {
                    for k in 0..D {
                        if !region.periodic[k] {
                            let (a, w) = span(region, ri, k);
                            xi[k] = xi[k].clamp(a, a + w);
                        }
                    }
                }
                return Ok(x);
            }
            if last || !converged {
                break;
            }
            phi = (phi + COMPRESSION_STEP).min(volume_fraction);
        }
    }
    Err(format!(
        "cannot pack {n} particles of radii {r_min:e}-{r_max:e} m at ρv = {volume_fraction} in {PACKING_ATTEMPTS} attempts: in the last (from ρv = {start}) the relaxation stalled at ρv = {phi:.3} with the largest overlap still {:.2e} of the smallest radius (the tolerance is {PACKING_OVERLAP_TOLERANCE:e}): ρv is at or above this spread's jamming point; lower particles.volume_fraction or widen particles.size_spread",
        worst / r_min
    ))
}

/// Random starts a compressed packing tries before it gives up.
const PACKING_ATTEMPTS: usize = 4;

/// The volume fraction a compressed packing starts from (disks, spheres):
/// well below jamming, where the relaxation is quick.
const COMPRESSION_START: [f64; 2] = [0.7, 0.5];

/// The step of ρv between two relaxations of a compressed packing.
const COMPRESSION_STEP: f64 = 0.005;

/// The overlap an intermediate stage of the compression relaxes to, in
/// units of the smallest radius.
const COMPRESSION_TOLERANCE: f64 = 1e-3;

/// FIRE minimisation (Bitzek et al., 2006) of the overlap energy of the
/// particles `x` with `radii` (unit masses; forces are overlaps [m], the
/// time unit makes a spring's period 2π), until the largest overlap is at
/// most `tol` [m] or the relaxation stalls; returns whether it converged and
/// the largest overlap [m].
fn relax<const D: usize>(
    region: &Region<D>,
    grid: &SizedGrid<D>,
    x: &mut [Vect<D>],
    radii: &[f64],
    tol: f64,
) -> (bool, f64) {
    let n = x.len();
    let mut v = vec![Vect::<D>::zeros(); n];
    let mut f = vec![Vect::<D>::zeros(); n];
    let (alpha0, f_inc, f_dec, f_alpha, n_min) = (0.1, 1.1, 0.5, 0.99, 5);
    // Stable below 2/√λ_max, λ_max ≈ 2z ≈ 12-24 (z neighbours).
    let (mut dt, dt_max) = (0.05, 0.3);
    let mut alpha = alpha0;
    let mut since_negative = 0;
    let mut worst = f64::INFINITY;
    // The largest overlap at the last checkpoint.
    let mut checkpoint = f64::INFINITY;
    for it in 0..RELAX_ITERATIONS {
        worst = grid.overlap_forces(region, x, radii, &mut f);
        if worst <= tol {
            return (true, worst);
        }
        if it % STALL_ITERATIONS == STALL_ITERATIONS - 1 {
            if worst > 0.999 * checkpoint {
                break;
            }
            checkpoint = worst;
        }
        // Semi-implicit Euler with FIRE's velocity mixing.
        let mut power = 0.0;
        let (mut vv, mut ff) = (0.0, 0.0);
        for i in 0..n {
            v[i] += dt * f[i];
            power += v[i].dot(&f[i]);
            vv += v[i].norm_squared();
            ff += f[i].norm_squared();
        }
        let scale = if ff > 0.0 { (vv / ff).sqrt() } else { 0.0 };
        for i in 0..n {
            v[i] = (1.0 - alpha) * v[i] + alpha * scale * f[i];
        }
        if power > 0.0 {
            since_negative += 1;
            if since_negative > n_min {
                dt = (dt * f_inc).min(dt_max);
                alpha *= f_alpha;
            }
        } else {
            since_negative = 0;
            dt *= f_dec;
            alpha = alpha0;
            for vi in &mut v {
                *vi = Vect::<D>::zeros();
            }
        }
        for i in 0..n {
            x[i] += dt * v[i];
            for k in 0..D {
                if region.periodic[k] {
                    let (a, w) = span(region, radii[i], k);
                    x[i][k] = a + (x[i][k] - a).rem_euclid(w);
                }
            }
        }
    }
    (false, worst)
}

/// The cells of a sized packing: at least 2 r_max wide, at most a few per
/// particle.
struct SizedGrid<const D: usize> {
    lo: [f64; D],
    len: [f64; D],
    periodic: [bool; D],
    n: [usize; D],
    width: [f64; D],
    total: usize,
}

impl<const D: usize> SizedGrid<D> {
    fn new(region: &Region<D>, r_max: f64, particles: usize) -> Self {
        let mut n = [1usize; D];
        let mut width = [0.0; D];
        let len: [f64; D] = std::array::from_fn(|k| region.hi[k] - region.lo[k]);
        for k in 0..D {
            n[k] = ((len[k] / (2.0 * r_max)).floor().min(1e9) as usize).max(1);
        }
        let cap = 4 * particles + 1024;
        while n
            .iter()
            .try_fold(1usize, |a, &c| a.checked_mul(c))
            .is_none_or(|t| t > cap)
        {
            let k = (0..D).max_by_key(|&k| n[k]).unwrap_or(0);
            n[k] = (n[k] / 2).max(1);
        }
        for k in 0..D {
            width[k] = len[k] / n[k] as f64;
        }
        Self {
            lo: region.lo,
            len,
            periodic: region.periodic,
            n,
            width,
            total: n.iter().product(),
        }
    }
    fn cell(&self, x: &Vect<D>) -> [usize; D] {
        std::array::from_fn(|k| {
            (((x[k] - self.lo[k]) / self.width[k]).max(0.0) as usize).min(self.n[k] - 1)
        })
    }
    fn flat(&self, c: [usize; D]) -> usize {
        let mut f = 0;
        for k in (0..D).rev() {
            f = f * self.n[k] + c[k];
        }
        f
    }
    /// Calls `visit` with each distinct cell next to `c` (and `c`).
    fn around(&self, c: [usize; D], mut visit: impl FnMut(usize)) {
        let mut seen = [usize::MAX; 27];
        let mut count = 0;
        'cells: for m in 0..3usize.pow(D as u32) {
            let mut mm = m;
            let mut cc = [0usize; D];
            for k in 0..D {
                let j = c[k] as i64 + (mm % 3) as i64 - 1;
                mm /= 3;
                let nk = self.n[k] as i64;
                if self.periodic[k] {
                    cc[k] = j.rem_euclid(nk) as usize;
                } else if j < 0 || j >= nk {
                    continue 'cells;
                } else {
                    cc[k] = j as usize;
                }
            }
            let q = self.flat(cc);
            if seen[..count].contains(&q) {
                continue;
            }
            seen[count] = q;
            count += 1;
            visit(q);
        }
    }
    /// x − y with the nearest periodic image.
    fn separation(&self, x: &Vect<D>, y: &Vect<D>) -> Vect<D> {
        let mut d = x - y;
        for k in 0..D {
            if self.periodic[k] {
                d[k] -= self.len[k] * (d[k] / self.len[k]).round();
            }
        }
        d
    }
    /// The overlap forces (r_i + r_j − d) n on every particle, in a fixed
    /// order; returns the largest overlap [m].
    fn overlap_forces(
        &self,
        region: &Region<D>,
        x: &[Vect<D>],
        radii: &[f64],
        f: &mut [Vect<D>],
    ) -> f64 {
        let mut start = vec![0u32; self.total + 1];
        let cells: Vec<usize> = x.iter().map(|p| self.flat(self.cell(p))).collect();
        for &c in &cells {
            start[c + 1] += 1;
        }
        for c in 0..self.total {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut members = vec![0u32; x.len()];
        for (i, &c) in cells.iter().enumerate() {
            members[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        // Each particle's force on its own (in parallel, the same sums in
        // the same order whatever the threads).
        let worst = f
            .par_iter_mut()
            .enumerate()
            .map(|(i, fo)| {
                let mut worst: f64 = 0.0;
                let c = self.cell(&x[i]);
                let mut fi = Vect::<D>::zeros();
                self.around(c, |q| {
                    for &j in &members[start[q] as usize..start[q + 1] as usize] {
                        let j = j as usize;
                        if j == i {
                            continue;
                        }
                        let d = self.separation(&x[i], &x[j]);
                        let sigma = radii[i] + radii[j];
                        let rr = d.norm_squared();
                        if rr < sigma * sigma {
                            let dist = rr.sqrt();
                            let delta = sigma - dist;
                            worst = worst.max(delta);
                            fi += delta / dist.max(1e-300) * d;
                        }
                    }
                });
                // The non-periodic bounds push like a particle would.
                for k in 0..D {
                    if self.periodic[k] {
                        continue;
                    }
                    let below = region.lo[k] + radii[i] - x[i][k];
                    if below > 0.0 {
                        worst = worst.max(below);
                        fi[k] += below;
                    }
                    let above = x[i][k] - (region.hi[k] - radii[i]);
                    if above > 0.0 {
                        worst = worst.max(above);
                        fi[k] -= above;
                    }
                }
                *fo = fi;
                worst
            })
            .reduce(|| 0.0, f64::max);
        worst
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ductmix_core::rng::StreamKind;

    fn min_gap<const D: usize>(p: &[Vect<D>], region: &Region<D>) -> f64 {
        let mut g = f64::MAX;
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let mut d = p[i] - p[j];
                for k in 0..D {
                    if region.periodic[k] {
                        let l = region.hi[k] - region.lo[k];
                        d[k] -= l * (d[k] / l).round();
                    }
                }
                g = g.min(d.norm());
            }
        }
        g
    }

    /// The deepest overlap of a sized packing over the smallest radius, and
    /// whether every centre keeps its own radius from the walls.
    fn sized_overlap<const D: usize>(
        p: &[Vect<D>],
        radii: &[f64],
        region: &Region<D>,
    ) -> (f64, bool) {
        let mut worst: f64 = 0.0;
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let mut d = p[i] - p[j];
                for k in 0..D {
                    if region.periodic[k] {
                        let l = region.hi[k] - region.lo[k];
                        d[k] -= l * (d[k] / l).round();
                    }
                }
                worst = worst.max(radii[i] + radii[j] - d.norm());
            }
        }
        let inside = p.iter().zip(radii).all(|(x, &r)| {
            (0..D).all(|k| {
                region.periodic[k]
                    || (x[k] >= region.lo[k] + r * (1.0 - 1e-12)
                        && x[k] <= region.hi[k] - r * (1.0 - 1e-12))
            })
        });
        let r_min = radii.iter().cloned().fold(f64::INFINITY, f64::min);
        (worst / r_min, inside)
    }

    /// A size spread packs without overlap (to the stated tolerance) inside
    /// the walls, by random sequential addition when dilute and by the
    /// compressed random packing up to ρv = 0.83 for disks (above the
    /// triangular lattice's reach for these radii, just below random close
    /// packing) and 0.58 for spheres; the volume fraction is the one asked
    /// for; far above jamming the error says so.
    #[test]
    fn a_size_spread_packs_up_to_random_close_packing() {
        let r = 1e-5;
        let spread = |n: usize, s: f64, seed: u64| -> Vec<f64> {
            let mut rng = CounterRng::new(seed, StreamKind::Test, 7);
            (0..n)
                .map(|_| r * (1.0 + s * (2.0 * rng.uniform() - 1.0)))
                .collect()
        };
        let region = Region::<2> {
            lo: [0.0, 0.0],
            hi: [4e-4, 3e-4],
            periodic: [true, false],
        };
        let area = 4e-4 * 3e-4;
        for (phi, s) in [(0.3, 0.2), (0.7, 0.2), (0.83, 0.3)] {
            // n from the mean area ⟨π r_i²⟩ = π r² (1 + s²/3).
            let n = (phi * area / (std::f64::consts::PI * r * r * (1.0 + s * s / 3.0))).round()
                as usize;
            let radii = spread(n, s, 1);
            let mut rng = CounterRng::new(1, StreamKind::Test, 0);
            let p = pack_sized(&region, &radii, phi, &mut rng).unwrap();
            let (worst, inside) = sized_overlap(&p, &radii, &region);
            assert!(
                worst <= 3.0 * PACKING_OVERLAP_TOLERANCE,
                "φ = {phi}: overlap {worst:e} r_min"
            );
            assert!(
                inside,
                "φ = {phi}: a centre is closer to a wall than its radius"
            );
            let got: f64 = radii
                .iter()
                .map(|r| std::f64::consts::PI * r * r)
                .sum::<f64>()
                / area;
            assert!((got / phi - 1.0).abs() < 0.03, "φ = {phi}: packed {got}");
        }
        let region3 = Region::<3> {
            lo: [0.0; 3],
            hi: [1.5e-4, 1.5e-4, 1.5e-4],
            periodic: [true, false, true],
        };
        let vol = 1.5e-4 * 1.5e-4 * 1.5e-4;
        let n =
            (0.58 * vol / (4.0 / 3.0 * std::f64::consts::PI * r * r * r * 1.04)).round() as usize;
        let radii = spread(n, 0.2, 2);
        let mut rng = CounterRng::new(2, StreamKind::Test, 0);
        let p = pack_sized(&region3, &radii, 0.58, &mut rng).unwrap();
        let (worst, inside) = sized_overlap(&p, &radii, &region3);
        assert!(
            worst <= 3.0 * PACKING_OVERLAP_TOLERANCE && inside,
            "spheres: {worst:e}"
        );
        // Far above jamming: a clear error, not a packing with overlaps.
        let small = Region::<2> {
            lo: [0.0, 0.0],
            hi: [2e-4, 1.5e-4],
            periodic: [true, false],
        };
        let n = (0.95 * 3e-8 / (std::f64::consts::PI * r * r)).round() as usize;
        let radii = spread(n, 0.1, 3);
        let mut rng = CounterRng::new(3, StreamKind::Test, 0);
        let e = pack_sized(&small, &radii, 0.95, &mut rng).unwrap_err();
        assert!(
            e.contains("jamming point") && e.contains("size_spread"),
            "{e}"
        );
    }

    /// The mean local hexatic order ⟨|ψ6|⟩ of disks, neighbours within
    /// 1.4 × the pair's contact distance (the definition of the structure
    /// analysis), periodic along x and y (l × 0.75 l).
    fn local_psi6(p: &[Vect<2>], radii: &[f64], lx: f64) -> f64 {
        let mut sum = 0.0;
        for i in 0..p.len() {
            let (mut re, mut im, mut n) = (0.0, 0.0, 0);
            for j in 0..p.len() {
                if i == j {
                    continue;
                }
                let mut d = p[j] - p[i];
                d[0] -= lx * (d[0] / lx).round();
                d[1] -= 0.75 * lx * (d[1] / (0.75 * lx)).round();
                if d.norm() < 1.4 * (radii[i] + radii[j]) {
                    let th = d[1].atan2(d[0]);
                    re += (6.0 * th).cos();
                    im += (6.0 * th).sin();
                    n += 1;
                }
            }
            if n > 0 {
                sum += (re * re + im * im).sqrt() / n as f64;
            }
        }
        sum / p.len() as f64
    }

    /// Equal disks at ρv = 0.8 can only be packed as a crystal (the
    /// triangular lattice: local |ψ6| near 1); a size spread of r(1 ± 0.2)
    /// packs them at the same ρv without that order (a dense disk fluid has
    /// 0.3-0.6), which is what makes random close packing reachable.
    #[test]
    fn a_size_spread_packs_dense_disks_without_crystalline_order() {
        let r = 1e-5;
        let region = Region::<2> {
            lo: [0.0, 0.0],
            hi: [4e-4, 3e-4],
            periodic: [true, true],
        };
        let area = 4e-4 * 3e-4;
        let phi = 0.8;
        let n_equal = (phi * area / (std::f64::consts::PI * r * r)).round() as usize;
        let mut rng = CounterRng::new(4, StreamKind::Test, 0);
        let lattice = pack(&region, r, n_equal, phi, &mut rng).unwrap();
        let equal = local_psi6(&lattice, &vec![r; n_equal], 4e-4);
        let s = 0.2;
        let n =
            (phi * area / (std::f64::consts::PI * r * r * (1.0 + s * s / 3.0))).round() as usize;
        let mut draw = CounterRng::new(4, StreamKind::Test, 1);
        let radii: Vec<f64> = (0..n)
            .map(|_| r * (1.0 + s * (2.0 * draw.uniform() - 1.0)))
            .collect();
        let p = pack_sized(&region, &radii, phi, &mut rng).unwrap();
        let spread = local_psi6(&p, &radii, 4e-4);
        assert!(equal > 0.85, "equal disks: local |ψ6| = {equal}");
        assert!(spread < 0.65, "a size spread: local |ψ6| = {spread}");
    }

    #[test]
    fn rsa_and_lattice_never_overlap() {
        let r = 1e-5;
        let region = Region::<2> {
            lo: [0.0, 0.0],
            hi: [4e-4, 2e-4],
            periodic: [true, false],
        };
        let area = 4e-4 * 2e-4;
        for phi in [0.2, 0.45, 0.6, 0.75] {
            let n = (phi * area / (std::f64::consts::PI * r * r)).round() as usize;
            let mut rng = CounterRng::new(1, StreamKind::Test, 0);
            let p = pack(&region, r, n, phi, &mut rng).unwrap();
            assert_eq!(p.len(), n);
            assert!(min_gap(&p, &region) >= 2.0 * r * (1.0 - 1e-9), "φ = {phi}");
            assert!(
                p.iter()
                    .all(|x| x[1] >= r * 0.999999 && x[1] <= 2e-4 - r * 0.999999)
            );
        }
        let region3 = Region::<3> {
            lo: [0.0; 3],
            hi: [2e-4, 2e-4, 1e-4],
            periodic: [true, false, true],
        };
        let n = (0.5 * 4e-12 / (4.0 / 3.0 * std::f64::consts::PI * r * r * r)).round() as usize;
        let mut rng = CounterRng::new(2, StreamKind::Test, 0);
        let p = pack(&region3, r, n, 0.5, &mut rng).unwrap();
        assert!(min_gap(&p, &region3) >= 2.0 * r * (1.0 - 1e-9));
        // The paper's 3D reservoir slab (40 r × 1 mm × 0.3 mm, y walls) at
        // ρv = 0.5: it fits only if 0.3 mm / 2r counts as 15 sites.
        let slab = Region::<3> {
            lo: [0.0; 3],
            hi: [4e-4, 1e-3, 3e-4],
            periodic: [true, false, true],
        };
        let n = (0.5 * 4e-4 * 1e-3 * 3e-4 / (4.0 / 3.0 * std::f64::consts::PI * r * r * r)).round()
            as usize;
        let p = pack(&slab, r, n, 0.5, &mut rng).unwrap();
        assert_eq!(p.len(), n);
        assert!(min_gap(&p, &slab) >= 2.0 * r * (1.0 - 1e-9));
    }

    /// Above the simple lattice's limits (π/4 for disks, π/6 for spheres)
    /// the close-packed lattice holds the particles up to random close
    /// packing, without overlap, inside the walls; beyond its own limit
    /// (0.907, 0.740) the error names both lattices.
    #[test]
    fn close_packed_lattice_reaches_random_close_packing() {
        let r = 1e-5;
        // The paper's 2D reservoir slab: 40 r along the periodic x, 2 mm
        // between walls in y.
        let region = Region::<2> {
            lo: [0.0, 0.0],
            hi: [4e-4, 2e-3],
            periodic: [true, false],
        };
        let area = 4e-4 * 2e-3;
        for phi in [0.78, 0.80, 0.84] {
            let n = (phi * area / (std::f64::consts::PI * r * r)).round() as usize;
            let mut rng = CounterRng::new(5, StreamKind::Test, 0);
            let p = pack(&region, r, n, phi, &mut rng).unwrap();
            assert_eq!(p.len(), n, "φ = {phi}");
            assert!(min_gap(&p, &region) >= 2.0 * r * (1.0 - 1e-9), "φ = {phi}");
            assert!(
                p.iter()
                    .all(|x| x[1] >= r * 0.999999 && x[1] <= 2e-3 - r * 0.999999)
            );
        }
        let n = (0.92 * area / (std::f64::consts::PI * r * r)).round() as usize;
        let mut rng = CounterRng::new(5, StreamKind::Test, 0);
        let e = pack(&region, r, n, 0.92, &mut rng).unwrap_err();
        assert!(e.contains("close-packed"), "{e}");
        let slab = Region::<3> {
            lo: [0.0; 3],
            hi: [4e-4, 1e-3, 3e-4],
            periodic: [true, false, true],
        };
        let n = (0.6 * 4e-4 * 1e-3 * 3e-4 / (4.0 / 3.0 * std::f64::consts::PI * r * r * r)).round()
            as usize;
        let mut rng = CounterRng::new(6, StreamKind::Test, 0);
        let p = pack(&slab, r, n, 0.6, &mut rng).unwrap();
        assert_eq!(p.len(), n);
        assert!(min_gap(&p, &slab) >= 2.0 * r * (1.0 - 1e-9));
    }

    /// The description names the method `pack` uses, and how much room a
    /// lattice leaves: the paper's 3D ρv = 0.5 inflow is a simple cubic
    /// crystal (the 0.3 mm axis holds 15 sites 2r apart: no jitter).
    #[test]
    fn the_packing_is_described_as_it_is_drawn() {
        let r = 1e-5;
        let region = Region::<2> {
            lo: [0.0, 0.0],
            hi: [4e-4, 2e-3],
            periodic: [true, false],
        };
        let n = |phi: f64| (phi * 8e-7 / (std::f64::consts::PI * r * r)).round() as usize;
        assert_eq!(
            describe_packing(&region, r, n(0.2), 0.2),
            "random sequential addition"
        );
        assert!(describe_packing(&region, r, n(0.6), 0.6).starts_with("a square lattice"));
        let d = describe_packing(&region, r, n(0.8), 0.8);
        assert!(
            d.starts_with("a triangular lattice") && d.ends_with("a crystal)"),
            "{d}"
        );
        let slab = Region::<3> {
            lo: [0.0; 3],
            hi: [4e-4, 1e-3, 3e-4],
            periodic: [true, false, true],
        };
        let n3 = (0.5 * 1.2e-10 / (4.0 / 3.0 * std::f64::consts::PI * r * r * r)).round() as usize;
        let d = describe_packing(&slab, r, n3, 0.5);
        assert!(
            d.starts_with("a simple cubic lattice") && d.contains("±0.000 r in z"),
            "{d}"
        );
    }
}
