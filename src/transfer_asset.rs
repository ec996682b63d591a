//! Deformation transfer as an asset-processing step (cargo feature `transfer_asset`).
//!
//! A `.transfer` recipe (see [`deform_core::transfer_recipe`]) names a source character, its poses,
//! a target and, for a target with other connectivity, marker pairs:
//!
//! ```text
//! source: horse-reference.obj
//! pose: horse-01.obj
//! pose: horse-02.obj
//! target: camel-reference.obj
//! markers: horse_camel.cons
//! ```
//!
//! [`TransferRecipeLoader`] loads it as a [`PoseSet`]: the target at rest (pose 0) and one
//! transferred pose per `pose:` line, in the target file's vertex order, ready for
//! [`PoseBlend`](crate::pose_blend::PoseBlend). With `AssetMode::Processed`, the registered
//! [`TransferProcessor`] (Bevy's [`LoadTransformAndSave`]) runs the transfer once when the asset
//! processor sees the recipe and saves the poses with [`PoseSetSaver`], so the game only reads them
//! back ([`PoseSetLoader`], `.poses` files). The files a recipe names are read through the asset
//! server, relative to the recipe.

use std::collections::HashMap;

use bevy::asset::io::{Reader, Writer};
use bevy::asset::processor::LoadTransformAndSave;
use bevy::asset::saver::{AssetSaver, SavedAsset};
use bevy::asset::transformer::IdentityAssetTransformer;
use bevy::asset::{AssetLoader, AssetPath, AsyncWriteExt, LoadContext};
use bevy::prelude::*;
use deform_core::transfer_recipe::{RecipeError, TransferRecipe};
use thiserror::Error;

use crate::pose_blend::PoseSet;

/// Why a recipe or a saved pose set cannot be loaded.
#[derive(Debug, Error)]
pub enum TransferAssetError {
    /// Reading or writing the asset failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// The recipe is not UTF-8 text.
    #[error("the recipe is not UTF-8 text")]
    NotText,
    /// A path in the recipe is not a valid asset path.
    #[error("recipe path `{path}`: {reason}")]
    Path {
        /// The path as written.
        path: String,
        /// Why.
        reason: String,
    },
    /// The recipe, a file it names, or the transfer failed.
    #[error(transparent)]
    Recipe(#[from] RecipeError),
    /// A `.poses` file is malformed, or a pose set cannot be saved in that format
    /// ([`deform_core::io::poses`]).
    #[error(transparent)]
    Format(#[from] deform_core::io::IoError),
}

/// Loads `.transfer` recipes as [`PoseSet`]s, running the transfer.
#[derive(Debug, Default, TypePath)]
pub struct TransferRecipeLoader;

impl AssetLoader for TransferRecipeLoader {
    type Asset = PoseSet;
    type Settings = ();
    type Error = TransferAssetError;

    async fn load(
        &self,
        reader: &mut dyn Reader,
        _settings: &(),
        load_context: &mut LoadContext<'_>,
    ) -> Result<PoseSet, TransferAssetError> {
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).await?;
        let text = String::from_utf8(bytes).map_err(|_| TransferAssetError::NotText)?;
        let recipe = TransferRecipe::parse(&text)?;
        let mut files = HashMap::new();
        for file in recipe.files() {
            let path: AssetPath<'static> =
                load_context.path().resolve_embed_str(file).map_err(|e| {
                    TransferAssetError::Path {
                        path: file.to_owned(),
                        reason: e.to_string(),
                    }
                })?;
            let read = load_context.read_asset_bytes(path).await;
            files.insert(file.to_owned(), read.map_err(|e| e.to_string()));
        }
        let result = recipe.run(&mut |file| {
            files
                .get(file)
                .cloned()
                .unwrap_or_else(|| Err("not read".into()))
        })?;
        Ok(PoseSet {
            poses: std::iter::once(result.rest)
                .chain(result.poses.into_iter().map(|(_, p)| p))
                .collect(),
        })
    }

    fn extensions(&self) -> &[&str] {
        &["transfer"]
    }
}

/// Loads `.poses` files (what [`PoseSetSaver`] writes).
#[derive(Debug, Default, TypePath)]
pub struct PoseSetLoader;

impl AssetLoader for PoseSetLoader {
    type Asset = PoseSet;
    type Settings = ();
    type Error = TransferAssetError;

    async fn load(
        &self,
        reader: &mut dyn Reader,
        _settings: &(),
        _load_context: &mut LoadContext<'_>,
    ) -> Result<PoseSet, TransferAssetError> {
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).await?;
        Ok(PoseSet {
            poses: deform_core::io::poses::decode(&bytes)?,
        })
    }

    fn extensions(&self) -> &[&str] {
        &["poses"]
    }
}

/// Saves a [`PoseSet`] in the `.poses` format.
#[derive(Debug, Default, TypePath)]
pub struct PoseSetSaver;

impl AssetSaver for PoseSetSaver {
    type Asset = PoseSet;
    type Settings = ();
    type OutputLoader = PoseSetLoader;
    type Error = TransferAssetError;

    async fn save(
        &self,
        writer: &mut Writer,
        asset: SavedAsset<'_, '_, PoseSet>,
        _settings: &(),
        _asset_path: AssetPath<'_>,
    ) -> Result<(), TransferAssetError> {
        writer
            .write_all(&deform_core::io::poses::encode(&asset.get().poses)?)
            .await?;
        Ok(())
    }
}

/// The asset processor of `.transfer` recipes: load (run the transfer), save the poses.
pub type TransferProcessor =
    LoadTransformAndSave<TransferRecipeLoader, IdentityAssetTransformer<PoseSet>, PoseSetSaver>;

/// Registers the loaders and the processor.
/// The `.transfer` recipe and `.poses` loaders, and the recipe's asset processor (which needs
/// [`PoseBlendPlugin`](crate::pose_blend::PoseBlendPlugin) or another registration of the
/// [`PoseSet`] asset). Part of [`DeformPlugins`](crate::DeformPlugins).
#[derive(Debug, Clone, Copy, Default)]
pub struct TransferAssetPlugin;

impl Plugin for TransferAssetPlugin {
    fn build(&self, app: &mut App) {
        crate::pose_blend::init_pose_sets(app);
        register(app);
    }
}

fn register(app: &mut App) {
    app.register_asset_loader(TransferRecipeLoader)
        .register_asset_loader(PoseSetLoader)
        .register_asset_processor::<TransferProcessor>(PoseSetSaver.into())
        .set_default_asset_processor::<TransferProcessor>("transfer");
}
