//! Transfer recipes: a small text file naming a source character, its poses, a target and
//! (for a target with other connectivity) the markers, so that deformation transfer runs as an
//! asset-processing step: from a `build.rs` with [`process_file`], or through the Bevy plugin's
//! asset processor.
//!
//! ```text
//! # camel.transfer: paths relative to this file
//! source: horse-reference.obj
//! pose: horse-01.obj
//! pose: horse-02.obj
//! target: camel-reference.obj
//! markers: horse_camel.cons
//! ```
//!
//! The output is the target at rest followed by one pose per `pose:` line, named after the pose
//! files; [`process_file`] writes it as a GLB whose morph targets are the poses, which Bevy's
//! `MorphWeights` and glTF animations play back at no CPU cost.

use std::path::{Path, PathBuf};

use glam::Vec3;
use thiserror::Error;

use crate::correspondence::{Correspondence, CorrespondenceError, CorrespondenceParams};
use crate::io::{self, IoError};
use crate::transfer::{DeformationTransfer, TransferError};

/// What can go wrong with a recipe.
#[derive(Debug, Error)]
pub enum RecipeError {
    /// A line is not `key: value` with a known key.
    #[error(
        "recipe line {line}: {text} is not `source:`, `pose:`, `target:` or `markers:` and a path"
    )]
    Syntax {
        /// 1-based line.
        line: usize,
        /// The line.
        text: String,
    },
    /// A required key is missing or given twice.
    #[error("the recipe needs exactly one `{key}:` line")]
    Key {
        /// The key.
        key: &'static str,
    },
    /// The recipe names no pose.
    #[error("the recipe has no `pose:` line")]
    NoPoses,
    /// A file could not be read or parsed.
    #[error("{file}: {reason}")]
    File {
        /// The file as the recipe names it.
        file: String,
        /// What went wrong.
        reason: String,
    },
    /// The markers or correspondence failed.
    #[error(transparent)]
    Correspondence(#[from] CorrespondenceError),
    /// A transfer failed.
    #[error("{file}: {error}")]
    Transfer {
        /// The pose (or the target) as the recipe names it.
        file: String,
        /// Why.
        error: TransferError,
    },
    /// The output could not be written.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A transferred pose came out non-finite (nothing is written).
    #[error("{file}: the transferred pose has a non-finite vertex {vertex}")]
    NonFinite {
        /// The pose as the recipe names it.
        file: String,
        /// The first non-finite vertex.
        vertex: usize,
    },
}

/// A parsed recipe; paths as written (relative to the recipe).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TransferRecipe {
    /// The source at rest.
    pub source: String,
    /// The source's poses.
    pub poses: Vec<String>,
    /// The target at rest.
    pub target: String,
    /// Marker pairs, for a target with other connectivity.
    pub markers: Option<String>,
}

/// The result of a recipe: the target's triangles, its rest positions and the transferred poses.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferredPoses {
    /// The target's triangles.
    pub triangles: Vec<[u32; 3]>,
    /// The target at rest.
    pub rest: Vec<Vec3>,
    /// One `(name, positions)` per pose, in recipe order.
    pub poses: Vec<(String, Vec<Vec3>)>,
}

impl TransferRecipe {
    /// Parses the text form (`#` comments, blank lines ignored).
    pub fn parse(text: &str) -> Result<Self, RecipeError> {
        let (mut source, mut target, mut markers) = (Vec::new(), Vec::new(), Vec::new());
        let mut poses = Vec::new();
        for (k, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let syntax = || RecipeError::Syntax {
                line: k + 1,
                text: crate::io::quote(raw),
            };
            let (key, value) = line.split_once(':').ok_or_else(syntax)?;
            let value = value.trim().to_owned();
            if value.is_empty() {
                return Err(syntax());
            }
            match key.trim() {
                "source" => source.push(value),
                "pose" => poses.push(value),
                "target" => target.push(value),
                "markers" => markers.push(value),
                _ => return Err(syntax()),
            }
        }
        let one = |v: Vec<String>, key| match <[String; 1]>::try_from(v) {
            Ok([x]) => Ok(x),
            Err(_) => Err(RecipeError::Key { key }),
        };
        if markers.len() > 1 {
            return Err(RecipeError::Key { key: "markers" });
        }
        if poses.is_empty() {
            return Err(RecipeError::NoPoses);
        }
        Ok(Self {
            source: one(source, "source")?,
            target: one(target, "target")?,
            markers: markers.pop(),
            poses,
        })
    }

    /// Every file the recipe reads.
    pub fn files(&self) -> Vec<&str> {
        let mut f = vec![self.source.as_str(), self.target.as_str()];
        f.extend(self.markers.as_deref());
        f.extend(self.poses.iter().map(String::as_str));
        f
    }

