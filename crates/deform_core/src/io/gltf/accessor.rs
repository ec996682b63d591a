//! Buffer views and accessors, read with every index and byte range checked: an accessor's
//! elements must lie inside its buffer view, and the view inside its buffer, before a single
//! element is read, so the output is never larger than the bytes that back it.

use glam::Vec3;
use gltf::json;
use gltf::json::accessor::{ComponentType, Type};
use gltf::json::validation::Checked;

use super::gerr;
use crate::io::IoError;

/// A parsed file and its loaded buffers.
pub(super) struct Source<'a> {
    pub root: &'a json::Root,
    pub buffers: &'a [std::rc::Rc<Vec<u8>>],
}

fn size(value: u64, what: &str) -> Result<usize, IoError> {
    usize::try_from(value).map_err(|_| gerr(format!("{what}: {value} is too large")))
}

fn component_size(c: ComponentType) -> usize {
    match c {
        ComponentType::I8 | ComponentType::U8 => 1,
        ComponentType::I16 | ComponentType::U16 => 2,
        ComponentType::U32 | ComponentType::F32 => 4,
    }
}

/// Bytes `[offset, offset + len)` of `bytes`, or an error naming `what`.
fn range<'b>(bytes: &'b [u8], offset: usize, len: usize, what: &str) -> Result<&'b [u8], IoError> {
    offset
        .checked_add(len)
        .and_then(|end| bytes.get(offset..end))
        .ok_or_else(|| {
            gerr(format!(
                "{what}: bytes {offset}..{} lie outside the {} bytes available",
                offset.saturating_add(len),
                bytes.len()
            ))
        })
}

/// `count` elements of `elem` bytes each, `stride` apart, starting at `offset` of `bytes`:
/// checked to fit, then returned as a closure giving element `k`'s bytes.
fn strided<'b>(
    bytes: &'b [u8],
    offset: usize,
    stride: usize,
    elem: usize,
    count: usize,
    what: &str,
) -> Result<impl Fn(usize) -> &'b [u8] + use<'b>, IoError> {
    if stride < elem {
        return Err(gerr(format!(
            "{what}: byteStride {stride} is smaller than an element ({elem} bytes)"
        )));
    }
    let span = match count {
        0 => 0,
        n => (n - 1)
            .checked_mul(stride)
            .and_then(|s| s.checked_add(elem))
            .ok_or_else(|| gerr(format!("{what}: {count} elements overflow")))?,
    };
    let data = range(bytes, offset, span, what)?;
    Ok(move |k: usize| &data[k * stride..k * stride + elem])
}

