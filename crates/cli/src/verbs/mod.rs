pub mod bench;
pub mod check;
pub mod figures;
pub mod params;
pub mod pde;
pub mod run;
pub mod sweep;
pub mod tracers;
