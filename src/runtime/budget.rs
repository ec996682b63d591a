//! The frame budget every deformable shares ([`DeformSettings::frame_budget_ms`]).
//!
//! Each frame, before the solves, the ARAP iterations the budget affords are dealt out among the
//! deformables whose shape is not final:
//! 1. the ones that have waited [`STARVING_FRAMES`] frames or more without an iteration get one
//!    each first, longest waiting first, so that none starves;
//! 2. the rest of the budget goes one iteration at a time to the largest expected energy decrease
//!    per millisecond: a deformable's next iteration is expected to lower its energy by its last
//!    solve's first decrease times the ratio between its successive decreases, once per iteration
//!    already dealt, and to cost its measured milliseconds per iteration (the first one dealt
//!    also what a solve costs before its iterations: the start's energy and rotations). A
//!    deformable never solved yet comes first.
//!
//! The budget is wall time on the compute pool: the dealt costs add up to at most
//! `frame_budget_ms` times the threads the deformables are spread over (one when a single
//! deformable is due). One iteration is dealt every frame something is due, budget or not. A
//! Poisson deformable's solve is not iterative: it is always dealt, and its cost counts.
//!
//! [`DeformSettings::frame_budget_ms`]: crate::deform::DeformSettings::frame_budget_ms

use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// A budget in milliseconds as a duration: `None` for none, or for a value that is not a finite
/// non-negative number of milliseconds (or too long for a `Duration`).
pub(crate) fn time_budget(ms: Option<f32>) -> Option<std::time::Duration> {
    ms.filter(|ms| ms.is_finite() && *ms >= 0.0)
        .and_then(|ms| std::time::Duration::try_from_secs_f32(ms / 1e3).ok())
}

/// Frames a due deformable waits without an iteration before it is served ahead of the rest.
pub(crate) const STARVING_FRAMES: u32 = 4;

/// The assumed cost of an iteration per solver vertex before any deformable has been measured
/// (about what one thread takes on a desktop CPU).
const FIRST_MS_PER_VERTEX: f32 = 1e-4;

/// What the dealer knows of one deformable's solves, from the frames it was served.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct SolveEstimate {
    /// Milliseconds per iteration (a moving average); `None` before the first solve.
    ms_per_iteration: Option<f32>,
    /// Milliseconds a solve takes besides its iterations (a moving average).
    fixed_ms: f32,
    /// The energy decrease of the last solve's first iteration; `None` before the first solve.
    first_decrease: Option<f64>,
    /// How each iteration's decrease compared with the one before, in the last solve.
    ratio: f64,
    /// Frames the deformable has been due without an iteration.
    pub(crate) waited: u32,
}

impl SolveEstimate {
    /// Learns from a solve: `energies` before the first iteration and after each, `seconds`
    /// each iteration's time, `ms` the whole solve's.
    pub(crate) fn record(&mut self, energies: &[f64], seconds: &[f64], ms: f32, iterations: usize) {
        self.waited = 0;
        if iterations == 0 {
            return;
        }
        let in_iterations = if seconds.len() == iterations {
            (seconds.iter().sum::<f64>() * 1e3) as f32
        } else {
            ms
        };
        let per_iteration = in_iterations / iterations as f32;
        let fixed = (ms - in_iterations).max(0.0);
        (self.ms_per_iteration, self.fixed_ms) = match self.ms_per_iteration {
            Some(old) => (
                Some(0.7 * old + 0.3 * per_iteration),
                0.7 * self.fixed_ms + 0.3 * fixed,
            ),
            None => (Some(per_iteration), fixed),
        };
        let decrease = |k: usize| match (energies.get(k), energies.get(k + 1)) {
            (Some(a), Some(b)) => Some((a - b).max(0.0)),
            _ => None,
        };
        if let Some(first) = decrease(0) {
            self.first_decrease = Some(first);
            self.ratio = match decrease(1) {
                Some(second) if first > 0.0 => (second / first).clamp(0.05, 0.95),
                _ => 0.5,
            };
        }
    }

