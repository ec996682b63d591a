//! A reduced model saved and loaded: built once in asset processing, loaded in a few
//! milliseconds. The file names the poses it was built from by a fingerprint, and a reader
//! allocates only what the file's bytes hold.
//!
//! The layout (little-endian): the magic `DFRMRED`, a version byte, the poses' fingerprint, the
//! sizes, then each array in the model's order; every count is checked against the bytes left
//! before anything is allocated, every index against what it indexes, every number for being
//! finite.

use std::time::Duration;

use glam::DVec3;
use thiserror::Error;

use super::{Axis, EdgeTerm, HingeTerm, PairTerm, ReducedCertificate, ReducedInterpolator};
use crate::interpolation::PoseInterpolator;

const MAGIC: &[u8; 7] = b"DFRMRED";
const VERSION: u8 = 1;

/// The largest magnitude of a number in a model's file: past it, a blend's positions would
/// leave single precision's range.
const LARGEST: f64 = 1e15;

/// A reduced model's file is not one this build can use.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ReducedFileError {
    /// The bytes do not start as a reduced model's file does.
    #[error("not a reduced model file")]
    NotAModel,
    /// A file of another version.
    #[error("reduced model file of version {0}, this build reads version 1")]
    Version(u8),
    /// The file ends before what it says it holds.
    #[error("reduced model file is truncated (in {0})")]
    Truncated(&'static str),
    /// The file was built from other poses (or another mesh).
    #[error(
        "reduced model file was built from other poses (fingerprint {found:016x}, these poses {expected:016x})"
    )]
    OtherPoses {
        /// These poses' fingerprint.
        expected: u64,
        /// The file's.
        found: u64,
    },
    /// A number in the file is NaN, infinite or too large for a model (past `1e15`, or past 1 in
    /// the basis).
    #[error("reduced model file has a non-finite or out-of-range number in {0}")]
    NonFinite(&'static str),
    /// Sizes or indices in the file disagree with one another.
    #[error("reduced model file is inconsistent: {0}")]
    Inconsistent(&'static str),
}

/// The fingerprint of an interpolator's poses: FNV-1a over the reference index, the triangles
/// and every pose's coordinates.
pub fn pose_fingerprint(interp: &PoseInterpolator) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= u64::from(*b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    eat(&(interp.reference as u64).to_le_bytes());
    eat(&(interp.poses.len() as u64).to_le_bytes());
    for t in &interp.triangles {
        for v in t {
            eat(&v.to_le_bytes());
        }
    }
    for pose in &interp.poses {
        for p in pose {
            for c in p.to_array() {
                eat(&c.to_le_bytes());
            }
        }
    }
    h
}

/// Appends numbers little-endian.
#[derive(Default)]
struct Writer(Vec<u8>);

impl Writer {
    fn u32(&mut self, x: usize) {
        self.0.extend_from_slice(&(x as u32).to_le_bytes());
    }
    fn f64(&mut self, x: f64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn f64s(&mut self, xs: &[f64]) {
        self.u32(xs.len());
        xs.iter().for_each(|x| self.f64(*x));
    }
}

/// Reads numbers little-endian, every count checked against the bytes left.
struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], ReducedFileError> {
        if self.bytes.len() < n {
            return Err(ReducedFileError::Truncated(what));
        }
        let (head, tail) = self.bytes.split_at(n);
        self.bytes = tail;
        Ok(head)
    }
    fn u32(&mut self, what: &'static str) -> Result<usize, ReducedFileError> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes(b.try_into().unwrap_or_default()) as usize)
    }
    fn f64(&mut self, what: &'static str) -> Result<f64, ReducedFileError> {
        let b = self.take(8, what)?;
        let x = f64::from_le_bytes(b.try_into().unwrap_or_default());
        if x.abs() <= LARGEST {
            Ok(x)
        } else {
            Err(ReducedFileError::NonFinite(what))
        }
    }
    /// A count of items of `size` bytes each, refused when the bytes left cannot hold them.
    fn count(&mut self, size: usize, what: &'static str) -> Result<usize, ReducedFileError> {
        let n = self.u32(what)?;
        if n.saturating_mul(size) > self.bytes.len() {
            return Err(ReducedFileError::Truncated(what));
        }
        Ok(n)
    }
    fn f64s(&mut self, what: &'static str) -> Result<Vec<f64>, ReducedFileError> {
        let n = self.count(8, what)?;
        (0..n).map(|_| self.f64(what)).collect()
    }
    fn index(&mut self, below: usize, what: &'static str) -> Result<usize, ReducedFileError> {
        let i = self.u32(what)?;
        if i < below {
            Ok(i)
        } else {
            Err(ReducedFileError::Inconsistent(what))
        }
    }
}

