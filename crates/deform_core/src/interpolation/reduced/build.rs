//! Steps 1–3 of the reduced model: the snapshots, their basis and the cubature.

use std::time::{Duration, Instant};

use glam::DVec3;

use super::snapshots::Snapshots;
use super::{
    EdgeTerm, HingeTerm, PairTerm, ReducedCertificate, ReducedInterpolator, ReducedOptions,
};
use crate::interpolation::{InterpolationError, PoseInterpolator};
use crate::linalg::dot;

impl ReducedInterpolator {
    /// The most snapshots a model is built from: `1 + (K − 1) · (samples_per_unit · (1 + 2 ·
    /// extrapolation)) + 2 (K − 1)(K − 2)` (rounded outwards), 20 for two poses by default.
    pub const MAX_SNAPSHOTS: usize = 512;

    /// Builds the reduced model of `interp`'s dihedral blend (steps 1–3 of the
    /// [module](super)); this runs `(K − 1)` times about `(1 + 2 · extrapolation) ·
    /// samples_per_unit` dihedral blends to convergence, so it belongs in loading or asset
    /// processing, not in a frame. More than [`Self::MAX_SNAPSHOTS`] snapshots (13 poses at most
    /// with the default options) are refused.
    pub fn new(
        interp: &PoseInterpolator,
        options: &ReducedOptions,
    ) -> Result<Self, InterpolationError> {
        let invalid = |option, value: f64, expected| {
            Err(InterpolationError::ReducedOption {
                option,
                value,
                expected,
            })
        };
        if !(1..=64).contains(&options.samples_per_unit) {
            return invalid(
                "samples_per_unit",
                options.samples_per_unit as f64,
                "1 to 64",
            );
        }
        if !(0.0..=4.0).contains(&options.extrapolation) {
            return invalid("extrapolation", options.extrapolation, "0 to 4");
        }
        if options.cubature == 0 {
            return invalid("cubature", 0.0, "at least 1");
        }
        if !(options.bending >= 0.0 && options.bending.is_finite()) {
            return invalid("bending", options.bending, "a finite number, at least 0");
        }
        let start = Instant::now();
        let snapshot_count = Self::snapshot_bound(interp.pose_count(), options);
        if snapshot_count > Self::MAX_SNAPSHOTS {
            return invalid(
                "the snapshot count",
                snapshot_count as f64,
                "at most 512: fewer poses, samples_per_unit or extrapolation",
            );
        }
        // 1. snapshots, then 2–3 and the certificate, refined until it holds
        let mut snapshots = Snapshots::new(interp, options)?;
        let (mut model, certificate) = Self::certified(interp, options, &mut snapshots)?;
        model.certificate = certificate;
        model.build_time = start.elapsed();
        model.certificate.time = model.build_time;
        Ok(model)
    }

    /// The snapshots before the certificate's refinement: the reference, per other pose
    /// `samples_per_unit · (1 + 2 · extrapolation)` (rounded outwards), per pair sixteen.
    fn snapshot_bound(k: usize, options: &ReducedOptions) -> usize {
        let unit = options.samples_per_unit;
        let beyond = (options.extrapolation * unit as f64).ceil() as usize;
        let others = k.saturating_sub(1);
        1 + others * (unit + 2 * beyond) + 8 * others.saturating_sub(1) * others
    }

