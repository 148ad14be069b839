//! Foundations shared by every ductmix crate.
//!
//! * [`params`]: the paper's parameters (Table I) computed from Rλ and the duct data;
//! * [`rng`]: a counter-based random stream per entity, so that results do not
//!   depend on the thread count and a stream needs 16 bytes of state;
//! * [`error`]: the three outcomes a run reports (success, bad input, numerical failure);
//! * [`output`]: atomic file writes (temporary name, sync, rename);
//! * [`space`]: the small amount of geometry that depends on the dimension.

pub mod error;
pub mod grid;
pub mod output;
pub mod params;
pub mod rng;
pub mod space;

pub use error::{InputError, NumericalFailure};
pub use params::{DuctGeometry, FlowParameters, ModelConstants};
pub use rng::CounterRng;

/// The program version, written into every manifest and figure caption.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
