//! What a scene will cost before it is spent: the memory of every structure
//! that grows with the input, and the work (steps and particle-steps), so
//! that a scene that cannot fit is refused naming its keys, and a long one
//! is a choice made knowingly (`ductmix check` prints both).

use crate::resolve::Resolved;
use ductmix_core::InputError;

/// Bytes per particle of a run [B]: measured as the growth of the peak
/// resident memory between boxes of 1× and 4× the particles (2D 850 B, 3D
/// 1,060 B: positions, velocities, forces, the neighbour list, the tracer
/// pool, the particle's share of the checkpoint image held through the
/// analysis), with a fifth added as margin.
pub const BYTES_PER_PARTICLE: [f64; 2] = [1.0e3, 1.3e3];

/// Bytes per cell of the duct mean-flow solve [B]: the sparse k-ε system
/// (five-point stencil, three fields, a factorisation) and its fields.
const BYTES_PER_FLOW_CELL: f64 = 2.0e3;

/// One structure whose size grows with the input.
#[derive(Debug, Clone, PartialEq)]
pub struct Demand {
    /// What it is.
    pub what: &'static str,
    /// The scene keys that set its size.
    pub keys: &'static str,
    /// Its estimated size [B].
    pub bytes: f64,
}

/// The memory a scene will need, by structure (estimates; the particles'
/// share is measured, the others are the arrays' own sizes).
pub fn memory_demands(r: &Resolved) -> Vec<Demand> {
    let s = &r.scene;
    let a = &s.analysis;
    let d3 = s.dimension == 3;
    let mut v = vec![Demand {
        what: "particles and their tracers",
        keys: "domain.length, particles.radius, particles.volume_fraction",
        bytes: r.mean_particles * BYTES_PER_PARTICLE[usize::from(d3)]
            + r.pool_size as f64 * 8.0 * (2.0 * s.dimension as f64 + 2.0),
    }];
    let slices = a.slice_positions.as_ref().map_or(a.slices, |p| p.len()) as f64;
    let bins = a.batches as f64 * slices * a.boxes as f64 * a.boxes_z as f64 * 2.0 * 8.0;
    v.push(Demand {
        what: "analysis bins (batches × slices × boxes × species)",
        keys: "analysis.batches, analysis.slices, analysis.boxes, analysis.boxes_z",
        bytes: bins,
    });
    if let Some(p) = &s.pde {
        let cz = if d3 || p.dimension == 2 {
            p.cells_z as f64
        } else {
            1.0
        };
        let n = p.cells_y as f64 * cz;
        // The fields sampled on every slice (three solves), and a banded
        // factor of bandwidth min(cells_y, cells_z).
        let band = (p.cells_y as f64).min(cz).max(1.0);
        v.push(Demand {
            what: "the PDE beside the particles",
            keys: "pde.cells_y, pde.cells_z, analysis.slices",
            bytes: n * 8.0 * (3.0 * slices + 2.0 * band + 16.0),
        });
    }
    if let Some(f) = &r.duct_flow {
        v.push(Demand {
            what: "the duct mean-flow solve",
            keys: "effects.mean_flow.cells_y, effects.mean_flow.cells_z",
            bytes: f.cells_y as f64 * f.cells_z as f64 * BYTES_PER_FLOW_CELL,
        });
    }
    v
}

/// The total of [`memory_demands`] [B].
pub fn memory_total(r: &Resolved) -> f64 {
    memory_demands(r).iter().map(|d| d.bytes).sum()
}

/// The work of a run: (steps, particle-steps) at the fixed step (the
/// multi-rate scheme, where it runs, takes fewer).
pub fn work(r: &Resolved) -> (u64, f64) {
    (r.steps, r.steps as f64 * r.mean_particles)
}

/// Refuse a scene whose memory exceeds `limit` bytes, naming the largest
/// structure's keys, its size and the limit (`limit_source` says where the
/// limit comes from).
pub fn admit(r: &Resolved, limit: f64, limit_source: &str) -> Result<(), InputError> {
    let demands = memory_demands(r);
    let total: f64 = demands.iter().map(|d| d.bytes).sum();
    if total <= limit {
        return Ok(());
    }
    let big = demands
        .iter()
        .max_by(|a, b| a.bytes.total_cmp(&b.bytes))
        .cloned()
        .unwrap_or(Demand {
            what: "the run",
            keys: "(the scene)",
            bytes: total,
        });
    Err(InputError::new(
        big.keys,
        human(big.bytes),
        format!(
            "the scene would need about {} of memory ({} of it for {}), more than the limit of {} ({limit_source}); make the scene smaller or raise the limit with --max-memory",
            human(total),
            human(big.bytes),
            big.what,
            human(limit)
        ),
    ))
}

/// A byte count for people: 1.6 TB, 4.4 GB, 31 MB.
pub fn human(bytes: f64) -> String {
    let units = [("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)];
    for (u, f) in units {
        if bytes >= f {
            return format!("{:.1} {u}", bytes / f);
        }
    }
    format!("{bytes:.0} B")
}