    /// Milliseconds a solve of `iterations` iterations is expected to take; `None` before the
    /// first solve.
    pub(crate) fn solve_ms(&self, iterations: u32) -> Option<f32> {
        self.ms_per_iteration
            .map(|per| self.fixed_ms + per * iterations as f32)
    }

    /// A frame due without an iteration.
    pub(crate) fn skipped(&mut self) {
        self.waited = self.waited.saturating_add(1);
    }
}

/// One deformable due this frame, as the dealer sees it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Candidate {
    pub(crate) estimate: SolveEstimate,
    /// Solver vertices (for the cost of an unmeasured deformable).
    pub(crate) vertices: usize,
    /// The most iterations it takes this frame (its own `iterations_per_frame`).
    pub(crate) most: u32,
    /// Whether its solve is iterative (ARAP) rather than one solve (Poisson).
    pub(crate) iterative: bool,
}

/// Deals a frame's iterations; its buffers are kept from frame to frame.
#[derive(Debug, Default)]
pub(crate) struct Dealer {
    pub(crate) candidates: Vec<Candidate>,
    allotted: Vec<u32>,
    starving: Vec<usize>,
    offers: BinaryHeap<Offer>,
    /// Milliseconds per iteration and solver vertex, over every measured deformable.
    ms_per_vertex: Option<f32>,
}

/// An iteration offered to candidate `index`, worth `value` (energy decrease per millisecond).
#[derive(Debug, Clone, Copy)]
struct Offer {
    value: f64,
    waited: u32,
    index: usize,
}

impl PartialEq for Offer {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Offer {}
impl PartialOrd for Offer {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Offer {
    fn cmp(&self, other: &Self) -> Ordering {
        // the larger value first, then the longer wait, then the earlier candidate
        self.value
            .total_cmp(&other.value)
            .then(self.waited.cmp(&other.waited))
            .then(other.index.cmp(&self.index))
    }
}

impl Dealer {
    /// Starts a frame's dealing.
    pub(crate) fn clear(&mut self) {
        self.candidates.clear();
    }

    /// Learns the cost per vertex of a measured solve (for deformables not measured yet).
    pub(crate) fn learn(&mut self, estimate: &SolveEstimate, vertices: usize) {
        if let (Some(ms), true) = (estimate.ms_per_iteration, vertices > 0) {
            let per_vertex = ms / vertices as f32;
            self.ms_per_vertex = Some(match self.ms_per_vertex {
                Some(old) => 0.9 * old + 0.1 * per_vertex,
                None => per_vertex,
            });
        }
    }

    /// What the next iteration of `c` costs when `dealt` are dealt already.
    fn cost(&self, c: &Candidate, dealt: u32) -> f32 {
        let per_iteration = c.estimate.ms_per_iteration.unwrap_or_else(|| {
            self.ms_per_vertex.unwrap_or(FIRST_MS_PER_VERTEX) * c.vertices.max(1) as f32
        });
        per_iteration + if dealt == 0 { c.estimate.fixed_ms } else { 0.0 }
    }

    fn value(&self, c: &Candidate, dealt: u32) -> f64 {
        match (c.iterative, c.estimate.first_decrease) {
            (false, _) | (true, None) => f64::INFINITY,
            (true, Some(first)) => {
                first * c.estimate.ratio.powi(dealt as i32) / self.cost(c, dealt).max(1e-6) as f64
            }
        }
    }

    /// Deals `budget_ms` over `threads` among [`Dealer::candidates`]: the iterations each gets
    /// this frame, in the same order.
    pub(crate) fn deal(&mut self, budget_ms: f32, threads: usize) -> &[u32] {
        let n = self.candidates.len();
        self.allotted.clear();
        self.allotted.resize(n, 0);
        self.offers.clear();
        let budget = if budget_ms.is_finite() {
            budget_ms.max(0.0)
        } else {
            f32::MAX
        };
        let capacity = budget * threads.clamp(1, n.max(1)) as f32;
        let used = self.deal_starving(capacity);
        self.deal_by_value(capacity, used);
        &self.allotted
    }

