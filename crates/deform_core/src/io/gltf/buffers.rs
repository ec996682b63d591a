//! The bytes behind a glTF file's buffers: the GLB binary chunk, `data:` URIs and external files
//! beside the file. Each is checked against its declared `byteLength`, and an external file is
//! read up to that length only (so a URI naming a huge file reads no more than the buffer
//! declares). External files must be relative paths that, with every symbolic link resolved,
//! stay inside the file's folder and name a regular file (not a FIFO or a device, which could
//! block the read forever); a file that several buffers name is read once.

use std::collections::HashMap;
use std::io::Read as _;
use std::path::{Component, Path, PathBuf};
use std::rc::Rc;

use gltf::json;

use super::{base64, gerr};
use crate::io::{IoError, quote};

/// Loads every buffer of `root`, in order. `base` is the folder relative URIs resolve against;
/// without it (bytes read from memory), a buffer in an external file is an error.
pub(super) fn load(
    root: &json::Root,
    base: Option<&Path>,
    mut blob: Option<Vec<u8>>,
) -> Result<Vec<Rc<Vec<u8>>>, IoError> {
    let mut declared = Vec::with_capacity(root.buffers.len());
    // external files: each resolved once, read once, up to the longest length any buffer
    // naming it declares
    let mut files: HashMap<PathBuf, usize> = HashMap::new();
    let mut external: Vec<Option<PathBuf>> = Vec::with_capacity(root.buffers.len());
    for (k, buffer) in root.buffers.iter().enumerate() {
        let length = usize::try_from(buffer.byte_length.0).map_err(|_| {
            gerr(format!(
                "buffer {k}: byteLength {} is too large",
                buffer.byte_length.0
            ))
        })?;
        declared.push(length);
        external.push(match buffer.uri.as_deref() {
            Some(uri) if !uri.starts_with("data:") => {
                let what = format!("buffer {k}");
                let base = base.ok_or_else(|| {
                    gerr(format!(
                        "{what} is in the external file {}; only self-contained glTF (GLB, or embedded buffers) can be read from memory",
                        quote(uri)
                    ))
                })?;
                let path = resolve(&what, uri, base)?;
                let longest = files.entry(path.clone()).or_default();
                *longest = (*longest).max(length);
                Some(path)
            }
            _ => None,
        });
    }
    let mut read: HashMap<PathBuf, Rc<Vec<u8>>> = HashMap::with_capacity(files.len());
    for (path, length) in files {
        let data = read_regular(&path, length)?;
        read.insert(path, Rc::new(data));
    }
    let mut out = Vec::with_capacity(root.buffers.len());
    for (k, buffer) in root.buffers.iter().enumerate() {
        let data =
            match (&external[k], buffer.uri.as_deref()) {
                (Some(path), _) => read[path].clone(),
                (None, None) => Rc::new(blob.take().ok_or_else(|| {
                    gerr(format!(
                        "buffer {k} has no uri, and the file has no (further) binary chunk"
                    ))
                })?),
                (None, Some(uri)) => {
                    let (_, payload) = uri.split_once(";base64,").ok_or_else(|| {
                        gerr(format!("buffer {k}: a data URI that is not base64"))
                    })?;
                    Rc::new(base64::decode(payload).ok_or_else(|| {
                        gerr(format!("buffer {k}: malformed base64 in its data URI"))
                    })?)
                }
            };
        if data.len() < declared[k] {
            return Err(gerr(format!(
                "buffer {k} declares {} bytes but holds {}",
                declared[k],
                data.len()
            )));
        }
        out.push(data);
    }
    Ok(out)
}

/// The files outside a glTF document that it refers to (buffers and images with a relative URI),
/// each resolved as the reader resolves it, symbolic links followed; URIs that do not resolve
/// (missing, or outside `base`) are left out, since a read refuses them anyway.
pub(super) fn external_files(root: &json::Root, base: &Path) -> Vec<PathBuf> {
    let uris = root
        .buffers
        .iter()
        .filter_map(|b| b.uri.as_deref())
        .chain(root.images.iter().filter_map(|i| i.uri.as_deref()))
        .filter(|uri| !uri.starts_with("data:"));
    let mut out: Vec<PathBuf> = uris
        .filter_map(|uri| resolve("an external file", uri, base).ok())
        .collect();
    out.sort();
    out.dedup();
    out
}

/// The file a relative `uri` names inside the folder `base`: percent-decoded, with `.` and named
/// components only, and with symbolic links resolved still inside `base` (canonical paths
/// compared), and a regular file.
fn resolve(what: &str, uri: &str, base: &Path) -> Result<PathBuf, IoError> {
    let relative =
        percent_decode(uri).ok_or_else(|| gerr(format!("{what}: malformed URI {}", quote(uri))))?;
    let rel = Path::new(&relative);
    let outside = || {
        gerr(format!(
            "{what}: {} is not a relative path inside the file's folder",
            quote(uri)
        ))
    };
    if uri.contains("://")
        || rel
            .components()
            .any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
    {
        return Err(outside());
    }
    let joined = base.join(rel);
    let io = |path: &Path, source| IoError::Io {
        path: path.to_owned(),
        source,
    };
    let folder = base
        .canonicalize()
        .or_else(|e| {
            // the current folder, named by an empty path
            if base.as_os_str().is_empty() {
                Path::new(".").canonicalize()
            } else {
                Err(e)
            }
        })
        .map_err(|e| io(base, e))?;
    let path = joined.canonicalize().map_err(|e| io(&joined, e))?;
    if !path.starts_with(&folder) {
        return Err(gerr(format!(
            "{what}: {} leaves the file's folder (through a symbolic link, to {})",
            quote(uri),
            path.display()
        )));
    }
    // checked before the file is opened: opening a FIFO would wait for a writer
    let meta = std::fs::metadata(&path).map_err(|e| io(&path, e))?;
    if !meta.is_file() {
        return Err(gerr(format!(
            "{what}: {} is not a regular file",
            quote(uri)
        )));
    }
    Ok(path)
}

/// The first `declared` bytes of the regular file `path` (checked again once open).
fn read_regular(path: &Path, declared: usize) -> Result<Vec<u8>, IoError> {
    let io = |source| IoError::Io {
        path: path.to_owned(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if !meta.is_file() {
        return Err(gerr(format!("{} is not a regular file", path.display())));
    }
    let mut data = Vec::with_capacity(declared.min(meta.len() as usize));
    file.take(declared as u64)
        .read_to_end(&mut data)
        .map_err(io)?;
    Ok(data)
}

/// `%XX` escapes decoded; `None` when an escape is malformed or the result is not UTF-8.
fn percent_decode(uri: &str) -> Option<String> {
    let bytes = uri.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut k = 0;
    while k < bytes.len() {
        if bytes[k] == b'%' {
            let hex = std::str::from_utf8(bytes.get(k + 1..k + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            k += 3;
        } else {
            out.push(bytes[k]);
            k += 1;
        }
    }
    String::from_utf8(out).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percent_escapes_decode_and_bad_ones_are_refused() {
        assert_eq!(percent_decode("a%20b.bin").as_deref(), Some("a b.bin"));
        assert_eq!(percent_decode("a%2").as_deref(), None);
        assert_eq!(percent_decode("a%zz").as_deref(), None);
    }
}
