//! The homogeneous model of eq. 12 and its tracer pool.
//!
//! Per tracer: χ = ln(ε/⟨ε⟩) (exact Ornstein–Uhlenbeck update), and per
//! velocity component one (u, A) pair, where A = a/σ_{a|ε}(χ) is the
//! normalised acceleration. Storing A is the Stratonovich reading of the
//! (1/σ)dσ a term (docs/turbulence.md §1.2): the stationary density is then exactly
//! N(u; 0, σ_u²) N(A; 0, 1) N(χ; μ, s²).

use crate::exact::{
    DIVIDED_DIFFERENCE_THRESHOLD, SERIES_THRESHOLD, StepCoefficients, from_expm1, step_coefficients,
};
use ductmix_core::rng::{CounterRng, StreamKind};
use ductmix_core::{FlowParameters, NumericalFailure};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How the tracers are advanced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Integrator {
    /// Exact update with coefficients frozen over a step (unconditionally stable).
    Exact,
    /// Euler–Maruyama with the Itô reading of (3/4) a dχ (reference only: biased, and
    /// unstable once h > 2 t_η(χ)).
    EulerIto,
    /// Euler–Maruyama with the Itô-to-Stratonovich correction +κ a dt,
    /// κ = (9/16) s²/T_χ (reference only).
    EulerStratonovich,
}

impl Integrator {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "exact" => Some(Self::Exact),
            "euler-ito" => Some(Self::EulerIto),
            "euler-stratonovich" => Some(Self::EulerStratonovich),
            _ => None,
        }
    }
    pub fn name(&self) -> &'static str {
        match self {
            Self::Exact => "exact",
            Self::EulerIto => "euler-ito",
            Self::EulerStratonovich => "euler-stratonovich",
        }
    }
}

/// The model's parameters for homogeneous turbulence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelParams {
    /// σ_u [m/s].
    pub sigma_u: f64,
    /// ⟨ε⟩ [m²/s³].
    pub mean_dissipation: f64,
    /// ν [m²/s].
    pub viscosity: f64,
    pub c0: f64,
    pub a0: f64,
    /// s² = σ_χ² [-].
    pub chi_variance: f64,
    /// When true, s² is taken as 0 and χ stays at 0: frozen ε, which is
    /// Sawford's (1991) model with the closed-form correlations of §1.4.
    pub frozen_epsilon: bool,
}

impl ModelParams {
    pub fn from_flow(p: &FlowParameters) -> Self {
        Self {
            sigma_u: p.velocity_variance.sqrt(),
            mean_dissipation: p.mean_dissipation,
            viscosity: p.viscosity,
            c0: p.constants.c0,
            a0: p.constants.a0,
            chi_variance: p.chi_variance,
            frozen_epsilon: false,
        }
    }
    /// Effective s² (0 with frozen ε).
    pub fn s2(&self) -> f64 {
        if self.frozen_epsilon {
            0.0
        } else {
            self.chi_variance
        }
    }
    /// μ = ⟨χ⟩ = −s²/2, so that ⟨ε/⟨ε⟩⟩ = 1.
    pub fn chi_mean(&self) -> f64 {
        -0.5 * self.s2()
    }
    /// T_χ = T_L(⟨ε⟩) = 2σ_u²/(C0⟨ε⟩) [s].
    pub fn t_chi(&self) -> f64 {
        self.t_l_mean()
    }
    /// T_L at ⟨ε⟩ [s].
    pub fn t_l_mean(&self) -> f64 {
        2.0 * self.sigma_u * self.sigma_u / (self.c0 * self.mean_dissipation)
    }
    /// t_η at ⟨ε⟩ [s].
    pub fn t_eta_mean(&self) -> f64 {
        self.c0 * self.viscosity.sqrt() / (2.0 * self.a0 * self.mean_dissipation.sqrt())
    }
    /// τ_η at ⟨ε⟩ [s].
    pub fn tau_eta(&self) -> f64 {
        (self.viscosity / self.mean_dissipation).sqrt()
    }
    /// T_L(χ) = T_L(⟨ε⟩) e^{−χ} and t_η(χ) = t_η(⟨ε⟩) e^{−χ/2}.
    #[inline]
    pub fn time_scales(&self, chi: f64) -> (f64, f64) {
        let e = (-0.5 * chi).exp();
        (self.t_l_mean() * e * e, self.t_eta_mean() * e)
    }
    /// σ_{a|ε}(χ) = √(a0 ε^{3/2} ν^{-1/2}) [m/s²].
    #[inline]
    pub fn sigma_a(&self, chi: f64) -> f64 {
        let eps = self.mean_dissipation * chi.exp();
        (self.a0 * eps.powf(1.5) / self.viscosity.sqrt()).sqrt()
    }
    /// ⟨a²⟩ predicted by the model: a0⟨ε⟩^{3/2}ν^{-1/2} e^{3s²/8}.
    pub fn acceleration_variance(&self) -> f64 {
        self.a0 * self.mean_dissipation.powf(1.5) / self.viscosity.sqrt()
            * (3.0 * self.s2() / 8.0).exp()
    }
}