impl<'a> Source<'a> {
    /// Accessor `index`, or an error naming who refers to it.
    pub fn accessor(&self, index: usize, what: &str) -> Result<&'a json::Accessor, IoError> {
        self.root.accessors.get(index).ok_or_else(|| {
            gerr(format!(
                "{what} refers to accessor {index}, but the file has {} accessors",
                self.root.accessors.len()
            ))
        })
    }

    /// The element count an accessor declares (nothing read yet).
    pub fn count(&self, index: usize, what: &str) -> Result<usize, IoError> {
        size(
            self.accessor(index, what)?.count.0,
            &format!("{what}: accessor {index} count"),
        )
    }

    /// The bytes of buffer view `index` and its stride.
    fn view(&self, index: usize, what: &str) -> Result<(&'a [u8], Option<usize>), IoError> {
        let view = self.root.buffer_views.get(index).ok_or_else(|| {
            gerr(format!(
                "{what} refers to buffer view {index}, but the file has {} buffer views",
                self.root.buffer_views.len()
            ))
        })?;
        let b = view.buffer.value();
        let buffer = self.buffers.get(b).ok_or_else(|| {
            gerr(format!(
                "buffer view {index} refers to buffer {b}, but the file has {} buffers",
                self.buffers.len()
            ))
        })?;
        let what = format!("buffer view {index}");
        let offset = size(view.byte_offset.map_or(0, |o| o.0), &what)?;
        let len = size(view.byte_length.0, &what)?;
        Ok((
            range(buffer, offset, len, &what)?,
            view.byte_stride.map(|s| s.0),
        ))
    }

    fn kind(
        acc: &json::Accessor,
        index: usize,
        what: &str,
    ) -> Result<(Type, ComponentType), IoError> {
        match (&acc.type_, &acc.component_type) {
            (Checked::Valid(t), Checked::Valid(c)) => Ok((*t, c.0)),
            _ => Err(gerr(format!(
                "{what}: accessor {index} has an unknown type or component type"
            ))),
        }
    }

    /// A `VEC3` of `FLOAT` accessor (positions), dense or sparse.
    pub fn read_vec3(&self, index: usize, what: &str) -> Result<Vec<Vec3>, IoError> {
        let acc = self.accessor(index, what)?;
        let what = format!("{what}: accessor {index}");
        let (t, c) = Self::kind(acc, index, &what)?;
        if t != Type::Vec3 || c != ComponentType::F32 {
            return Err(gerr(format!(
                "{what} is {t:?} of {c:?}; positions must be VEC3 of FLOAT"
            )));
        }
        let count = size(acc.count.0, &what)?;
        let vec3 = |b: &[u8]| {
            let f = |k: usize| f32::from_le_bytes([b[k], b[k + 1], b[k + 2], b[k + 3]]);
            Vec3::new(f(0), f(4), f(8))
        };
        let mut out = match acc.buffer_view {
            Some(v) => {
                let (bytes, stride) = self.view(v.value(), &what)?;
                let offset = size(acc.byte_offset.map_or(0, |o| o.0), &what)?;
                let at = strided(bytes, offset, stride.unwrap_or(12), 12, count, &what)?;
                (0..count).map(|k| vec3(at(k))).collect()
            }
            None => {
                // zeros, to be replaced by sparse values: only as many as are stored
                let stored = match &acc.sparse {
                    Some(s) => size(s.count.0, &what)?,
                    None => 0,
                };
                if stored < count {
                    return Err(gerr(format!(
                        "{what} has no buffer view and stores {stored} of its {count} elements"
                    )));
                }
                vec![Vec3::ZERO; count]
            }
        };
        if let Some(sparse) = &acc.sparse {
            let n = size(sparse.count.0, &what)?;
            if n > count {
                return Err(gerr(format!(
                    "{what}: {n} sparse values for {count} elements"
                )));
            }
            let ic = match sparse.indices.component_type {
                Checked::Valid(c) => c.0,
                Checked::Invalid => {
                    return Err(gerr(format!("{what}: unknown sparse index type")));
                }
            };
            let isz = component_size(ic);
            let (ib, _) = self.view(sparse.indices.buffer_view.value(), &what)?;
            let idx = strided(
                ib,
                size(sparse.indices.byte_offset.0, &what)?,
                isz,
                isz,
                n,
                &what,
            )?;
            let (vb, _) = self.view(sparse.values.buffer_view.value(), &what)?;
            let val = strided(
                vb,
                size(sparse.values.byte_offset.0, &what)?,
                12,
                12,
                n,
                &what,
            )?;
            for k in 0..n {
                let i = read_index(idx(k), ic);
                let slot = out.get_mut(i as usize).ok_or_else(|| {
                    gerr(format!(
                        "{what}: sparse index {i} is out of range ({count} elements)"
                    ))
                })?;
                *slot = vec3(val(k));
            }
        }
        Ok(out)
    }

    /// A `SCALAR` accessor of unsigned bytes, shorts or ints (triangle indices).
    pub fn read_indices(&self, index: usize, what: &str) -> Result<Vec<u32>, IoError> {
        let acc = self.accessor(index, what)?;
        let what = format!("{what}: index accessor {index}");
        let (t, c) = Self::kind(acc, index, &what)?;
        if t != Type::Scalar
            || !matches!(
                c,
                ComponentType::U8 | ComponentType::U16 | ComponentType::U32
            )
        {
            return Err(gerr(format!(
                "{what} is {t:?} of {c:?}; indices must be SCALAR of an unsigned integer"
            )));
        }
        if acc.sparse.is_some() {
            return Err(gerr(format!(
                "{what}: sparse index accessors are not supported"
            )));
        }
        let view = acc
            .buffer_view
            .ok_or_else(|| gerr(format!("{what} has no buffer view")))?;
        let count = size(acc.count.0, &what)?;
        let (bytes, stride) = self.view(view.value(), &what)?;
        let offset = size(acc.byte_offset.map_or(0, |o| o.0), &what)?;
        let elem = component_size(c);
        let at = strided(bytes, offset, stride.unwrap_or(elem), elem, count, &what)?;
        Ok((0..count).map(|k| read_index(at(k), c)).collect())
    }
}

fn read_index(b: &[u8], c: ComponentType) -> u32 {
    match c {
        ComponentType::U8 | ComponentType::I8 => b[0] as u32,
        ComponentType::U16 | ComponentType::I16 => u16::from_le_bytes([b[0], b[1]]) as u32,
        ComponentType::U32 | ComponentType::F32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
    }
}