impl ReducedInterpolator {
    /// The model as bytes, for [`Self::from_bytes`], with `interp`'s fingerprint (the
    /// interpolator it was built from).
    pub fn to_bytes(&self, interp: &PoseInterpolator) -> Vec<u8> {
        let mut w = Writer::default();
        w.0.extend_from_slice(MAGIC);
        w.0.push(VERSION);
        w.0.extend_from_slice(&pose_fingerprint(interp).to_le_bytes());
        let (k, r) = (self.pose_count, self.modes);
        for x in [
            k,
            self.reference,
            r,
            self.mean.len(),
            self.snapshot_weights.len(),
        ] {
            w.u32(x);
        }
        self.mean
            .iter()
            .for_each(|m| m.to_array().iter().for_each(|c| w.f64(*c)));
        w.u32(self.basis.len());
        self.basis
            .iter()
            .for_each(|b| w.0.extend_from_slice(&b.to_le_bytes()));
        self.snapshot_weights
            .iter()
            .for_each(|s| s.iter().for_each(|x| w.f64(*x)));
        w.f64s(&self.coefficients);
        for axis in &self.axes {
            w.u32(axis.knots.len());
            for &(t, s) in &axis.knots {
                w.f64(t);
                w.u32(s);
            }
            axis.breaks.iter().for_each(|b| w.0.push(u8::from(*b)));
            w.f64(axis.lower);
            w.f64(axis.upper);
        }
        w.u32(self.pairs.len());
        for pair in &self.pairs {
            pair.poses.iter().for_each(|p| w.u32(*p as usize));
            w.u32(pair.differences.len());
            pair.differences
                .iter()
                .for_each(|d| d.iter().for_each(|x| w.f64(*x)));
        }
        w.u32(self.sampled_mean.len());
        self.sampled_mean
            .iter()
            .for_each(|m| m.to_array().iter().for_each(|c| w.f64(*c)));
        w.f64s(&self.sampled_basis);
        w.u32(self.edges.len());
        for e in &self.edges {
            e.ends.iter().for_each(|v| w.u32(*v as usize));
            w.f64(e.scale);
        }
        w.f64s(&self.edge_values);
        w.u32(self.hinges.len());
        for h in &self.hinges {
            h.vertices.iter().for_each(|v| w.u32(*v as usize));
            h.signs.iter().chain([&h.scale]).for_each(|x| w.f64(*x));
        }
        w.f64s(&self.hinge_values);
        w.f64(self.coefficient_scale);
        self.write_certificate(&mut w);
        w.0
    }

    fn write_certificate(&self, w: &mut Writer) {
        let c = &self.certificate;
        w.u32(c.checks);
        w.u32(c.refinements);
        for x in [
            c.max_distance,
            c.max_edge_error,
            c.max_edge_excess,
            c.guard_limit,
        ] {
            w.f64(x);
        }
        w.f64(c.time.as_secs_f64());
        w.f64s(&c.max_distance_weights);
        w.f64s(&c.max_edge_excess_weights);
        w.u32(c.discontinuities.len());
        for &(a, from, to) in &c.discontinuities {
            w.u32(a);
            w.f64(from);
            w.f64(to);
        }
    }