/// A pool of free tracers in D dimensions, stored as structure of arrays.
/// Memory per tracer: 8 (χ) + 16 D (u, A) + 16 (stream) bytes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TracerPool<const D: usize> {
    pub model: ModelParams,
    pub integrator: Integrator,
    /// Step h [s].
    pub step: f64,
    /// Steps taken.
    pub steps_done: u64,
    pub chi: Vec<f64>,
    /// Velocity fluctuation [m/s], stride D.
    pub u: Vec<f64>,
    /// Normalised acceleration A = a/σ_{a|ε}(χ) [-], stride D.
    pub a_norm: Vec<f64>,
    rng: Vec<CounterRng>,
}

/// Tracers per parallel chunk: fixed, so the work split never changes results.
const CHUNK: usize = 1024;

/// Tracers stepped side by side by the exact integrator (`ExactStep::step_lanes`).
const LANES: usize = 4;

/// Thresholds of the divergence check (docs/turbulence.md §2.3).
pub const MAX_NORMALISED_ACCELERATION: f64 = 50.0;
pub const MAX_VELOCITY_IN_SIGMA: f64 = 50.0;

impl<const D: usize> TracerPool<D> {
    /// `n` tracers drawn from the stationary product density, with streams
    /// keyed by `seed` and the tracer index.
    pub fn new(model: ModelParams, integrator: Integrator, step: f64, n: usize, seed: u64) -> Self {
        let mut chi = vec![0.0; n];
        let mut u = vec![0.0; n * D];
        let mut a = vec![0.0; n * D];
        let mut rng: Vec<CounterRng> = (0..n)
            .map(|i| CounterRng::new(seed, StreamKind::Tracer, i as u64))
            .collect();
        let s = model.s2().sqrt();
        let mu = model.chi_mean();
        let su = model.sigma_u;
        chi.par_chunks_mut(CHUNK)
            .zip(u.par_chunks_mut(CHUNK * D))
            .zip(a.par_chunks_mut(CHUNK * D))
            .zip(rng.par_chunks_mut(CHUNK))
            .for_each(|(((c, u), a), r)| {
                for i in 0..c.len() {
                    let mut buf = [0.0; 8];
                    r[i].fill_normals(&mut buf[..1 + 2 * D]);
                    c[i] = mu + s * buf[0];
                    for k in 0..D {
                        u[i * D + k] = su * buf[1 + k];
                        a[i * D + k] = buf[1 + D + k];
                    }
                }
            });
        Self {
            model,
            integrator,
            step,
            steps_done: 0,
            chi,
            u,
            a_norm: a,
            rng,
        }
    }

    pub fn len(&self) -> usize {
        self.chi.len()
    }

    /// The tracers `lo..hi` as a pool of their own (an MPI rank's share of
    /// the pool: each tracer's stream is its own, so the share advances as
    /// those tracers of the whole pool do).
    pub fn slice(&self, lo: usize, hi: usize) -> Self {
        Self {
            model: self.model,
            integrator: self.integrator,
            step: self.step,
            steps_done: self.steps_done,
            chi: self.chi[lo..hi].to_vec(),
            u: self.u[lo * D..hi * D].to_vec(),
            a_norm: self.a_norm[lo * D..hi * D].to_vec(),
            rng: self.rng[lo..hi].to_vec(),
        }
    }

    /// The pool whose consecutive shares are `parts` (from [`Self::slice`],
    /// in order); `None` without parts.
    pub fn concat(parts: &[Self]) -> Option<Self> {
        let first = parts.first()?;
        let mut all = first.slice(0, 0);
        for p in parts {
            all.chi.extend_from_slice(&p.chi);
            all.u.extend_from_slice(&p.u);
            all.a_norm.extend_from_slice(&p.a_norm);
            all.rng.extend_from_slice(&p.rng);
        }
        Some(all)
    }
    pub fn is_empty(&self) -> bool {
        self.chi.is_empty()
    }

