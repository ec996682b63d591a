//! What the deformation and pose-blend plugins both use: work on the async compute pool
//! (`job`), time and frame budgets (`budget`), and the way a written shape reaches the GPU
//! (`upload`, and with the `render` feature `render`, the copy into the renderer's buffers).

pub(crate) mod budget;
pub(crate) mod job;
#[cfg(feature = "render")]
pub(crate) mod render;
pub(crate) mod upload;
