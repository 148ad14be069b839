//! The verbs that run a study: their arguments and the mapping onto the
//! library's options. Each verb prints what the study hands back.

use crate::common::CliError;
use clap::{Args, Subcommand, ValueEnum};
use ductmix_study::RunControl;
use std::path::PathBuf;

/// The scene, output and override arguments shared by the scene verbs.
#[derive(Args, Debug, Clone)]
pub struct SceneOut {
    /// The scene file (TOML).
    pub scene: PathBuf,
    /// The output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Override a scene value: --set key.path=value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Overwrite an --out directory that holds another configuration's results.
    #[arg(long)]
    pub force: bool,
}

#[derive(Args, Debug)]
pub struct RunArgs {
    /// The scene (with --resume: optional, and checked against the checkpoint's).
    pub scene: Option<PathBuf>,
    /// The output directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override a scene value: --set key.path=value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Overwrite an --out directory that holds another scene's results.
    #[arg(long)]
    pub force: bool,
    /// Continue the run in DIR from its latest checkpoint (bit-identical to
    /// an uninterrupted run, at any thread count).
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// Wall-clock seconds between checkpoints (overrides output.checkpoint_interval).
    #[arg(long, value_name = "SECONDS")]
    pub checkpoint_every: Option<f64>,
}

/// `ductmix run`; `speaks`: whether this process prints the headline (not
/// the ranks other than 0 of a run split over MPI ranks).
pub fn run(a: RunArgs, ctl: &RunControl, speaks: bool) -> Result<(), CliError> {
    let ctl = RunControl {
        checkpoint_every: a.checkpoint_every,
        ..*ctl
    };
    let o = ductmix_study::RunOptions {
        scene: a.scene,
        out: a.out,
        set: a.set,
        force: a.force,
        resume: a.resume,
    };
    let outcome = ductmix_study::run_scene(&o, &ctl)?;
    if speaks {
        say!("{}", outcome.headline);
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct FlowArgs {
    #[command(flatten)]
    pub scene: SceneOut,
    /// Also write the fields as legacy VTK (fields.vtk) for ParaView.
    #[arg(long)]
    pub vtk: bool,
}

pub fn flow(a: FlowArgs, ctl: &RunControl) -> Result<(), CliError> {
    let o = ductmix_study::flow::FlowOptions {
        scene: a.scene.scene,
        out: a.scene.out,
        set: a.scene.set,
        force: a.scene.force,
        vtk: a.vtk,
    };
    say!("{}", ductmix_study::flow::flow(&o, ctl)?);
    Ok(())
}

#[derive(Args, Debug)]
pub struct PdeArgs {
    #[command(flatten)]
    pub scene: SceneOut,
}

pub fn pde(a: PdeArgs, ctl: &RunControl) -> Result<(), CliError> {
    let o = ductmix_study::pde::PdeOptions {
        scene: a.scene.scene,
        out: a.scene.out,
        set: a.scene.set,
        force: a.scene.force,
    };
    say!("{}", ductmix_study::pde::pde(&o, ctl)?);
    Ok(())
}

/// The integrators of eq. 12.
#[derive(ValueEnum, Debug, Clone, Copy)]
pub enum IntegratorArg {
    /// Exact frozen-coefficient update (the default).
    Exact,
    /// Euler–Maruyama, Itô reading (a reference).
    EulerIto,
    /// Euler–Heun, Stratonovich reading (a reference).
    EulerStratonovich,
}

#[derive(Args, Debug)]
pub struct TracerArgs {
    /// Rλ (the paper's duct and air give σ_u, ⟨ε⟩ by eqs. 13-16).
    #[arg(long = "rl", default_value_t = 1000.0)]
    pub r_lambda: f64,
    /// 2 or 3.
    #[arg(long, default_value_t = 3)]
    pub dimension: usize,
    /// Number of free tracers.
    #[arg(long, default_value_t = 20_000)]
    pub tracers: usize,
    /// Simulated time [s]; default 5 T_L(⟨ε⟩).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Step [s]; default 0.2 t_η(⟨ε⟩).
    #[arg(long)]
    pub step: Option<f64>,
    /// The integrator.
    #[arg(long, value_enum, default_value = "exact")]
    pub integrator: IntegratorArg,
    /// The seed of every random stream.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite an --out directory that holds another configuration.
    #[arg(long)]
    pub force: bool,
    /// Continue from the checkpoint in --out (the same arguments are required:
    /// a different configuration is refused with the differing keys named).
    #[arg(long)]
    pub resume: bool,
    /// Wall-clock seconds between checkpoints.
    #[arg(long, value_name = "SECONDS", default_value_t = 300.0)]
    pub checkpoint_every: f64,
}

pub fn tracers(a: TracerArgs, ctl: &RunControl) -> Result<(), CliError> {
    use ductmix_turbulence::Integrator;
    let o = ductmix_study::tracers::TracerOptions {
        r_lambda: a.r_lambda,
        dimension: a.dimension,
        tracers: a.tracers,
        duration: a.duration,
        step: a.step,
        integrator: match a.integrator {
            IntegratorArg::Exact => Integrator::Exact,
            IntegratorArg::EulerIto => Integrator::EulerIto,
            IntegratorArg::EulerStratonovich => Integrator::EulerStratonovich,
        },
        seed: a.seed,
        out: a.out,
        force: a.force,
        resume: a.resume,
        checkpoint_every: a.checkpoint_every,
    };
    say!("{}", ductmix_study::tracers::tracers(&o, ctl)?);
    Ok(())
}

#[derive(Args, Debug)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub action: SweepAction,
}

#[derive(Subcommand, Debug)]
pub enum SweepAction {
    /// Print the ordered case list and its count.
    Plan {
        /// The sweep file (TOML).
        sweep: PathBuf,
    },
    /// Run one share of the cases into DIR/cases/.
    Run {
        /// The sweep file (TOML).
        sweep: PathBuf,
        /// The sweep's folder.
        #[arg(long)]
        out: PathBuf,
        /// I/N (I from 0); default from the Slurm array variables, else 0/1.
        #[arg(long)]
        shard: Option<String>,
    },
    /// Collect the cases of DIR in plan order: tables, figures, missing and failed cases.
    Merge {
        /// The sweep's folder.
        dir: PathBuf,
    },
    /// Compare two values of one axis over paired seeds (equivalence with
    /// Holm's correction): writes DIR/equivalence.md and .json, prints the table.
    Compare {
        /// The sweep's folder.
        dir: PathBuf,
        /// The axis whose values are compared.
        #[arg(long, default_value = "time.scheme")]
        axis: String,
        /// The reference value of the axis.
        #[arg(long, default_value = "fixed")]
        base: String,
        /// The value compared with it.
        #[arg(long, default_value = "multi-rate")]
        other: String,
    },
}

pub fn sweep(a: SweepArgs, ctl: &RunControl) -> Result<(), CliError> {
    use ductmix_study::sweep;
    match a.action {
        SweepAction::Plan { sweep: file } => {
            let p = sweep::plan(&file)?;
            for c in &p.cases {
                let axes: Vec<String> = c.axes.iter().map(|(k, v)| format!("{k}={v}")).collect();
                say!("{:>5}  {}  {}", c.index, c.id, axes.join(" "));
            }
            say!("{} cases", p.cases.len());
        }
        SweepAction::Run {
            sweep: file,
            out,
            shard,
        } => {
            let shard = sweep::shard_of(shard.as_deref())?;
            sweep::run_shard(&file, &out, shard, ctl)?;
        }
        SweepAction::Merge { dir } => say!("{}", sweep::merge(&dir)?),
        SweepAction::Compare {
            dir,
            axis,
            base,
            other,
        } => {
            let c = ductmix_study::compare::compare(&dir, &axis, &base, &other)?;
            let md = c.markdown();
            ductmix_core::output::write_atomic(&dir.join("equivalence.md"), md.as_bytes())
                .map_err(|e| CliError::Io(e.to_string()))?;
            let js = serde_json::to_string_pretty(&c.to_json())
                .map_err(|e| CliError::Io(e.to_string()))?;
            ductmix_core::output::write_atomic(&dir.join("equivalence.json"), js.as_bytes())
                .map_err(|e| CliError::Io(e.to_string()))?;
            print!("{md}");
            say!(
                "{} comparisons: {}",
                c.rows.len(),
                if c.all_equivalent() {
                    "all equivalent (Holm, family-wise α = 0.05)"
                } else {
                    "SOME DIFFER (Holm, family-wise α = 0.05)"
                }
            );
        }
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct PaperArgs {
    /// The paper set: which sweeps make the figures, and at what scale.
    #[arg(default_value = "configs/paper/reduced.toml")]
    pub set: PathBuf,
    /// The folder of the paper's sweeps and figures.
    #[arg(long)]
    pub out: PathBuf,
    /// Only merge and draw from the sweeps already in DIR (run nothing).
    #[arg(long)]
    pub figures_only: bool,
}

pub fn paper(a: PaperArgs, ctl: &RunControl) -> Result<(), CliError> {
    let o = ductmix_study::paper::PaperOptions {
        set: ductmix_core::config_file(&a.set),
        out: a.out,
        figures_only: a.figures_only,
    };
    say!("{}", ductmix_study::paper::paper(&o, ctl)?);
    Ok(())
}

/// The components of the work-precision study.
#[derive(ValueEnum, Debug, Clone, Copy)]
pub enum ComponentArg {
    Tracers,
    Statistics,
    Flow,
    Pde,
    Particles,
    All,
}

#[derive(Args, Debug)]
pub struct AccuracyArgs {
    /// The study's folder.
    #[arg(long)]
    pub out: PathBuf,
    /// The component whose ladders run.
    #[arg(long, value_enum, default_value = "all")]
    pub component: ComponentArg,
    /// Tiny ladders: checks that the study works, not what it finds.
    #[arg(long)]
    pub smoke: bool,
    /// The particle scene of the particle ladders.
    #[arg(long, default_value = "configs/paper-2d.toml")]
    pub scene: PathBuf,
    /// Rλ values of the particle ladders.
    #[arg(long, value_delimiter = ',', default_value = "1000,300")]
    pub r_lambda: Vec<f64>,
    /// Overwrite a folder that holds another study's results.
    #[arg(long)]
    pub force: bool,
    /// Recompute the figures and the summary from the directory's
    /// accuracy-<component>.csv without running anything.
    #[arg(long)]
    pub reevaluate: bool,
}

pub fn accuracy(a: AccuracyArgs, ctl: &RunControl) -> Result<(), CliError> {
    use ductmix_study::accuracy::Component;
    let o = ductmix_study::accuracy::AccuracyOptions {
        out: a.out,
        component: match a.component {
            ComponentArg::Tracers => Component::Tracers,
            ComponentArg::Statistics => Component::Statistics,
            ComponentArg::Flow => Component::Flow,
            ComponentArg::Pde => Component::Pde,
            ComponentArg::Particles => Component::Particles,
            ComponentArg::All => Component::All,
        },
        smoke: a.smoke,
        scene: ductmix_core::config_file(&a.scene),
        r_lambda: a.r_lambda,
        force: a.force,
        reevaluate: a.reevaluate,
    };
    print!("{}", ductmix_study::accuracy::accuracy(&o, ctl)?);
    Ok(())
}

/// The benchmarks.
#[derive(ValueEnum, Debug, Clone, Copy)]
pub enum BenchArg {
    Tracers,
    Dem,
    Effects,
    Pde,
    Flow,
    Memory,
    Multirate,
    Busy,
    /// One run over MPI ranks against one process and LAMMPS (needs the `mpi` build).
    Mpi,
    All,
}

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// What to benchmark.
    #[arg(value_enum, default_value = "all")]
    pub what: BenchArg,
    /// Tiny sizes: checks that the benchmark works, not how fast.
    #[arg(long)]
    pub smoke: bool,
    /// Timed repetitions (the median is printed).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// LAMMPS rates measured in the same sitting (lines `lmp CASE ranks=N ...
    /// particle_steps_per_s=R`), for the ratios (default: the recorded figures).
    #[arg(long)]
    pub lammps: Option<PathBuf>,
    /// Run LAMMPS itself alternately with ductmix, N rounds per case and
    /// thread count, and compare the best round of each.
    #[arg(long, value_name = "N")]
    pub lammps_rounds: Option<usize>,
    /// Only this workload: a DEM case (e.g. 3d-phi0.2-U0.01) or a multi-rate case (rl50, rl100, ..., rl1000, 3d-rl100, 3d-rl150, 3d-dense-rl100).
    #[arg(long)]
    pub case: Option<String>,
    /// Only this thread count of the DEM table (1 or 2; profiling one column).
    #[arg(long = "only-threads", value_name = "N")]
    pub only_threads: Option<usize>,
    /// The best of the repeats instead of the median (comparing two builds
    /// on a noisy machine).
    #[arg(long)]
    pub best: bool,
    /// Print the time per particle-step of each phase of the DEM step.
    #[arg(long)]
    pub profile: bool,
    /// Write the OpenFOAM case the flow benchmark compares with into DIR
    /// (with run.sh) instead of benchmarking.
    #[arg(long, value_name = "DIR")]
    pub openfoam_case: Option<PathBuf>,
    /// `bench flow`: run OpenFOAM's simpleFoam on the same case (needs
    /// Debian's `openfoam`) N times alternately with ductmix, and compare
    /// the times to the friction factor each converges to.
    #[arg(long, value_name = "N")]
    pub openfoam_rounds: Option<usize>,
    /// Another build of ductmix to alternate with this one (`bench busy`:
    /// compares two builds in one sitting).
    #[arg(long, value_name = "PATH")]
    pub binary: Option<PathBuf>,
    /// `bench mpi`: the timed steps of each measurement (default 200; 30 with --smoke).
    #[arg(long, value_name = "N")]
    pub steps: Option<usize>,
    /// `bench mpi`: the interconnect latency of the prediction [µs] (default 2, InfiniBand class).
    #[arg(long, value_name = "US", default_value_t = 2.0)]
    pub latency_us: f64,
    /// `bench mpi`: the cost per peer of an all-to-all's message posts [µs].
    #[arg(long, value_name = "US", default_value_t = 0.25)]
    pub per_peer_us: f64,
    /// `bench mpi`: the interconnect bandwidth of the prediction [GB/s] (default 10).
    #[arg(long, value_name = "GBS", default_value_t = 10.0)]
    pub bandwidth_gbs: f64,
    /// `bench mpi`: run LAMMPS at 1 and 2 ranks beside the collision workload (needs `lmp`).
    #[arg(long)]
    pub with_lammps: bool,
    /// `bench mpi`: the 3D reference workloads of `bench dem` on 1 and 2 ranks against LAMMPS
    /// on 1 and 2 ranks (its recorded figures, or run with --with-lammps), instead of the scaling
    /// study.
    #[arg(long)]
    pub reference: bool,
    /// Internal: one measurement of `bench mpi` (`collisions` or `all`), started by the driver.
    #[arg(long, value_name = "CASE", hide = true)]
    pub worker: Option<String>,
    /// Internal: boxes stacked along x (weak scaling) of a `bench mpi` worker.
    #[arg(long, default_value_t = 1, hide = true)]
    pub stack: usize,
}

pub fn bench(
    a: BenchArgs,
    ranks: Option<&std::sync::Arc<dyn ductmix_core::comm::Communicator>>,
) -> Result<(), CliError> {
    use ductmix_bench::BenchTarget as T;
    if let Some(w) = &a.worker {
        let case = ductmix_bench::mpi::MpiCase::parse(w).ok_or_else(|| {
            CliError::Input(format!(
                "invalid value for `--worker` = {w}: expected `collisions`, `all` or a 3D reference workload"
            ))
        })?;
        let steps = a.steps.unwrap_or(200);
        return ductmix_bench::mpi::worker(case, a.stack.max(1), steps, a.smoke, ranks.cloned());
    }
    if matches!(a.what, BenchArg::Mpi) {
        let o = ductmix_bench::mpi::MpiBench {
            smoke: a.smoke,
            rounds: a.repeat.max(1),
            steps: a.steps,
            lammps: a.with_lammps,
            latency: a.latency_us * 1e-6,
            per_peer: a.per_peer_us * 1e-6,
            bandwidth: a.bandwidth_gbs * 1e9,
        };
        if a.reference {
            return ductmix_bench::mpi::bench_mpi_reference(&o, cfg!(feature = "mpi"));
        }
        return ductmix_bench::mpi::bench_mpi(&o, cfg!(feature = "mpi"));
    }
    let o = ductmix_bench::BenchOptions {
        what: match a.what {
            BenchArg::Tracers => T::Tracers,
            BenchArg::Dem => T::Dem,
            BenchArg::Effects => T::Effects,
            BenchArg::Pde => T::Pde,
            BenchArg::Flow => T::Flow,
            BenchArg::Memory => T::Memory,
            BenchArg::Multirate => T::Multirate,
            BenchArg::Busy => T::Busy,
            BenchArg::Mpi => unreachable!("handled above"),
            BenchArg::All => T::All,
        },
        smoke: a.smoke,
        repeat: a.repeat,
        lammps: a.lammps,
        lammps_rounds: a.lammps_rounds,
        case: a.case,
        threads: a.only_threads,
        best: a.best,
        profile: a.profile,
        openfoam_case: a.openfoam_case,
        openfoam_rounds: a.openfoam_rounds,
        binary: a.binary,
    };
    ductmix_bench::bench(&o)
}