    /// Physical acceleration of tracer i, component k [m/s²].
    #[inline]
    pub fn acceleration(&self, i: usize, k: usize) -> f64 {
        self.model.sigma_a(self.chi[i]) * self.a_norm[i * D + k]
    }

    /// Velocity fluctuation of tracer i [m/s].
    #[inline]
    pub fn velocity(&self, i: usize) -> [f64; D] {
        let mut v = [0.0; D];
        v.copy_from_slice(&self.u[i * D..i * D + D]);
        v
    }

    /// Advance every tracer by one step. With an Euler integrator a diverging
    /// tracer stops the run with a [`NumericalFailure`] naming it.
    pub fn advance(&mut self) -> Result<(), NumericalFailure> {
        self.advance_with(|_, _, _| {})
    }

    /// [`Self::advance`] for a share of a pool whose first tracer is number
    /// `first` of the whole (a failure names the tracer by that number).
    pub fn advance_share(&mut self, first: usize) -> Result<(), NumericalFailure> {
        self.advance_with(|_, _, _| {}).map_err(|mut f| {
            if let Some(i) = f
                .entity
                .strip_prefix("tracer ")
                .and_then(|i| i.parse::<usize>().ok())
            {
                f.entity = format!("tracer {}", i + first);
            }
            f
        })
    }

    /// Advance by one step and call `observe(i, u_old, u_new)` for each tracer
    /// (in parallel, tracer-local), e.g. to integrate displacements.
    pub fn advance_with<F>(&mut self, observe: F) -> Result<(), NumericalFailure>
    where
        F: Fn(usize, &[f64], &[f64]) + Sync,
    {
        let m = self.model;
        let h = self.step;
        let integ = self.integrator;
        let step_no = self.steps_done;
        let exact = ExactStep::new(&m, h);
        let failure: Option<(usize, String)> = self
            .chi
            .par_chunks_mut(CHUNK)
            .zip(self.u.par_chunks_mut(CHUNK * D))
            .zip(self.a_norm.par_chunks_mut(CHUNK * D))
            .zip(self.rng.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(ci, (((c, u), a), r))| {
                if integ == Integrator::Exact {
                    // The exact step cannot fail: its own loop, with the
                    // rows as arrays (no bounds checks in the update).
                    // Four tracers side by side (`ExactStep::step_lanes`:
                    // the same numbers as one at a time), the rest alone.
                    let (u4, _) = u.as_chunks_mut::<D>();
                    let (a4, _) = a.as_chunks_mut::<D>();
                    let (c4, c1) = c.as_chunks_mut::<LANES>();
                    let (u4, u1) = u4.as_chunks_mut::<LANES>();
                    let (a4, a1) = a4.as_chunks_mut::<LANES>();
                    let (r4, r1) = r.as_chunks_mut::<LANES>();
                    let mut i = ci * CHUNK;
                    for (((ch, uu), aa), rng) in c4.iter_mut().zip(u4).zip(a4).zip(r4) {
                        let old = *uu;
                        exact.step_lanes::<D, LANES>(ch, uu, aa, rng);
                        for l in 0..LANES {
                            observe(i + l, &old[l], &uu[l]);
                        }
                        i += LANES;
                    }
                    for (((ch, uu), aa), rng) in c1.iter_mut().zip(u1).zip(a1).zip(r1) {
                        let old = *uu;
                        exact.step::<D>(ch, uu, aa, rng);
                        observe(i, &old, uu);
                        i += 1;
                    }
                    return None;
                }
                for i in 0..c.len() {
                    let (uu, aa) = (&mut u[i * D..i * D + D], &mut a[i * D..i * D + D]);
                    let mut old = [0.0; D];
                    old.copy_from_slice(uu);
                    let ok = step_euler::<D>(
                        &m,
                        h,
                        integ == Integrator::EulerStratonovich,
                        &mut c[i],
                        uu,
                        aa,
                        &mut r[i],
                    );
                    observe(ci * CHUNK + i, &old, uu);
                    if let Err(q) = ok {
                        return Some((ci * CHUNK + i, q));
                    }
                }
                None
            })
            .find_first(|x| x.is_some())
            .flatten();
        self.steps_done += 1;
        if let Some((i, q)) = failure {
            return Err(NumericalFailure {
                step: step_no + 1,
                time: (step_no + 1) as f64 * h,
                entity: format!("tracer {i}"),
                quantity: q,
                cause: format!(
                    "integrator {} at h = {:.3} t_η(⟨ε⟩) is unstable in the high-ε tails (h > 2 t_η(χ)); use integrator = \"exact\", or h ≤ 0.003 t_η(⟨ε⟩) for Euler",
                    integ.name(),
                    h / m.t_eta_mean()
                ),
            });
        }
        Ok(())
    }
}