    /// Loads a model saved by [`Self::to_bytes`] for the poses of `interp`: refused with
    /// [`ReducedFileError::OtherPoses`] when it was built from other poses (build it again
    /// then), and with the other [`ReducedFileError`]s when the bytes are not a whole, sound
    /// model. Allocates only what the bytes hold.
    pub fn from_bytes(bytes: &[u8], interp: &PoseInterpolator) -> Result<Self, ReducedFileError> {
        let mut r = Reader { bytes };
        if r.take(7, "the header")
            .map_err(|_| ReducedFileError::NotAModel)?
            != MAGIC
        {
            return Err(ReducedFileError::NotAModel);
        }
        let version = r.take(1, "the header")?[0];
        if version != VERSION {
            return Err(ReducedFileError::Version(version));
        }
        let found = u64::from_le_bytes(r.take(8, "the header")?.try_into().unwrap_or_default());
        let expected = pose_fingerprint(interp);
        if found != expected {
            return Err(ReducedFileError::OtherPoses { expected, found });
        }
        let k = r.u32("the sizes")?;
        let reference = r.u32("the sizes")?;
        let modes = r.u32("the sizes")?;
        let n = r.u32("the sizes")?;
        let s_count = r.u32("the sizes")?;
        if k != interp.pose_count() || reference != interp.reference() || n != interp.vertex_count()
        {
            return Err(ReducedFileError::Inconsistent(
                "the sizes differ from the poses'",
            ));
        }
        // a basis has at most a mode per snapshot, and a model at most MAX_SNAPSHOTS snapshots
        // (and the refinement's last round)
        if s_count == 0 || s_count > 2 * Self::MAX_SNAPSHOTS || modes > s_count {
            return Err(ReducedFileError::Inconsistent("the snapshot or mode count"));
        }
        let mut model = Self::read_arrays(&mut r, k, modes, n, s_count)?;
        model.reference = reference;
        model.certificate = read_certificate(&mut r, k)?;
        model.certificate.boxes = model.axes.iter().map(|a| [a.lower, a.upper]).collect();
        model.guard_limit = model.certificate.guard_limit;
        if !r.bytes.is_empty() {
            return Err(ReducedFileError::Inconsistent("bytes past the model's end"));
        }
        Ok(model)
    }

    #[allow(clippy::too_many_lines)]
    fn read_arrays(
        r: &mut Reader,
        k: usize,
        modes: usize,
        n: usize,
        s_count: usize,
    ) -> Result<Self, ReducedFileError> {
        if n.saturating_mul(24) > r.bytes.len() {
            return Err(ReducedFileError::Truncated("the mean"));
        }
        let vec3 = |r: &mut Reader, what| -> Result<DVec3, ReducedFileError> {
            Ok(DVec3::new(r.f64(what)?, r.f64(what)?, r.f64(what)?))
        };
        let mean = (0..n)
            .map(|_| vec3(r, "the mean"))
            .collect::<Result<Vec<_>, _>>()?;
        let basis_len = r.count(4, "the basis")?;
        if Some(basis_len) != n.checked_mul(3 * modes) {
            return Err(ReducedFileError::Inconsistent("the basis's size"));
        }
        let basis = (0..basis_len)
            .map(|_| {
                let x = f32::from_le_bytes(r.take(4, "the basis")?.try_into().unwrap_or_default());
                // the basis's columns are orthonormal
                if x.abs() <= 1.001 {
                    Ok(x)
                } else {
                    Err(ReducedFileError::NonFinite("the basis"))
                }
            })
            .collect::<Result<Vec<_>, _>>()?;
        if s_count.saturating_mul(k * 8) > r.bytes.len() {
            return Err(ReducedFileError::Truncated("the snapshots' weights"));
        }
        let snapshot_weights = (0..s_count)
            .map(|_| (0..k).map(|_| r.f64("the snapshots' weights")).collect())
            .collect::<Result<Vec<Vec<f64>>, _>>()?;
        let coefficients = r.f64s("the coefficients")?;
        if coefficients.len() != s_count * modes {
            return Err(ReducedFileError::Inconsistent("the coefficients' size"));
        }
        let axes = (0..k)
            .map(|_| read_axis(r, s_count))
            .collect::<Result<Vec<_>, _>>()?;
        let pair_count = r.count(12, "the pairs")?;
        let mut pairs = Vec::with_capacity(pair_count);
        for _ in 0..pair_count {
            let poses = [
                r.index(k, "a pair's poses")? as u32,
                r.index(k, "a pair's poses")? as u32,
            ];
            let grid = r.count(8 * modes, "a pair's grid")?;
            if grid != 16 {
                return Err(ReducedFileError::Inconsistent("a pair's grid"));
            }
            let differences = (0..grid)
                .map(|_| (0..modes).map(|_| r.f64("a pair's grid")).collect())
                .collect::<Result<Vec<Vec<f64>>, _>>()?;
            pairs.push(PairTerm { poses, differences });
        }
        let m = r.count(24, "the sampled vertices")?;
        let sampled_mean = (0..m)
            .map(|_| vec3(r, "the sampled vertices"))
            .collect::<Result<Vec<_>, _>>()?;
        let sampled_basis = r.f64s("the sampled basis")?;
        if Some(sampled_basis.len()) != m.checked_mul(3 * modes) {
            return Err(ReducedFileError::Inconsistent("the sampled basis's size"));
        }
        let e_count = r.count(16, "the sampled edges")?;
        let edges = (0..e_count)
            .map(|_| {
                let ends = [r.index(m, "an edge")? as u32, r.index(m, "an edge")? as u32];
                Ok(EdgeTerm {
                    ends,
                    scale: r.f64("an edge")?,
                })
            })
            .collect::<Result<Vec<_>, ReducedFileError>>()?;
        let edge_values = r.f64s("the edges' lengths")?;
        if Some(edge_values.len()) != e_count.checked_mul(k) {
            return Err(ReducedFileError::Inconsistent("the edges' lengths"));
        }
        let h_count = r.count(40, "the sampled hinges")?;
        let hinges = (0..h_count)
            .map(|_| {
                let mut vertices = [0u32; 4];
                for v in &mut vertices {
                    *v = r.index(m, "a hinge")? as u32;
                }
                let signs = [r.f64("a hinge")?, r.f64("a hinge")?];
                Ok(HingeTerm {
                    vertices,
                    signs,
                    scale: r.f64("a hinge")?,
                })
            })
            .collect::<Result<Vec<_>, ReducedFileError>>()?;
        let hinge_values = r.f64s("the hinges' angles")?;
        if Some(hinge_values.len()) != h_count.checked_mul(k) {
            return Err(ReducedFileError::Inconsistent("the hinges' angles"));
        }
        let coefficient_scale = r.f64("the scale")?;
        Ok(Self {
            pose_count: k,
            reference: 0,
            modes,
            mean,
            basis,
            snapshot_weights,
            coefficients,
            axes,
            pairs,
            sampled_mean,
            sampled_basis,
            edges,
            edge_values,
            hinges,
            hinge_values,
            coefficient_scale,
            certificate: ReducedCertificate::default(),
            guard_limit: 0.0,
            build_time: Duration::ZERO,
        })
    }
}

