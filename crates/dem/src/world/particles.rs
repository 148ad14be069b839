//! Particle storage: flat arrays with a stable id per particle, in cell
//! order (x slowest) after each neighbour-list build.

use super::*;

/// Species tag of reservoir particles (not yet inside the box).
pub const RESERVOIR: u8 = 0;

/// Particle storage, structure of arrays. Species 1 and 2 are in the box;
/// species 0 are reservoir particles upstream of the inflow face.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Particles<const D: usize> {
    pub id: Vec<u64>,
    pub species: Vec<u8>,
    pub x: Vec<Vect<D>>,
    pub v: Vec<Vect<D>>,
    pub f: Vec<Vect<D>>,
    pub tracer: Vec<u32>,
    /// Number of tracer bindings so far (position of the binding stream).
    pub binds: Vec<u32>,
    /// Time of entry into the box [s].
    pub entry_time: Vec<f64>,
    /// Lateral coordinate y at entry [m].
    pub entry_y: Vec<f64>,
    pub alive: Vec<bool>,
    /// Radius of each particle [m] with a size spread; empty for equal
    /// particles (the radius is then the configuration's).
    #[serde(default)]
    pub radius: Vec<f64>,
    /// Particle-bound tracer states, one per particle in the same order
    /// (duct scenes with turbulence; `None` otherwise).
    pub bound: Option<BoundTracers<D>>,
}

impl<const D: usize> Particles<D> {
    pub fn len(&self) -> usize {
        self.id.len()
    }
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }
    /// Whether the particles carry their own radii (a size spread).
    #[inline(always)]
    pub fn sized(&self) -> bool {
        !self.radius.is_empty()
    }
    /// Append a particle; `radius` is its own with a size spread (`None`
    /// for equal particles: then every particle must be pushed without).
    pub(crate) fn push_sized(
        &mut self,
        id: u64,
        species: u8,
        x: Vect<D>,
        v: Vect<D>,
        t: f64,
        radius: Option<f64>,
    ) {
        debug_assert!(
            self.id.is_empty() || radius.is_some() == self.sized(),
            "a world holds either equal particles or particles with their own radii"
        );
        if let Some(r) = radius {
            self.radius.push(r);
        }
        self.push(id, species, x, v, t);
    }
    pub(crate) fn push(&mut self, id: u64, species: u8, x: Vect<D>, v: Vect<D>, t: f64) {
        self.id.push(id);
        self.species.push(species);
        self.x.push(x);
        self.v.push(v);
        self.f.push(Vect::zeros());
        self.tracer.push(0);
        self.binds.push(0);
        self.entry_time.push(t);
        self.entry_y.push(x[1]);
        self.alive.push(true);
        if let Some(b) = &mut self.bound {
            b.push(id);
        }
    }
    pub(crate) fn permute(&mut self, order: &[usize]) {
        fn p<T: Clone + Send + Sync>(v: &mut Vec<T>, o: &[usize]) {
            *v = o.par_iter().map(|&i| v[i].clone()).collect();
        }
        p(&mut self.id, order);
        p(&mut self.species, order);
        p(&mut self.x, order);
        p(&mut self.v, order);
        p(&mut self.f, order);
        p(&mut self.tracer, order);
        p(&mut self.binds, order);
        p(&mut self.entry_time, order);
        p(&mut self.entry_y, order);
        p(&mut self.alive, order);
        if !self.radius.is_empty() {
            p(&mut self.radius, order);
        }
        if let Some(b) = &mut self.bound {
            b.permute(order);
        }
    }
}