/// One exact step of one tracer (docs/turbulence.md §2.1-2.2). χ is frozen at χ_n
/// for the (u, A) update, then advanced exactly. (A pool steps its tracers
/// with one [`ExactStep`] for all of them.)
#[inline]
pub fn step_exact<const D: usize>(
    m: &ModelParams,
    h: f64,
    chi: &mut f64,
    u: &mut [f64],
    a_norm: &mut [f64],
    rng: &mut CounterRng,
) -> Result<(), String> {
    let (u, a_norm): (&mut [f64; D], &mut [f64; D]) = match (u.try_into(), a_norm.try_into()) {
        (Ok(u), Ok(a)) => (u, a),
        _ => return Err(format!("a tracer state has {D} components")),
    };
    ExactStep::new(m, h).step::<D>(chi, u, a_norm, rng);
    Ok(())
}

/// e^x − 1, by its Taylor polynomial to x⁷/7! where |x| < 2⁻⁶ (the
/// truncation is below x⁷/8! < 6e-18 relative there; the slow rate's h/T_L(χ)
/// of a tracer step nearly always is) and by `exp_m1` elsewhere.
#[inline(always)]
pub fn expm1_near_zero(x: f64) -> f64 {
    if x.abs() < 1.0 / 64.0 {
        const C: [f64; 6] = [
            1.0 / 2.0,
            1.0 / 6.0,
            1.0 / 24.0,
            1.0 / 120.0,
            1.0 / 720.0,
            1.0 / 5040.0,
        ];
        let p = C[0] + x * (C[1] + x * (C[2] + x * (C[3] + x * (C[4] + x * C[5]))));
        x + x * x * p
    } else {
        x.exp_m1()
    }
}

/// What the exact steps of all tracers of a pool share, computed once per
/// pool step: the step h, the time scales at ⟨ε⟩ and their inverses, σ_u,
/// and the χ update's constants (its decay over h and noise amplitude).
/// Per tracer, the time scales at χ follow from one exponential,
/// w = e^{χ/4}: 1/T_L(χ) = w⁴/T_L(⟨ε⟩), 1/t_η(χ) = w²/t_η(⟨ε⟩), √β = w³/√(T_L t_η).
#[derive(Debug, Clone, Copy)]
pub struct ExactStep {
    /// h [s].
    pub h: f64,
    t_l: f64,
    t_eta: f64,
    inv_t_l: f64,
    inv_t_eta: f64,
    /// 1/√(T_L t_η) at ⟨ε⟩ [1/s] and its inverse.
    sqrt_beta_mean: f64,
    inv_sqrt_beta_mean: f64,
    sigma_u: f64,
    inv_sigma_u: f64,
    frozen: bool,
    chi_mean: f64,
    chi_decay: f64,
    chi_noise: f64,
}

impl ExactStep {
    pub fn new(m: &ModelParams, h: f64) -> Self {
        let (t_l, t_eta) = (m.t_l_mean(), m.t_eta_mean());
        let f = (-h / m.t_chi()).exp();
        let sqrt_beta_mean = 1.0 / (t_l * t_eta).sqrt();
        Self {
            h,
            t_l,
            t_eta,
            inv_t_l: 1.0 / t_l,
            inv_t_eta: 1.0 / t_eta,
            sqrt_beta_mean,
            inv_sqrt_beta_mean: 1.0 / sqrt_beta_mean,
            sigma_u: m.sigma_u,
            inv_sigma_u: 1.0 / m.sigma_u,
            frozen: m.frozen_epsilon,
            chi_mean: m.chi_mean(),
            chi_decay: f,
            chi_noise: m.s2().sqrt() * (1.0 - f * f).max(0.0).sqrt(),
        }
    }

