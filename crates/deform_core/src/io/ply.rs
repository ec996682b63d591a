//! Stanford PLY, ASCII and binary (little and big endian). The `vertex` element's `x y z` and
//! the `face` element's `vertex_indices` (or `vertex_index`) list are read; every other element
//! and property is skipped by its declared type.

use glam::Vec3;

use super::{IoError, MeshData, fan, quote};

fn herr(line: usize, message: impl Into<String>) -> IoError {
    IoError::Parse {
        format: "PLY",
        line,
        message: message.into(),
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar(String, Scalar),
    List(String, Scalar, Scalar),
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    Little,
    Big,
}

/// Reads values from the body, ASCII tokens or binary.
struct Body<'a> {
    bytes: &'a [u8],
    pos: usize,
    encoding: Encoding,
    line: usize,
}

impl Body<'_> {
    fn read(&mut self, ty: Scalar) -> Result<f64, IoError> {
        match self.encoding {
            Encoding::Ascii => {
                // skip whitespace, counting lines
                while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
                    if self.bytes[self.pos] == b'\n' {
                        self.line += 1;
                    }
                    self.pos += 1;
                }
                let start = self.pos;
                while self.pos < self.bytes.len() && !self.bytes[self.pos].is_ascii_whitespace() {
                    self.pos += 1;
                }
                if start == self.pos {
                    return Err(herr(self.line, "file ends early"));
                }
                let tok = std::str::from_utf8(&self.bytes[start..self.pos]).unwrap_or("?");
                tok.parse::<f64>()
                    .map_err(|_| herr(self.line, format!("{} is not a number", quote(tok))))
            }
            Encoding::Little | Encoding::Big => {
                let n = ty.size();
                let raw = self.bytes.get(self.pos..self.pos + n).ok_or_else(|| {
                    IoError::Binary(format!("file ends early, at byte {}", self.pos))
                })?;
                self.pos += n;
                let mut b = [0u8; 8];
                b[..n].copy_from_slice(raw);
                if self.encoding == Encoding::Big {
                    b[..n].reverse();
                }
                Ok(match ty {
                    Scalar::I8 => b[0] as i8 as f64,
                    Scalar::U8 => b[0] as f64,
                    Scalar::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
                    Scalar::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
                    Scalar::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Scalar::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Scalar::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Scalar::F64 => f64::from_le_bytes(b),
                })
            }
        }
    }
}

