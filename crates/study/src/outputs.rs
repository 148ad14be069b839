//! The files of a particle run: CSVs with their SVG figures (each with a
//! `.fig.json` so `ductmix figures` can redraw it) and the VTK snapshot.
//! Every file is written atomically.

use crate::error::{StudyError, StudyResult};
use crate::observers::{Snapshot, snapshot_table};
use crate::particle_files::{self, ParticleRows};
use crate::run::RunReport;
use ductmix_core::output::CsvTable;
use ductmix_figures::FigureSpec;
use ductmix_scene::schema::Output;
use std::path::Path;

/// A snapshot's CSV and its figure (the particles seen from above), and
/// the particle files `output` asks for (`vtk`: `particles_NNN.vtp` and the
/// `particles.pvd` collection; `lammps_dump`: `particles_NNN.lammpstrj`;
/// `lammps_data`: `state_NNN.data`; the final state is `particles_final.*`
/// and `state.data`).
pub fn write_snapshot(
    dir: &Path,
    stem: &str,
    snap: &Snapshot,
    caption: &str,
    (lx, ly): (f64, f64),
    output: &Output,
) -> StudyResult<()> {
    let spec = FigureSpec::snapshot(
        &format!("{stem}.csv"),
        &format!("Particles seen from above, t = {:.4e} s", snap.time),
        caption,
        lx,
        ly,
    );
    spec.write_all(dir, stem, &snap.table)
        .map_err(StudyError::Io)?;
    if let Some(rows) = &snap.particles {
        let tag = if snap.number == 0 {
            "final".to_string()
        } else {
            format!("{:03}", snap.number)
        };
        if output.vtk {
            particle_files::write_vtp(dir, &tag, rows)?;
        }
        if output.lammps_dump {
            particle_files::write_lammps_dump(dir, &tag, rows)?;
        }
        if output.lammps_data {
            let name = if snap.number == 0 {
                "state.data".to_string()
            } else {
                format!("state_{tag}.data")
            };
            particle_files::write_lammps_data(dir, &name, rows)?;
        }
    }
    Ok(())
}

/// The target particle count ρv V_box/V_p of a scene [-].
fn target_count(r: &ductmix_scene::Resolved) -> f64 {
    r.scene.particles.volume_fraction * r.box_volume / r.particle_volume
}

/// The run's time series as `time_series.csv` holds it: the observers'
/// columns with `particles_target` (ρv V_box/V_p) after `particles`.
pub fn time_series_table(series: &CsvTable, r: &ductmix_scene::Resolved) -> CsvTable {
    let mut header: Vec<&str> = series.header.iter().map(|h| h.as_str()).collect();
    header.insert(2, "particles_target");
    let mut ts = CsvTable::new(&header);
    for row in &series.rows {
        ts.push(time_series_row(row, r));
    }
    ts
}

/// One observers' row as `time_series.csv` holds it.
pub fn time_series_row(row: &[f64], r: &ductmix_scene::Resolved) -> Vec<f64> {
    let mut row = row.to_vec();
    row.insert(2.min(row.len()), target_count(r));
    row
}

/// `time_series.csv` written as the run goes, as LAMMPS writes its thermo
/// output: whole lines appended and flushed, the file cut back to the
/// checkpoint's rows when a run resumes, so that it stays byte-identical to
/// an uninterrupted run's (the final write rewrites the same bytes); and the
/// wall-clock rate, which differs between identical runs, in `rate.log`.
pub struct TimeSeriesStream {
    file: std::fs::File,
    rate: std::fs::File,
    written: usize,
    started: std::time::Instant,
    last: (std::time::Instant, u64),
}

impl TimeSeriesStream {
    /// Start (or, for a resumed run, restart) the stream in `dir` with the
    /// rows `series` already holds.
    pub fn open(
        dir: &Path,
        series: &CsvTable,
        r: &ductmix_scene::Resolved,
        step: u64,
    ) -> StudyResult<Self> {
        use std::io::Write;
        let path = dir.join("time_series.csv");
        // The header and the rows so far, whole: a resumed run drops the
        // lines written after its checkpoint.
        time_series_table(series, r).write(&path)?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(|e| ductmix_core::output::named(&path, e))?;
        let rp = dir.join("rate.log");
        let fresh = !rp.exists() || step == 0;
        let mut rate = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .truncate(false)
            .open(&rp)
            .map_err(|e| ductmix_core::output::named(&rp, e))?;
        if fresh {
            rate.set_len(0)
                .map_err(|e| ductmix_core::output::named(&rp, e))?;
            writeln!(rate, "# step, wall time since (re)start [s], particle-steps per second since the last line")
                .map_err(|e| ductmix_core::output::named(&rp, e))?;
        } else {
            writeln!(rate, "# resumed at step {step}")
                .map_err(|e| ductmix_core::output::named(&rp, e))?;
        }
        let now = std::time::Instant::now();
        Ok(Self {
            file,
            rate,
            written: series.rows.len(),
            started: now,
            last: (now, step),
        })
    }