    /// The step coefficients at χ (σ_u = 1), and w = e^{χ/4}: those of
    /// [`step_coefficients`] for T_L(χ), t_η(χ).
    #[inline(always)]
    pub fn coefficients(&self, chi: f64) -> (StepCoefficients, f64) {
        let (c, w) = self.coefficients_lanes([chi]);
        (c[0], w[0])
    }

    /// The step coefficients of `L` tracers at once, stage by stage across
    /// the lanes: one tracer's coefficients are a long chain of dependent
    /// operations (an exponential, two `expm1`, divisions, square roots), and
    /// `L` independent chains side by side keep the processor's pipelines
    /// full. Each lane's arithmetic is that of one tracer alone, so the
    /// numbers do not depend on the lanes. For most tracers at the usual
    /// step these are the divided differences (four divisions, three
    /// exponentials, where [`step_coefficients`] takes a dozen divisions);
    /// the other lanes are `step_coefficients` itself.
    #[inline(always)]
    pub fn coefficients_lanes<const L: usize>(
        &self,
        chi: [f64; L],
    ) -> ([StepCoefficients; L], [f64; L]) {
        let h = self.h;
        let w = chi.map(|x| (0.25 * x).exp());
        let g = w.map(|w| w * w);
        let mut out = [StepCoefficients::default(); L];
        let mut ms = [0.0; L];
        let mut mf = [0.0; L];
        let mut ls = [0.0; L];
        let mut lf = [0.0; L];
        let mut tmax = [0.0; L];
        let mut tmin = [0.0; L];
        let mut divided = [false; L];
        let mut t_big = [0.0; L];
        let mut t_small = [0.0; L];
        for l in 0..L {
            let inv_tl = self.inv_t_l * g[l] * g[l];
            let inv_te = self.inv_t_eta * g[l];
            let alpha = inv_tl + inv_te;
            // The slow and the fast rate, λ_s ≥ λ_f (both < 0), and the
            // corresponding time scales.
            let inv_g = 1.0 / g[l];
            (t_big[l], t_small[l]) = (self.t_l * inv_g * inv_g, self.t_eta * inv_g);
            (ls[l], lf[l], tmax[l], tmin[l]) = if inv_tl <= inv_te {
                (-inv_tl, -inv_te, t_big[l], t_small[l])
            } else {
                (-inv_te, -inv_tl, t_small[l], t_big[l])
            };
            let d = ls[l] - lf[l];
            divided[l] = alpha * h < SERIES_THRESHOLD && d * h >= DIVIDED_DIFFERENCE_THRESHOLD;
            out[l].alpha = alpha;
            out[l].beta = inv_tl * inv_te;
        }
        for l in 0..L {
            ms[l] = expm1_near_zero(ls[l] * h);
        }
        for l in 0..L {
            mf[l] = (lf[l] * h).exp_m1();
        }
        for l in 0..L {
            let (alpha, beta) = (out[l].alpha, out[l].beta);
            out[l] = from_expm1(ms[l], mf[l], ls[l], lf[l], tmax[l], tmin[l], alpha, beta);
        }
        for l in 0..L {
            if !divided[l] {
                out[l] = step_coefficients(t_big[l], t_small[l], h);
            }
        }
        (out, w)
    }

    /// `L` exact steps of `L` tracers (rows of a pool), drawing their
    /// normals: the same numbers as `L` calls of [`ExactStep::step`].
    #[inline(always)]
    pub fn step_lanes<const D: usize, const L: usize>(
        &self,
        chi: &mut [f64; L],
        u: &mut [[f64; D]; L],
        a_norm: &mut [[f64; D]; L],
        rng: &mut [CounterRng; L],
    ) {
        let mut z = [[0.0; 8]; L];
        for l in 0..L {
            Self::draw::<D>(&mut rng[l], &mut z[l]);
        }
        let (c, w) = self.coefficients_lanes(*chi);
        for l in 0..L {
            self.update::<D>(&c[l], w[l], &mut chi[l], &mut u[l], &mut a_norm[l], &z[l]);
        }
    }

    /// The 1 + 2D normals of one step, the count known at compile time.
    #[inline(always)]
    fn draw<const D: usize>(rng: &mut CounterRng, z: &mut [f64; 8]) {
        match D {
            1 => z[..3].copy_from_slice(&rng.normals::<3>()),
            2 => z[..5].copy_from_slice(&rng.normals::<5>()),
            _ => z[..7].copy_from_slice(&rng.normals::<7>()),
        }
    }

