//! The ductmix scene: a TOML file that describes one simulation.
//!
//! * [`schema`]: the serde structs (the registry of every model name);
//! * [`admission`]: the memory and work a scene will need, before they are spent;
//! * [`load`]: parsing, with `--set key.path=value` overrides and typo hints;
//! * [`resolve`]: validation of the rules that span several fields and the
//!   derived parameters (Table I, masses, contact time, step, counts).

pub mod admission;
pub mod load;
pub mod resolve;
pub mod schema;

pub use load::{SceneError, apply_override, load_scene_file, parse_scene, valid_paths};
pub use resolve::{AUTO_MIN_RATIO, DuctFlowResolved, Resolved, Stepping, resolve};
pub use schema::*;
