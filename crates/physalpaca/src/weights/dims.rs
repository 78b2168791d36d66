// The compiled dimensions of the feature network (docs/weights.md); shared
// by the crate, its weights parser and `build.rs` through `include!`.

/// Version of the weights contract (`docs/weights.md`) this build reads.
pub const FORMAT_VERSION: u64 = 1;
/// Network input width: `[v, sin θ, cos θ, ω, F]`.
pub const INPUT: usize = 5;
/// Width of both hidden layers.
pub const HIDDEN: usize = 64;
/// Learned features per output row: Φ_net is 4 × `N_PHI`.
pub const N_PHI: usize = 32;
