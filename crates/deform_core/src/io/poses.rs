//! The `.poses` format: a set of poses of one mesh, as the Bevy plugin's asset processor saves
//! transferred poses. The magic bytes `BDPOSES1`, the pose count and the vertex count (`u32`,
//! little-endian), then every pose's positions as little-endian `f32` triples. A reader checks
//! that the counts match the bytes exactly before it allocates anything, and that every
//! coordinate is finite.

use glam::Vec3;

use super::IoError;

/// The magic bytes of a `.poses` file.
pub const MAGIC: &[u8; 8] = b"BDPOSES1";

fn err(message: impl Into<String>) -> IoError {
    IoError::PoseSet(message.into())
}

/// `poses` as bytes. Every pose must have the first pose's vertex count and finite positions,
/// and the counts must fit in `u32`.
pub fn encode(poses: &[Vec<Vec3>]) -> Result<Vec<u8>, IoError> {
    let n = poses.first().map_or(0, Vec::len);
    if let Some(k) = poses.iter().position(|p| p.len() != n) {
        return Err(err(format!(
            "pose {k} has {} vertices, pose 0 has {n}",
            poses[k].len()
        )));
    }
    for (k, pose) in poses.iter().enumerate() {
        if let Some(v) = pose.iter().position(|p| !p.is_finite()) {
            return Err(err(format!("pose {k} vertex {v} is not finite")));
        }
    }
    let (Ok(k32), Ok(n32)) = (u32::try_from(poses.len()), u32::try_from(n)) else {
        return Err(err("more than 2³² poses or vertices"));
    };
    let mut out = Vec::with_capacity(16 + poses.len() * n * 12);
    out.extend(MAGIC);
    out.extend(k32.to_le_bytes());
    out.extend(n32.to_le_bytes());
    for pose in poses {
        for p in pose {
            for c in p.to_array() {
                out.extend(c.to_le_bytes());
            }
        }
    }
    Ok(out)
}

/// The poses `bytes` hold (what [`encode`] wrote).
pub fn decode(bytes: &[u8]) -> Result<Vec<Vec<Vec3>>, IoError> {
    let rest = bytes
        .strip_prefix(MAGIC)
        .ok_or_else(|| err("not a pose set (no BDPOSES1 magic)"))?;
    let (Some(k), Some(n), Some(data)) = (rest.get(0..4), rest.get(4..8), rest.get(8..)) else {
        return Err(err("truncated header"));
    };
    let word = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
    let (k, n) = (word(k), word(n));
    if k.checked_mul(n).and_then(|x| x.checked_mul(12)) != Some(data.len()) {
        return Err(err(format!(
            "{k} poses of {n} vertices need {} bytes, the file holds {}",
            (k as u128) * (n as u128) * 12,
            data.len()
        )));
    }
    let mut poses = Vec::with_capacity(k);
    for (j, pose) in data.chunks_exact(12 * n.max(1)).take(k).enumerate() {
        let positions: Vec<Vec3> = pose
            .chunks_exact(12)
            .map(|b| {
                let f = |i: usize| f32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
                Vec3::new(f(0), f(4), f(8))
            })
            .collect();
        if let Some(v) = positions.iter().position(|p| !p.is_finite()) {
            return Err(err(format!("pose {j} vertex {v} is not finite")));
        }
        poses.push(positions);
    }
    // k poses of no vertices: chunks_exact saw no data
    poses.resize(k, Vec::new());
    Ok(poses)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_sets_round_trip_and_bad_bytes_are_refused() {
        let poses = vec![vec![Vec3::X, Vec3::Y], vec![Vec3::Z, Vec3::NEG_ONE]];
        let bytes = encode(&poses).unwrap();
        assert_eq!(decode(&bytes).unwrap(), poses);
        assert!(decode(&bytes[..bytes.len() - 1]).is_err());
        assert!(decode(b"nonsense").is_err());
        assert!(decode(b"BDPOSES1\x01\x00").is_err());
        // counts that claim far more than the bytes hold
        let mut huge = MAGIC.to_vec();
        huge.extend(u32::MAX.to_le_bytes());
        huge.extend(u32::MAX.to_le_bytes());
        assert!(decode(&huge).is_err());
        let mut nan = bytes.clone();
        nan[16..20].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(decode(&nan).is_err());
        assert!(encode(&[vec![Vec3::X], vec![]]).is_err());
        assert!(encode(&[vec![Vec3::splat(f32::INFINITY)]]).is_err());
    }
}
