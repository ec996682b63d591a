//! The bytes behind a glTF file's buffers: the GLB binary chunk, `data:` URIs and external files
//! beside the file. Each is checked against its declared `byteLength`, and an external file is
//! read up to that length only (so a URI naming a device or a huge file reads no more than the
//! buffer declares). External files must be relative paths inside the file's folder.

use std::io::Read as _;
use std::path::{Component, Path};

use gltf::json;

use super::{base64, gerr};
use crate::io::IoError;

/// Loads every buffer of `root`, in order. `base` is the folder relative URIs resolve against;
/// without it (bytes read from memory), a buffer in an external file is an error.
pub(super) fn load(
    root: &json::Root,
    base: Option<&Path>,
    mut blob: Option<Vec<u8>>,
) -> Result<Vec<Vec<u8>>, IoError> {
    let mut out = Vec::with_capacity(root.buffers.len());
    for (k, buffer) in root.buffers.iter().enumerate() {
        let declared = usize::try_from(buffer.byte_length.0).map_err(|_| {
            gerr(format!(
                "buffer {k}: byteLength {} is too large",
                buffer.byte_length.0
            ))
        })?;
        let data = match buffer.uri.as_deref() {
            None => blob.take().ok_or_else(|| {
                gerr(format!(
                    "buffer {k} has no uri, and the file has no (further) binary chunk"
                ))
            })?,
            Some(uri) if uri.starts_with("data:") => {
                let (_, payload) = uri
                    .split_once(";base64,")
                    .ok_or_else(|| gerr(format!("buffer {k}: a data URI that is not base64")))?;
                base64::decode(payload)
                    .ok_or_else(|| gerr(format!("buffer {k}: malformed base64 in its data URI")))?
            }
            Some(uri) => read_external(k, uri, base, declared)?,
        };
        if data.len() < declared {
            return Err(gerr(format!(
                "buffer {k} declares {declared} bytes but holds {}",
                data.len()
            )));
        }
        out.push(data);
    }
    Ok(out)
}

/// `uri` as an error message shows it: at most 80 characters.
fn shown(uri: &str) -> String {
    match uri.char_indices().nth(80) {
        Some((cut, _)) => format!("{}...", &uri[..cut]),
        None => uri.to_owned(),
    }
}

fn read_external(
    k: usize,
    full_uri: &str,
    base: Option<&Path>,
    declared: usize,
) -> Result<Vec<u8>, IoError> {
    let uri = &shown(full_uri);
    let base = base.ok_or_else(|| {
        gerr(format!(
            "buffer {k} is in the external file `{uri}`; only self-contained glTF (GLB, or embedded buffers) can be read from memory"
        ))
    })?;
    let relative =
        percent_decode(uri).ok_or_else(|| gerr(format!("buffer {k}: malformed URI `{uri}`")))?;
    let rel = Path::new(&relative);
    if full_uri.contains("://")
        || rel
            .components()
            .any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
    {
        return Err(gerr(format!(
            "buffer {k}: `{uri}` is not a relative path inside the file's folder"
        )));
    }
    let path = base.join(rel);
    let io = |source| IoError::Io {
        path: path.clone(),
        source,
    };
    let file = std::fs::File::open(&path).map_err(io)?;
    if !file.metadata().map_err(io)?.is_file() {
        return Err(gerr(format!("buffer {k}: `{uri}` is not a regular file")));
    }
    let mut data = Vec::new();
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
