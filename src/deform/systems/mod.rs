//! The plugin's systems, one file per [`DeformSystems`](super::DeformSystems) set.

pub(crate) mod prepare;
pub(crate) mod solve;
pub(crate) mod sync;
pub(crate) mod write_back;
