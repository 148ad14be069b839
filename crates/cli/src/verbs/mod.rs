pub mod bench;
pub mod check;
pub mod figures;
pub mod params;
pub mod run;
pub mod tracers;