    /// One exact step of one tracer, drawing its 1 + 2D normals.
    #[inline(always)]
    pub fn step<const D: usize>(
        &self,
        chi: &mut f64,
        u: &mut [f64; D],
        a_norm: &mut [f64; D],
        rng: &mut CounterRng,
    ) {
        let mut z = [0.0; 8];
        Self::draw::<D>(rng, &mut z);
        self.step_from::<D>(chi, u, a_norm, &z);
    }

    /// One exact step of one tracer with its normals given (`z[0]` for χ,
    /// `z[1 + 2k]`, `z[2 + 2k]` for component k).
    #[inline(always)]
    pub fn step_from<const D: usize>(
        &self,
        chi: &mut f64,
        u: &mut [f64; D],
        a_norm: &mut [f64; D],
        z: &[f64; 8],
    ) {
        let (c, w) = self.coefficients(*chi);
        self.update::<D>(&c, w, chi, u, a_norm, z);
    }

    /// The update of one tracer with its coefficients at χ_n.
    #[inline(always)]
    fn update<const D: usize>(
        &self,
        c: &StepCoefficients,
        w: f64,
        chi: &mut f64,
        u: &mut [f64; D],
        a_norm: &mut [f64; D],
        z: &[f64; 8],
    ) {
        let chi_n = *chi;
        // In units of σ_u, a_phys/σ_u = √β · A: work with a' = √β A
        // (σ_a/σ_u = √β), √β = w³ √β(⟨ε⟩).
        let w3 = w * w * w;
        let sb = self.sqrt_beta_mean * w3;
        let inv_sb = self.inv_sqrt_beta_mean / w3;
        for k in 0..D {
            let un = u[k] * self.inv_sigma_u;
            let an = sb * a_norm[k];
            let mu_u = c.c0 * un + c.c1 * an;
            let mu_a = -c.beta * c.c1 * un + (c.c0 - c.alpha * c.c1) * an;
            let zu = z[1 + 2 * k];
            let za = z[2 + 2 * k];
            let un1 = mu_u + c.l11 * zu;
            let an1 = mu_a + c.l21 * zu + c.l22 * za;
            u[k] = self.sigma_u * un1;
            a_norm[k] = an1 * inv_sb;
        }
        if !self.frozen {
            *chi = self.chi_mean + (chi_n - self.chi_mean) * self.chi_decay + self.chi_noise * z[0];
        }
    }
}