/// Parses a PLY file.
pub fn parse(bytes: &[u8]) -> Result<MeshData, IoError> {
    // header: lines up to "end_header"
    let mut pos = 0;
    let mut line_no = 0;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|k| pos + k)
            .ok_or_else(|| herr(line_no + 1, "header has no end_header"))?;
        let line = String::from_utf8_lossy(&bytes[pos..end]).trim().to_owned();
        pos = end + 1;
        line_no += 1;
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.as_slice() {
            ["ply"] if line_no == 1 => {}
            _ if line_no == 1 => return Err(herr(1, "not a PLY file (no `ply` magic)")),
            ["format", f, _version] => {
                encoding = Some(match *f {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::Little,
                    "binary_big_endian" => Encoding::Big,
                    other => return Err(herr(line_no, format!("unknown format {}", quote(other)))),
                })
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["element", name, count] => {
                let count = count.parse().map_err(|_| {
                    herr(line_no, format!("{} is not an element count", quote(count)))
                })?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            ["property", "list", ct, it, name] => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| herr(line_no, "property before any element"))?;
                let ct = Scalar::parse(ct)
                    .ok_or_else(|| herr(line_no, format!("unknown type {}", quote(ct))))?;
                let it = Scalar::parse(it)
                    .ok_or_else(|| herr(line_no, format!("unknown type {}", quote(it))))?;
                el.properties.push(Property::List(name.to_string(), ct, it));
            }
            ["property", ty, name] => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| herr(line_no, "property before any element"))?;
                let ty = Scalar::parse(ty)
                    .ok_or_else(|| herr(line_no, format!("unknown type {}", quote(ty))))?;
                el.properties.push(Property::Scalar(name.to_string(), ty));
            }
            ["end_header"] => break,
            _ => {
                return Err(herr(
                    line_no,
                    format!("unrecognised header line {}", quote(&line)),
                ));
            }
        }
    }
    let encoding = encoding.ok_or_else(|| herr(line_no, "header has no format line"))?;
    let mut body = Body {
        bytes,
        pos,
        encoding,
        line: line_no + 1,
    };
    let mut data = MeshData::default();
    let mut poly = Vec::new();
    let mut nv = None;
    for el in &elements {
        let is_vertex = el.name == "vertex";
        let is_face = el.name == "face";
        let axis = |name: &str| ["x", "y", "z"].iter().position(|a| *a == name);
        if is_vertex {
            for a in ["x", "y", "z"] {
                if !el
                    .properties
                    .iter()
                    .any(|p| matches!(p, Property::Scalar(n, _) if n == a))
                {
                    return Err(herr(0, format!("vertex element has no `{a}` property")));
                }
            }
            if el.count > 100_000_000 {
                return Err(herr(0, "implausible vertex count"));
            }
            // the header's count is only a claim: a vertex record takes at least 3 bytes
            data.positions.reserve(el.count.min(bytes.len() / 3));
            nv = Some(el.count);
        }
        if el.properties.is_empty() {
            // records without properties hold nothing: there is nothing to read, however many
            continue;
        }
        // every record takes bytes (a binary value its size, an ASCII one a character and a
        // separator): a count the rest of the file cannot hold is refused before any is read
        let record: usize = el
            .properties
            .iter()
            .map(|p| match (encoding, p) {
                (Encoding::Ascii, _) => 2,
                (_, Property::Scalar(_, ty)) => ty.size(),
                (_, Property::List(_, ct, _)) => ct.size(),
            })
            .sum();
        let left = bytes.len().saturating_sub(body.pos);
        // (the file's last ASCII value needs no separator after it)
        let most = match encoding {
            Encoding::Ascii => (left + 1) / record,
            _ => left / record,
        };
        if el.count > most {
            return Err(herr(
                0,
                format!(
                    "element {} declares {} records, but the {left} bytes left in the file hold at most {most}; the file ends early",
                    quote(&el.name),
                    el.count
                ),
            ));
        }
        for item in 0..el.count {
            let mut p = [0.0f32; 3];
            for prop in &el.properties {
                match prop {
                    Property::Scalar(name, ty) => {
                        let v = body.read(*ty)?;
                        if is_vertex && let Some(a) = axis(name) {
                            p[a] = v as f32;
                        }
                    }
                    Property::List(name, ct, it) => {
                        let k = body.read(*ct)?;
                        if !(0.0..=1e6).contains(&k) || k.fract() != 0.0 {
                            return Err(IoError::Binary(format!(
                                "{} {item}: bad list length {k}",
                                quote(&el.name)
                            )));
                        }
                        let wanted =
                            is_face && (name == "vertex_indices" || name == "vertex_index");
                        poly.clear();
                        for _ in 0..k as usize {
                            let v = body.read(*it)?;
                            if wanted {
                                let n = nv.ok_or_else(|| {
                                    herr(0, "face element before the vertex element")
                                })?;
                                if v < 0.0 || v.fract() != 0.0 || v as usize >= n {
                                    return Err(IoError::Binary(format!(
                                        "face {item} refers to vertex {v}, but there are {n}"
                                    )));
                                }
                                poly.push(v as u32);
                            }
                        }
                        if wanted {
                            if poly.len() < 3 {
                                return Err(IoError::Binary(format!(
                                    "face {item} has {} vertices",
                                    poly.len()
                                )));
                            }
                            fan(&poly, &mut data.triangles);
                        }
                    }
                }
            }
            if is_vertex {
                data.positions.push(Vec3::from_array(p));
            }
        }
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "element vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";

    #[test]
    fn ascii_and_binary_agree() {
        let ascii = format!(
            "ply\nformat ascii 1.0\ncomment hi\n{HEADER}0 0 0 1\n1 0 0 2\n1 1 0 3\n0 1 0 4\n4 0 1 2 3\n"
        );
        let a = parse(ascii.as_bytes()).unwrap();
        assert_eq!(a.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        for (fmt, be) in [("binary_little_endian", false), ("binary_big_endian", true)] {
            let mut b = format!("ply\nformat {fmt} 1.0\n{HEADER}").into_bytes();
            for p in &a.positions {
                for c in p.to_array() {
                    b.extend(if be { c.to_be_bytes() } else { c.to_le_bytes() });
                }
                b.push(7);
            }
            b.push(4);
            for i in 0..4i32 {
                b.extend(if be { i.to_be_bytes() } else { i.to_le_bytes() });
            }
            assert_eq!(parse(&b).unwrap(), a, "{fmt}");
        }
    }

    #[test]
    fn malformed_files_are_errors() {
        assert!(parse(b"").is_err());
        assert!(parse(b"ply\nformat ascii 1.0\n").is_err());
        let truncated = format!("ply\nformat binary_little_endian 1.0\n{HEADER}\x00\x00");
        assert!(parse(truncated.as_bytes()).is_err());
        let bad_index =
            format!("ply\nformat ascii 1.0\n{HEADER}0 0 0 1\n1 0 0 2\n1 1 0 3\n0 1 0 4\n3 0 1 9\n");
        assert!(
            parse(bad_index.as_bytes())
                .unwrap_err()
                .to_string()
                .contains("vertex 9")
        );
    }
}