    /// Append the rows added since the last call, flushed, and a rate line.
    pub fn update(
        &mut self,
        series: &CsvTable,
        r: &ductmix_scene::Resolved,
        step: u64,
        particles: f64,
    ) -> StudyResult<()> {
        use std::io::Write;
        if series.rows.len() <= self.written {
            return Ok(());
        }
        let mut text = String::new();
        for row in &series.rows[self.written..] {
            text.push_str(&CsvTable::row_line(&time_series_row(row, r)));
        }
        self.file.write_all(text.as_bytes())?;
        self.file.flush()?;
        self.written = series.rows.len();
        let now = std::time::Instant::now();
        let dt = now.duration_since(self.last.0).as_secs_f64();
        // A line a second at most (the rate of a few steps is noise).
        if dt >= 1.0 {
            writeln!(
                self.rate,
                "{step}, {:.3}, {:.4e}",
                now.duration_since(self.started).as_secs_f64(),
                (step - self.last.1) as f64 * particles / dt
            )?;
            self.rate.flush()?;
            self.last = (now, step);
        }
        Ok(())
    }
}

/// Every output of a finished (or failed) run except the manifest and
/// `summary.json`: the final snapshot (and VTK), the time series, Λ(x),
/// µ_i and ρ_i,k, the MSD, the outflow flux and the PDE comparison.
pub fn write_run<const D: usize>(rep: &RunReport<D>, dir: &Path) -> StudyResult<()> {
    let r = rep.resolved();
    let s = &r.scene;
    let (lx, ly) = (s.domain.length[0], s.domain.length[1]);
    let caption = &rep.caption;
    let w = &rep.world;
    let last = Snapshot {
        number: 0,
        time: w.time,
        table: snapshot_table(w),
        particles: (s.output.vtk || s.output.lammps_dump || s.output.lammps_data)
            .then(|| ParticleRows::of_world(w, s.particles.density)),
    };
    write_snapshot(dir, "snapshot", &last, caption, (lx, ly), &s.output)?;
    let fspec =
        |csv: &str, title: &str, x: &str, xl: &str, yl: &str, curves: &[(&str, &str, bool)]| {
            FigureSpec::xy(csv, title, caption, x, xl, yl, curves)
        };
    let io = StudyError::Io;
    // The time series with the target count beside the particle count
    // (the file streamed during the run, written whole), drawn as four
    // panels of what the CSV holds.
    let ts = time_series_table(&rep.series, r);
    let panel = |title: &str, yl: &str, curves: &[(&str, &str, bool)]| {
        FigureSpec::xy("time_series.csv", title, "", "t", "t [s]", yl, curves)
    };
    FigureSpec::panels(
        "time_series.csv",
        "Time series of the box",
        caption,
        vec![
            panel(
                "(a) particles in the box",
                "count",
                &[
                    ("particles", "particles", false),
                    ("particles_target", "target ρv V_box/V_p", false),
                ],
            ),
            panel(
                "(b) kinetic energy of the box particles",
                "E_kin [J]",
                &[("kinetic_energy", "kinetic energy", false)],
            ),
            panel(
                "(c) contacts per particle",
                "contacts per particle",
                &[("contacts_per_particle", "contacts per particle", false)],
            ),
            panel(
                "(d) largest overlap",
                "δ_max / r",
                &[("max_overlap_ratio", "largest overlap δ/r", false)],
            ),
        ],
    )
    .write_all(dir, "time_series", &ts)
    .map_err(io)?;
    let res = &rep.mixing;
    let mut lam = CsvTable::new(&["x", "lambda", "lambda_stderr", "lambda_fit", "dispersion"]);
    for sl in &res.slices {
        lam.push(vec![
            sl.x,
            sl.lambda,
            sl.lambda_stderr,
            res.mixing_intercept + res.mixing_slope * sl.x,
            sl.dispersion.coefficient,
        ]);
    }
    fspec(
        "lambda.csv",
        "Mixing zone Λ(x)",
        "x",
        "x [mm]",
        "Λ",
        &[
            ("lambda", "Λ (particles, ± standard error)", true),
            ("lambda_fit", "linear fit (Λ < 0.9 n_s)", false),
        ],
    )
    .with_errors(&[("lambda", "lambda_stderr")])
    .grouped(&[("lambda", "particles"), ("lambda_fit", "particles")])
    .x_in_mm()
    .write_all(dir, "lambda", &lam)
    .map_err(io)?;
    if !res.slices.is_empty() {
        let mid = res.slices.len() / 2;
        let last = res.slices.len() - 1;
        let mut mu = CsvTable::new(&["y", "mu_mid", "mu_last", "rho1_mid", "rho2_mid"]);
        for k in 0..s.analysis.boxes {
            let y = (k as f64 + 0.5) * ly / s.analysis.boxes as f64;
            let r1 = res.slices[mid].rho1[k];
            mu.push(vec![
                y,
                res.slices[mid].mu[k],
                res.slices[last].mu[k],
                r1,
                1.0 - r1,
            ]);
        }
        fspec(
            "mu.csv",
            &format!(
                "µ_i across slices x = {:.2} mm and {:.2} mm",
                res.slices[mid].x * 1e3,
                res.slices[last].x * 1e3
            ),
            "y",
            "y [mm]",
            "µ_i, ρ_i,k",
            &[
                ("mu_mid", "µ (centre slice)", true),
                ("mu_last", "µ (last slice)", true),
                ("rho1_mid", "ρ_i,1 centre", false),
                ("rho2_mid", "ρ_i,2 centre", false),
            ],
        )
        .x_in_mm()
        .write_all(dir, "mu", &mu)
        .map_err(io)?;
    }
    let mut f = fspec(
        "msd.csv",
        "Lateral MSD of particles since entry",
        "t",
        "t [s]",
        "⟨Δy²⟩ [m²]",
        &[
            ("msd", "particles", true),
            ("tracers", "fluid tracers (same model)", false),
            ("ballistic", "fluid ballistic σ_u² t²", false),
        ],
    );
    f.log_x = true;
    f.log_y = true;
    f.write_all(dir, "msd", &rep.msd).map_err(io)?;
    let mut cols = vec![("g_contact", "g(σ): pair correlation at contact", true)];
    if D == 2 {
        cols.push(("psi6_local", "mean |ψ6| (local hexatic order)", true));
        cols.push(("psi6_global", "|⟨ψ6⟩| (global hexatic order)", true));
    }
    FigureSpec::xy(
        "structure.csv",
        "Structure along the channel: g(σ) against a uniform arrangement (1), hexatic order ψ6",
        caption,
        "x",
        "x [mm]",
        "g(σ), ψ6 [-]",
        &cols,
    )
    .x_in_mm()
    .write_all(dir, "structure", &rep.structure)
    .map_err(io)?;
    if let Some(tab) = &rep.flux {
        FigureSpec::xy(
            "flux_profile.csv",
            "Particle flux through the outflow face against ρv u(y)/V_p",
            caption,
            "y",
            "y [mm]",
            "particles per second",
            &[
                ("flux_measured", "measured", true),
                ("flux_expected", "ρv ū/V_p", false),
            ],
        )
        .x_in_mm()
        .write_all(dir, "flux_profile", tab)
        .map_err(io)?;
    }
    if let Some(p) = &rep.pde {
        FigureSpec::xy(
            "lambda_compare.csv",
            "Λ(x): particles and the PDE",
            caption,
            "x",
            "x [mm]",
            "Λ",
            &[
                ("lambda_particles", "particles", true),
                (
                    "lambda_pde_fitted",
                    "PDE, D fitted from the particles",
                    false,
                ),
                ("lambda_pde_taylor", "PDE, D = D_E (Taylor)", false),
                ("lambda_pde_eddy", "PDE, D = ν_t/Sc_t (duct scenes)", false),
            ],
        )
        .with_errors(&[("lambda_particles", "lambda_particles_stderr")])
        .x_in_mm()
        .write_all(dir, "lambda_compare", &p.lambda)
        .map_err(io)?;
        FigureSpec::xy(
            "profile_compare.csv",
            &format!("ρ_i,1 across the slice x = {:.2} mm", p.profile_x * 1e3),
            caption,
            "y",
            "y [mm]",
            "ρ_i,1",
            &[
                ("rho1_particles", "particles", true),
                ("rho1_pde_fitted", "PDE, D fitted", false),
                ("rho1_pde_taylor", "PDE, D_E", false),
            ],
        )
        .x_in_mm()
        .write_all(dir, "profile_compare", &p.profile)
        .map_err(io)?;
    }
    Ok(())
}