fn read_axis(r: &mut Reader, s_count: usize) -> Result<Axis, ReducedFileError> {
    let count = r.count(12, "an axis")?;
    let mut knots = Vec::with_capacity(count);
    for _ in 0..count {
        let t = r.f64("an axis")?;
        let s = r.index(s_count, "an axis's snapshot")?;
        if knots.last().is_some_and(|&(p, _)| p >= t) {
            return Err(ReducedFileError::Inconsistent(
                "an axis's knots out of order",
            ));
        }
        knots.push((t, s));
    }
    let breaks = r
        .take(count.saturating_sub(1), "an axis")?
        .iter()
        .map(|b| *b != 0)
        .collect();
    let (lower, upper) = (r.f64("an axis")?, r.f64("an axis")?);
    Ok(Axis {
        knots,
        breaks,
        lower,
        upper,
    })
}

fn read_certificate(r: &mut Reader, k: usize) -> Result<ReducedCertificate, ReducedFileError> {
    let what = "the certificate";
    let mut c = ReducedCertificate {
        checks: r.u32(what)?,
        refinements: r.u32(what)?,
        ..ReducedCertificate::default()
    };
    c.max_distance = r.f64(what)?;
    c.max_edge_error = r.f64(what)?;
    c.max_edge_excess = r.f64(what)?;
    c.guard_limit = r.f64(what)?;
    c.time = Duration::try_from_secs_f64(r.f64(what)?)
        .map_err(|_| ReducedFileError::Inconsistent("the certificate's time"))?;
    c.max_distance_weights = r.f64s(what)?;
    c.max_edge_excess_weights = r.f64s(what)?;
    let d = r.count(20, what)?;
    for _ in 0..d {
        c.discontinuities
            .push((r.index(k, what)?, r.f64(what)?, r.f64(what)?));
    }
    Ok(c)
}