    /// Runs the recipe, reading each file it names through `read`.
    pub fn run(
        &self,
        read: &mut dyn FnMut(&str) -> Result<Vec<u8>, String>,
    ) -> Result<TransferredPoses, RecipeError> {
        fn mesh(
            read: &mut dyn FnMut(&str) -> Result<Vec<u8>, String>,
            file: &str,
        ) -> Result<crate::TriMesh, RecipeError> {
            let failed = |reason: String| RecipeError::File {
                file: file.to_owned(),
                reason,
            };
            let bytes = read(file).map_err(failed)?;
            io::read_mesh_bytes(&bytes, Path::new(file))
                .map_err(|e| failed(e.to_string()))?
                .into_mesh()
                .map_err(|e| failed(e.to_string()))
        }
        let source = mesh(read, &self.source)?;
        let target = mesh(read, &self.target)?;
        let transfer = match &self.markers {
            None => DeformationTransfer::new(&source, &target),
            Some(file) => {
                let bytes = read(file).map_err(|reason| RecipeError::File {
                    file: file.clone(),
                    reason,
                })?;
                let markers =
                    crate::correspondence::parse_markers(&String::from_utf8_lossy(&bytes))?;
                let (c, _) = Correspondence::compute(
                    &source,
                    &target,
                    &markers,
                    &CorrespondenceParams::default(),
                    &mut |_| {},
                )?;
                DeformationTransfer::with_correspondence(&source, &target, &c)
            }
        }
        .map_err(|error| RecipeError::Transfer {
            file: self.target.clone(),
            error,
        })?;
        let mut ws = transfer.workspace();
        let mut poses = Vec::with_capacity(self.poses.len());
        for (k, file) in self.poses.iter().enumerate() {
            let pose = mesh(read, file)?;
            let mut out = vec![Vec3::ZERO; transfer.vertex_count()];
            transfer
                .transfer(k, pose.positions(), &mut out, &mut ws)
                .map_err(|error| RecipeError::Transfer {
                    file: file.clone(),
                    error,
                })?;
            if let Some(vertex) = out.iter().position(|p| !p.is_finite()) {
                return Err(RecipeError::NonFinite {
                    file: file.clone(),
                    vertex,
                });
            }
            let name = Path::new(file)
                .file_stem()
                .map_or_else(|| format!("pose{k}"), |s| s.to_string_lossy().into_owned());
            poses.push((name, out));
        }
        Ok(TransferredPoses {
            triangles: target.triangles().to_vec(),
            rest: target.positions().to_vec(),
            poses,
        })
    }
}

/// Runs the recipe at `recipe` (its paths relative to its folder) and writes the target with one
/// morph target per pose to `out` (`.glb` or `.gltf`). For a `build.rs`:
///
/// ```no_run
/// // build.rs
/// let out = std::path::Path::new(&std::env::var("OUT_DIR").unwrap()).join("camel.glb");
/// deform_core::transfer_recipe::process_file("assets/camel.transfer".as_ref(), &out).unwrap();
/// println!("cargo::rerun-if-changed=assets/camel.transfer");
/// ```
///
/// Nothing is written unless every pose transferred.
pub fn process_file(recipe: &Path, out: &Path) -> Result<TransferredPoses, RecipeError> {
    let text = std::fs::read_to_string(recipe).map_err(|e| RecipeError::File {
        file: recipe.display().to_string(),
        reason: e.to_string(),
    })?;
    let parsed = TransferRecipe::parse(&text)?;
    let dir: PathBuf = recipe.parent().map(Path::to_owned).unwrap_or_default();
    let result =
        parsed.run(&mut |file| std::fs::read(dir.join(file)).map_err(|e| e.to_string()))?;
    let targets: Vec<io::gltf::MorphTarget> = result
        .poses
        .iter()
        .map(|(name, positions)| io::gltf::MorphTarget {
            name: name.clone(),
            positions: positions.clone(),
        })
        .collect();
    io::gltf::write_with_targets(out, &result.rest, &result.triangles, &targets)?;
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recipes_parse_and_name_their_mistakes() {
        let r = TransferRecipe::parse(
            "# a comment\nsource: a.obj\npose: b.obj\npose: c.obj\ntarget: d.obj\n",
        )
        .unwrap();
        assert_eq!(r.poses, vec!["b.obj", "c.obj"]);
        assert_eq!(r.markers, None);
        assert!(matches!(
            TransferRecipe::parse("source: a.obj\nposes b.obj\n"),
            Err(RecipeError::Syntax { line: 2, .. })
        ));
        assert!(matches!(
            TransferRecipe::parse("source: a.obj\npose: b.obj\n"),
            Err(RecipeError::Key { key: "target" })
        ));
        assert!(matches!(
            TransferRecipe::parse("source: a.obj\ntarget: b.obj\n"),
            Err(RecipeError::NoPoses)
        ));
    }
}
