//! Headless integration tests of the plugins: an app with `MinimalPlugins`, assets, meshes and
//! transforms, one file per concept.

mod budget;
mod churn;
mod common;
mod handles;
mod lifecycle;
mod pose_blend;
mod rebuild;
mod settings;
mod sharing;
mod skinned;
mod soak;
mod subspace;
