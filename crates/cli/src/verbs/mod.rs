//! The verbs: argument definitions and the call into the study library.

pub mod check;
pub mod figures;
pub mod keys;
pub mod params;
pub mod studies;