/// One Euler–Maruyama step in physical variables (reference integrator).
#[inline]
pub fn step_euler<const D: usize>(
    m: &ModelParams,
    h: f64,
    stratonovich: bool,
    chi: &mut f64,
    u: &mut [f64],
    a_norm: &mut [f64],
    rng: &mut CounterRng,
) -> Result<(), String> {
    let chi_n = *chi;
    let (tl, te) = m.time_scales(chi_n);
    let alpha = 1.0 / tl + 1.0 / te;
    let beta = 1.0 / (tl * te);
    let su2 = m.sigma_u * m.sigma_u;
    let q = 2.0 * su2 * alpha * beta;
    let sa_n = m.sigma_a(chi_n);
    let mut z = [0.0; 8];
    rng.fill_normals(&mut z[..1 + D]);
    let tchi = m.t_chi();
    let s2 = m.s2();
    let dchi = if m.frozen_epsilon {
        0.0
    } else {
        -(chi_n - m.chi_mean()) / tchi * h + (2.0 * s2 / tchi * h).sqrt() * z[0]
    };
    let kappa = if stratonovich {
        9.0 / 16.0 * s2 / tchi
    } else {
        0.0
    };
    let chi_new = chi_n + dchi;
    let sa_new = m.sigma_a(chi_new);
    for k in 0..D {
        let a = sa_n * a_norm[k];
        let da = (-alpha * a - beta * u[k] + kappa * a) * h
            + 0.75 * a * dchi
            + (q * h).sqrt() * z[1 + k];
        u[k] += a * h;
        let a_new = a + da;
        a_norm[k] = a_new / sa_new;
        if !a_norm[k].is_finite() || !u[k].is_finite() {
            *chi = chi_new;
            return Err(format!(
                "non-finite state: u = {:e}, A = {:e}",
                u[k], a_norm[k]
            ));
        }
        if a_norm[k].abs() > MAX_NORMALISED_ACCELERATION {
            *chi = chi_new;
            return Err(format!(
                "|A| = {:.3e} > {MAX_NORMALISED_ACCELERATION} (normalised acceleration, component {k})",
                a_norm[k].abs()
            ));
        }
        if u[k].abs() > MAX_VELOCITY_IN_SIGMA * m.sigma_u {
            *chi = chi_new;
            return Err(format!(
                "|u| = {:.3e} m/s > {MAX_VELOCITY_IN_SIGMA} σ_u (component {k})",
                u[k].abs()
            ));
        }
    }
    *chi = chi_new;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pool's per-tracer coefficients (one exponential, four divisions)
    /// are those of `step_coefficients` at T_L(χ), t_η(χ) to 1e-13
    /// relative (Σ_uu and its factors to 1e-11, as conditioned), over ±8 standard deviations of χ and steps from 1e-6 to
    /// 10 t_η(⟨ε⟩) at Rλ = 50 and 1000: every case of the three
    /// (divided differences, series, P∞ − ΦP∞Φᵀ) is passed through.
    #[test]
    fn expm1_near_zero_is_exp_m1() {
        for k in 0..=20000 {
            let x = (k as f64 / 10000.0 - 1.0) / 32.0;
            let (a, b) = (expm1_near_zero(x), x.exp_m1());
            assert!(
                (a - b).abs() <= 2.5e-16 * b.abs() || a == b,
                "x = {x:e}: {a:e} vs {b:e}"
            );
        }
        assert_eq!(expm1_near_zero(0.0), 0.0);
        assert_eq!(expm1_near_zero(-3.0), (-3.0f64).exp_m1());
    }

    #[test]
    fn pool_coefficients_are_the_exact_ones() {
        let mut cases = [0usize; 2];
        for rl in [50.0, 1000.0] {
            let flow = ductmix_core::FlowParameters::from_r_lambda(
                rl,
                1.64e-5,
                Default::default(),
                Default::default(),
            );
            let m = ModelParams::from_flow(&flow);
            let s = m.s2().sqrt();
            for hr in [1e-6, 1e-3, 0.05, 0.2, 1.0, 10.0] {
                let h = hr * m.t_eta_mean();
                let k = ExactStep::new(&m, h);
                for j in -80..=80 {
                    let chi = m.chi_mean() + 0.1 * j as f64 * s;
                    let (c, w) = k.coefficients(chi);
                    let (tl, te) = m.time_scales(chi);
                    let r = step_coefficients(tl, te, h);
                    let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-300);
                    assert!((w - (0.25 * chi).exp()).abs() < 1e-15 * w);
                    // Σ_uu loses up to 3/(dh)² ε = 3e-13 near the divided
                    // differences' threshold and about 1/(αh)³ ε = 2e-15
                    // (times the χ tail's spread of rates) near the
                    // series', in either computation: the two differ by
                    // the rounding of T_L(χ), t_η(χ) amplified as much.
                    for (name, a, b, tol) in [
                        ("c0", c.c0, r.c0, 1e-13),
                        ("c1", c.c1, r.c1, 1e-13),
                        ("s_uu", c.s_uu, r.s_uu, 1e-11),
                        ("s_aa", c.s_aa, r.s_aa, 1e-13),
                        ("l11", c.l11, r.l11, 1e-11),
                        ("l22", c.l22, r.l22, 1e-11),
                    ] {
                        // exp(λh) carries the rounding of λh times |λh|.
                        let tol = tol * (1.0 + c.alpha * h);
                        assert!(
                            rel(a, b) < tol || (a - b).abs() < 1e-300,
                            "{name} at Rλ {rl}, h = {hr} t_η, χ = {chi:.3}: {a:e} vs {b:e}"
                        );
                    }
                    // Σ_ua relative to the scale √(Σ_uu Σ_aa).
                    assert!((c.s_ua - r.s_ua).abs() <= 1e-13 * (r.s_uu * r.s_aa).sqrt());
                    let dd = c.alpha * h < SERIES_THRESHOLD && {
                        let (a, b) = (1.0 / tl, 1.0 / te);
                        (a - b).abs() * h >= DIVIDED_DIFFERENCE_THRESHOLD
                    };
                    cases[dd as usize] += 1;
                }
            }
        }
        assert!(cases[0] > 100 && cases[1] > 100, "cases {cases:?}");
    }
}