    /// Steps 2–3 and the pairs' cross terms, from `snapshots`.
    pub(super) fn assemble(
        interp: &PoseInterpolator,
        options: &ReducedOptions,
        snapshots: &Snapshots,
    ) -> Self {
        let (k, n, reference) = (
            interp.pose_count(),
            interp.vertex_count(),
            interp.reference(),
        );
        let positions = &snapshots.positions;
        // 2. basis
        let s_count = positions.len();
        let mut mean = vec![DVec3::ZERO; n];
        for p in positions {
            for (m, x) in mean.iter_mut().zip(p) {
                *m += x.as_dvec3();
            }
        }
        for m in &mut mean {
            *m /= s_count as f64;
        }
        // a snapshot's difference from the mean, flattened
        let centred = |p: &[glam::Vec3]| -> Vec<f64> {
            p.iter()
                .zip(&mean)
                .flat_map(|(x, m)| (x.as_dvec3() - *m).to_array())
                .collect()
        };
        let mut columns: Vec<Vec<f64>> = Vec::new();
        let mut largest: f64 = 0.0;
        for p in positions {
            let mut c = centred(p);
            let norm = dot(&c, &c).sqrt();
            largest = largest.max(norm);
            for _ in 0..2 {
                for b in &columns {
                    let d = dot(&c, b);
                    for (x, y) in c.iter_mut().zip(b) {
                        *x -= d * y;
                    }
                }
            }
            let rest = dot(&c, &c).sqrt();
            // what is left of a snapshot the others already span is round-off (snapshots are in single
            // precision)
            if rest > 1e-7 * norm.max(largest) && rest > 0.0 {
                c.iter_mut().for_each(|x| *x /= rest);
                columns.push(c);
            }
        }
        let r = columns.len();
        let mut coefficients = vec![0.0; s_count * r];
        for (s, p) in positions.iter().enumerate() {
            let d = centred(p);
            for (j, b) in columns.iter().enumerate() {
                coefficients[s * r + j] = dot(&d, b);
            }
        }
        let mut basis = vec![0.0f32; 3 * n * r];
        for (j, b) in columns.iter().enumerate() {
            for (row, x) in b.iter().enumerate() {
                basis[row * r + j] = *x as f32;
            }
        }

        // 3. cubature: every stride-th element, each standing for the stride around it
        let stride_pick = |count: usize| -> Vec<usize> {
            let m = options.cubature.min(count);
            (0..m).map(|i| (2 * i + 1) * count / (2 * m)).collect()
        };
        let mut slot = vec![u32::MAX; n];
        let mut sampled: Vec<u32> = Vec::new();
        let mut local = |v: u32| -> u32 {
            if slot[v as usize] == u32::MAX {
                slot[v as usize] = sampled.len() as u32;
                sampled.push(v);
            }
            slot[v as usize]
        };
        let reference_pose = &interp.poses[reference];
        let all_edges = &interp.edges;
        let picked = stride_pick(all_edges.len());
        let edge_share = 1.0 / picked.len().max(1) as f64;
        let mut edges = Vec::with_capacity(picked.len());
        let mut edge_values = Vec::with_capacity(picked.len() * k);
        for &e in &picked {
            let [a, b] = all_edges[e];
            let rest = reference_pose[a as usize].distance(reference_pose[b as usize]);
            edges.push(EdgeTerm {
                ends: [local(a), local(b)],
                scale: edge_share.sqrt() / rest.max(f64::MIN_POSITIVE),
            });
            for p in &interp.poses {
                edge_values.push(p[a as usize].distance(p[b as usize]));
            }
        }
        let all_hinges: Vec<_> = interp.dihedral.hinge_terms().collect();
        let mean_weight =
            all_hinges.iter().map(|h| h.2).sum::<f64>() / all_hinges.len().max(1) as f64;
        let picked = stride_pick(all_hinges.len());
        let hinge_share = options.bending / picked.len().max(1) as f64;
        let mut hinges = Vec::with_capacity(picked.len());
        let mut hinge_values = Vec::with_capacity(picked.len() * k);
        for &h in &picked {
            let (vertices, signs, weight, angles) = all_hinges[h];
            hinges.push(HingeTerm {
                vertices: vertices.map(&mut local),
                signs,
                scale: (hinge_share * weight / mean_weight).sqrt(),
            });
            hinge_values.extend_from_slice(angles);
        }
        let sampled_mean = sampled.iter().map(|&v| mean[v as usize]).collect();
        let sampled_basis = sampled
            .iter()
            .flat_map(|&v| (0..3 * r).map(move |e| (3 * v as usize + e / r, e % r)))
            .map(|(row, j)| columns[j][row])
            .collect();

        let mut model = Self {
            pairs: Vec::new(),
            pose_count: k,
            reference,
            modes: r,
            mean,
            basis,
            snapshot_weights: snapshots.weights.clone(),
            coefficients,
            axes: snapshots.axes.clone(),
            sampled_mean,
            sampled_basis,
            edges,
            edge_values,
            hinges,
            hinge_values,
            coefficient_scale: {
                let (lo, hi) = reference_pose.iter().fold(
                    (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
                    |(lo, hi), p| (lo.min(*p), hi.max(*p)),
                );
                1.0 / (n as f64 * lo.distance_squared(hi)).max(f64::MIN_POSITIVE)
            },
            certificate: ReducedCertificate::default(),
            guard_limit: f64::INFINITY,
            build_time: Duration::ZERO,
        };
        // each pair's cross term: what its four snapshots hold beyond the sum of the poses'
        // contributions
        let mut added = vec![0.0; r];
        for ([a, b], grid) in &snapshots.pairs {
            let difference = |s: usize, added: &mut [f64]| -> Vec<f64> {
                let w = &model.snapshot_weights[s];
                model.additive(w, added);
                (0..r)
                    .map(|j| model.coefficients[s * r + j] - added[j])
                    .collect()
            };
            let differences = grid.iter().map(|&s| difference(s, &mut added)).collect();
            model.pairs.push(PairTerm {
                poses: [*a, *b],
                differences,
            });
        }
        model
    }
}
