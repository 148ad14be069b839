//! `ductmix`: the command-line front end.
//!
//! Exit codes: 0 success, 2 bad input, 3 numerical failure.

mod common;
mod verbs;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(name = "ductmix", version, about = "DEM particles mixing in turbulent duct flow", long_about = None)]
struct Cli {
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    verb: Verb,
}

#[derive(Subcommand, Debug)]
enum Verb {
    /// Validate a scene, print it resolved and list the effects that are on.
    Check {
        scene: PathBuf,
        /// Override a scene value: --set key.path=value (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// Print the paper's Table I and the derived parameters.
    Params {
        /// Print a JSON array instead of the table.
        #[arg(long)]
        json: bool,
        /// Take the fluid, particle and duct data from a scene (default: the paper's).
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// Run free tracers of the stochastic model and write their statistics.
    Tracers(verbs::tracers::TracerArgs),
    /// Run a particle scene to the end.
    Run(verbs::run::RunArgs),
    /// Solve the advection-diffusion equation (eq. 29) on a scene's box.
    Pde(verbs::pde::PdeArgs),
    /// Solve the duct mean flow of a scene (laminar, mixing-length, k-ε).
    Flow(verbs::flow::FlowArgs),
    /// Parameter sweeps: plan, run (one shard), merge.
    Sweep(verbs::sweep::SweepArgs),
    /// The paper's figures (Figs. 1-6 and the displacement figure) from the
    /// sweeps of a paper set, in one command.
    Paper(verbs::paper::PaperArgs),
    /// Re-render a run's figures from its CSVs.
    Figures { dir: PathBuf },
    /// Work-precision studies: error of headline numbers against wall time.
    Accuracy(verbs::accuracy::AccuracyArgs),
    /// Benchmarks (tracers, dem, effects, pde, flow, memory, or all).
    Bench(verbs::bench::BenchArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Some(n) = cli.threads {
        if n == 0 {
            eprintln!("error: invalid value for `--threads` = 0: must be >= 1");
            return ExitCode::from(2);
        }
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global();
    }
    let result = match cli.verb {
        Verb::Check { scene, set } => verbs::check::check(&scene, &set),
        Verb::Params { json, scene, set } => verbs::params::params(json, scene.as_deref(), &set),
        Verb::Tracers(a) => verbs::tracers::tracers(a),
        Verb::Run(a) => verbs::run::run(a),
        Verb::Pde(a) => verbs::pde::pde(a),
        Verb::Flow(a) => verbs::flow::flow(a),
        Verb::Sweep(a) => verbs::sweep::sweep(a),
        Verb::Paper(a) => verbs::paper::paper(a),
        Verb::Figures { dir } => verbs::figures::figures(&dir),
        Verb::Bench(a) => verbs::bench::bench(a),
        Verb::Accuracy(a) => verbs::accuracy::accuracy(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.code() as u8)
        }
    }
}
