//! [`ReducedModel`]: a saved reduced model of [`BlendMethod::Reduced`](super::BlendMethod::Reduced)
//! (what `deform interpolate --method reduced --save-model M` and
//! [`PoseBlendState::reduced_model_bytes`](super::PoseBlendState::reduced_model_bytes) write),
//! as an asset, so that a level loads the model its build step made instead of building it again.

use std::sync::Arc;

use bevy::asset::io::Reader;
use bevy::asset::{AssetLoader, LoadContext};
use bevy::prelude::*;

/// A saved reduced model's bytes, checked against the poses it is used with only when a
/// [`PoseBlend`](super::PoseBlend) takes it up ([`PoseBlend::reduced_model`]): a model made for
/// other poses, truncated or with non-finite values is refused there (a
/// [`PoseBlendFailed`](super::PoseBlendFailed) with stage `ReducedModel`) and the model is built
/// instead.
///
/// [`PoseBlend::reduced_model`]: super::PoseBlend::reduced_model
#[derive(Asset, TypePath, Debug, Clone)]
pub struct ReducedModel {
    bytes: Arc<[u8]>,
}

impl ReducedModel {
    /// A model from the bytes of a saved one.
    pub fn new(bytes: impl Into<Arc<[u8]>>) -> Self {
        Self {
            bytes: bytes.into(),
        }
    }

    /// The saved model's bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    pub(super) fn shared_bytes(&self) -> Arc<[u8]> {
        self.bytes.clone()
    }
}

/// Loads `.reduced` files as [`ReducedModel`]s (the bytes as they are; they are checked when a
/// blend takes them up).
#[derive(Debug, Default, TypePath)]
pub struct ReducedModelLoader;

impl AssetLoader for ReducedModelLoader {
    type Asset = ReducedModel;
    type Settings = ();
    type Error = std::io::Error;

    async fn load(
        &self,
        reader: &mut dyn Reader,
        _settings: &(),
        _load_context: &mut LoadContext<'_>,
    ) -> Result<ReducedModel, std::io::Error> {
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).await?;
        Ok(ReducedModel::new(bytes))
    }

    fn extensions(&self) -> &[&str] {
        &["reduced"]
    }
}