    /// 1. The starving, longest waiting first, while they fit (the first always does): the
    ///    milliseconds used, `None` when nothing was dealt.
    fn deal_starving(&mut self, capacity: f32) -> Option<f32> {
        let n = self.candidates.len();
        let (mut used, mut any_dealt) = (0.0f32, false);
        let mut starving = std::mem::take(&mut self.starving);
        starving.clear();
        starving.extend((0..n).filter(|&i| {
            self.candidates[i].estimate.waited >= STARVING_FRAMES && self.candidates[i].most > 0
        }));
        starving.sort_by_key(|&i| std::cmp::Reverse(self.candidates[i].estimate.waited));
        for &i in &starving {
            let c = &self.candidates[i];
            let cost = self.cost(c, 0);
            if any_dealt && used + cost > capacity {
                break;
            }
            self.allotted[i] = if c.iterative { 1 } else { c.most };
            used += cost;
            any_dealt = true;
        }
        self.starving = starving;
        any_dealt.then_some(used)
    }

    /// 2. The rest by value, one iteration at a time, while they fit after `used` (the first
    ///    always does when nothing was dealt yet).
    fn deal_by_value(&mut self, capacity: f32, used: Option<f32>) {
        let (mut used, mut any_dealt) = (used.unwrap_or(0.0), used.is_some());
        for i in 0..self.candidates.len() {
            let c = &self.candidates[i];
            if self.allotted[i] < c.most {
                self.offers.push(Offer {
                    value: self.value(c, self.allotted[i]),
                    waited: c.estimate.waited,
                    index: i,
                });
            }
        }
        while let Some(offer) = self.offers.pop() {
            let i = offer.index;
            let c = self.candidates[i];
            let cost = self.cost(&c, self.allotted[i]);
            if any_dealt && used + cost > capacity {
                // it does not fit; a cheaper one still may
                continue;
            }
            let dealt = if c.iterative {
                self.allotted[i] + 1
            } else {
                c.most
            };
            self.allotted[i] = dealt;
            used += cost;
            any_dealt = true;
            if dealt < c.most {
                self.offers.push(Offer {
                    value: self.value(&c, dealt),
                    waited: c.estimate.waited,
                    index: i,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measured(ms: f32, first: f64, ratio: f64, waited: u32) -> Candidate {
        Candidate {
            estimate: SolveEstimate {
                ms_per_iteration: Some(ms),
                fixed_ms: 0.0,
                first_decrease: Some(first),
                ratio,
                waited,
            },
            vertices: 5000,
            most: 8,
            iterative: true,
        }
    }

    fn unmeasured(most: u32, iterative: bool) -> Candidate {
        Candidate {
            estimate: SolveEstimate::default(),
            vertices: 5000,
            most,
            iterative,
        }
    }

    fn deal(candidates: &[Candidate], budget_ms: f32, threads: usize) -> Vec<u32> {
        let mut dealer = Dealer::default();
        dealer.candidates.extend_from_slice(candidates);
        dealer.deal(budget_ms, threads).to_vec()
    }

    #[test]
    fn the_dealt_cost_stays_inside_the_budget_times_the_threads() {
        let candidates: Vec<Candidate> = (0..100)
            .map(|i| measured(0.5 + (i % 7) as f32 * 0.1, 1.0 + i as f64, 0.6, 0))
            .collect();
        for (budget, threads) in [(4.0, 1), (8.0, 2), (16.0, 2)] {
            let dealt = deal(&candidates, budget, threads);
            let cost: f32 = dealt
                .iter()
                .zip(&candidates)
                .map(|(&k, c)| k as f32 * c.estimate.ms_per_iteration.unwrap())
                .sum();
            assert!(cost <= budget * threads as f32 + 1e-4, "{cost} ms");
            // and it is used: nothing left that another iteration would fit in
            assert!(
                cost > budget * threads as f32 - 1.2,
                "{cost} ms of {budget}"
            );
        }
    }

    #[test]
    fn the_largest_decrease_per_millisecond_is_served_first() {
        // equal costs: the larger decrease wins; equal decreases: the cheaper wins
        let dealt = deal(
            &[measured(1.0, 1.0, 0.5, 0), measured(1.0, 10.0, 0.5, 0)],
            1.0,
            1,
        );
        assert_eq!(dealt, [0, 1]);
        let dealt = deal(
            &[measured(1.0, 5.0, 0.5, 0), measured(0.5, 5.0, 0.5, 0)],
            0.5,
            1,
        );
        assert_eq!(dealt, [0, 1]);
        // diminishing returns: the second iteration of the best is worth less than a first
        // iteration of the next
        let dealt = deal(
            &[measured(1.0, 10.0, 0.1, 0), measured(1.0, 5.0, 0.5, 0)],
            2.0,
            1,
        );
        assert_eq!(dealt, [1, 1]);
    }

    #[test]
    fn what_a_solve_costs_before_its_iterations_counts_once() {
        // 1 ms per iteration: a budget of 6 ms is three iterations each; with 1 ms more to start
        // a solve, two each (1 + 2 + 1 for each deformable)
        let (mut a, mut b) = (measured(1.0, 10.0, 0.6, 0), measured(1.0, 9.0, 0.6, 0));
        assert_eq!(deal(&[a, b], 6.0, 1), [3, 3]);
        a.estimate.fixed_ms = 1.0;
        b.estimate.fixed_ms = 1.0;
        assert_eq!(deal(&[a, b], 6.0, 1), [2, 2]);
        // and it is learnt: 3 iterations of 1 ms in a 4 ms solve
        let mut e = SolveEstimate::default();
        e.record(&[4.0, 2.0, 1.0, 0.5], &[1e-3; 3], 4.0, 3);
        assert_eq!(e.ms_per_iteration, Some(1.0));
        assert!((e.fixed_ms - 1.0).abs() < 1e-5);
        assert_eq!(e.first_decrease, Some(2.0));
        assert!((e.ratio - 0.5).abs() < 1e-12);
    }

    #[test]
    fn one_iteration_is_dealt_even_when_none_fits_and_the_unmeasured_come_first() {
        let unmeasured = unmeasured(4, true);
        let dealt = deal(&[measured(2.0, 100.0, 0.5, 0), unmeasured], 0.0, 2);
        assert_eq!(dealt, [0, 1]);
    }

    #[test]
    fn none_starves() {
        // one deformable always worth far more than the others, a budget for one iteration:
        // every other is still served within a bounded number of frames
        let mut estimates: Vec<SolveEstimate> = (0..10)
            .map(|i| measured(1.0, if i == 0 { 1e6 } else { 1.0 }, 0.5, 0).estimate)
            .collect();
        let mut longest = 0;
        let mut dealer = Dealer::default();
        for _ in 0..200 {
            dealer.clear();
            dealer
                .candidates
                .extend(estimates.iter().map(|&estimate| Candidate {
                    estimate,
                    ..measured(1.0, 1.0, 0.5, 0)
                }));
            let dealt = dealer.deal(1.0, 1).to_vec();
            for (e, k) in estimates.iter_mut().zip(dealt) {
                if k > 0 {
                    let first = e.first_decrease.unwrap();
                    e.record(&[first * 2.0, first, first * 0.5], &[1e-3], 1.0, 1);
                } else {
                    e.skipped();
                    longest = longest.max(e.waited);
                }
            }
        }
        // with nine starving in turn, each waits for the eight others after STARVING_FRAMES
        assert!(longest <= STARVING_FRAMES + 9, "waited {longest} frames");
    }

    #[test]
    fn a_poisson_solve_is_dealt_whole() {
        let poisson = unmeasured(1, false);
        let dealt = deal(&[measured(1.0, 1.0, 0.5, 0), poisson], 100.0, 1);
        assert_eq!(dealt, [8, 1]);
    }
}
