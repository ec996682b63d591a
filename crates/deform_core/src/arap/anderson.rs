//! Anderson acceleration (type II, Walker & Ni 2011) of a fixed-point map `x ↦ G(x)` on flat
//! `f64` vectors, with a fixed history and preallocated storage.

use crate::linalg::dot;

/// History of residual and map differences, in ring buffers of `m` columns.
#[derive(Debug, Clone)]
pub(crate) struct AndersonState {
    m: usize,
    dim: usize,
    /// `m` columns of `Δf = f_k − f_{k−1}`.
    df: Vec<f64>,
    /// `m` columns of `Δg = g_k − g_{k−1}`.
    dg: Vec<f64>,
    /// Gram matrix `Δfᵀ Δf`, m × m.
    gram: Vec<f64>,
    head: usize,
    len: usize,
    f_prev: Vec<f64>,
    g_prev: Vec<f64>,
    has_prev: bool,
    // small-system scratch
    a: Vec<f64>,
    rhs: Vec<f64>,
}

impl AndersonState {
    pub(crate) fn new(m: usize, dim: usize) -> Self {
        let m = m.clamp(1, 32);
        Self {
            m,
            dim,
            df: vec![0.0; m * dim],
            dg: vec![0.0; m * dim],
            gram: vec![0.0; m * m],
            head: 0,
            len: 0,
            f_prev: vec![0.0; dim],
            g_prev: vec![0.0; dim],
            has_prev: false,
            a: vec![0.0; m * m],
            rhs: vec![0.0; m],
        }
    }

    pub(crate) fn history(&self) -> usize {
        self.m
    }

    pub(crate) fn dim(&self) -> usize {
        self.dim
    }

    /// Forgets everything (a new solve).
    pub(crate) fn clear(&mut self) {
        self.len = 0;
        self.head = 0;
        self.has_prev = false;
    }

    /// Forgets the differences but keeps the last iterate (after a rejected step).
    pub(crate) fn restart(&mut self) {
        self.len = 0;
        self.head = 0;
    }

    /// Records the iterate's residual `f = G(x) − x` and map value `g = G(x)`.
    pub(crate) fn push(&mut self, f: &[f64], g: &[f64]) {
        if self.has_prev {
            let col = self.head;
            let d = self.dim;
            {
                let dfc = &mut self.df[col * d..(col + 1) * d];
                for ((o, a), b) in dfc.iter_mut().zip(f).zip(&self.f_prev) {
                    *o = a - b;
                }
                let dgc = &mut self.dg[col * d..(col + 1) * d];
                for ((o, a), b) in dgc.iter_mut().zip(g).zip(&self.g_prev) {
                    *o = a - b;
                }
            }
            self.len = (self.len + 1).min(self.m);
            for other in 0..self.m {
                if other != col && !self.is_live(other) {
                    continue;
                }
                let v = dot(
                    &self.df[col * d..(col + 1) * d],
                    &self.df[other * d..(other + 1) * d],
                );
                self.gram[col * self.m + other] = v;
                self.gram[other * self.m + col] = v;
            }
            self.head = (self.head + 1) % self.m;
        }
        self.f_prev.copy_from_slice(f);
        self.g_prev.copy_from_slice(g);
        self.has_prev = true;
    }

    /// Whether ring slot `c` holds a live column (the `len` slots before `head`).
    fn is_live(&self, c: usize) -> bool {
        (0..self.len).any(|k| (self.head + self.m - 1 - k) % self.m == c)
    }

    /// Writes the accelerated iterate `g − Δg γ`, `γ = argmin ‖f − Δf γ‖`, into `out`. Returns
    /// false (and leaves `out` alone) when there is no history or the small system is singular.
    /// `f`, `g`: the latest pushed residual and map value.
    pub(crate) fn extrapolate(&mut self, f: &[f64], g: &[f64], out: &mut [f64]) -> bool {
        if self.len == 0 {
            return false;
        }
        let (m, d, k) = (self.m, self.dim, self.len);
        // live columns, most recent first
        let col = |j: usize| (self.head + m - 1 - j) % m;
        let mut trace = 0.0;
        for r in 0..k {
            for c in 0..k {
                self.a[r * k + c] = self.gram[col(r) * m + col(c)];
            }
            trace += self.a[r * k + r];
            self.rhs[r] = dot(&self.df[col(r) * d..(col(r) + 1) * d], f);
        }
        if trace <= 0.0 || !trace.is_finite() {
            return false;
        }
        let reg = 1e-10 * trace / k as f64;
        for r in 0..k {
            self.a[r * k + r] += reg;
        }
        if !solve_dense(&mut self.a[..k * k], &mut self.rhs[..k], k) {
            return false;
        }
        out.copy_from_slice(g);
        for j in 0..k {
            let gamma = self.rhs[j];
            let c = col(j);
            for (o, v) in out.iter_mut().zip(&self.dg[c * d..(c + 1) * d]) {
                *o -= gamma * v;
            }
        }
        out.iter().all(|v| v.is_finite())
    }
}

/// Gaussian elimination with partial pivoting on a k × k row-major system; `b` becomes x.
fn solve_dense(a: &mut [f64], b: &mut [f64], k: usize) -> bool {
    for c in 0..k {
        let p = (c..k)
            .max_by(|&i, &j| a[i * k + c].abs().total_cmp(&a[j * k + c].abs()))
            .unwrap();
        if a[p * k + c].abs() < 1e-300 {
            return false;
        }
        if p != c {
            for j in 0..k {
                a.swap(p * k + j, c * k + j);
            }
            b.swap(p, c);
        }
        for r in c + 1..k {
            let f = a[r * k + c] / a[c * k + c];
            for j in c..k {
                a[r * k + j] -= f * a[c * k + j];
            }
            b[r] -= f * b[c];
        }
    }
    for c in (0..k).rev() {
        let mut s = b[c];
        for j in c + 1..k {
            s -= a[c * k + j] * b[j];
        }
        b[c] = s / a[c * k + c];
    }
    b.iter().all(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a linear contraction `G(x) = A x + c`, Anderson converges far faster than plain iteration.
    #[test]
    fn accelerates_a_linear_fixed_point() {
        let dim = 6;
        let g = |x: &[f64]| -> Vec<f64> {
            (0..dim)
                .map(|i| 0.95 * x[i] - 0.02 * x[(i + 1) % dim] + 1.0)
                .collect()
        };
        let fixed = {
            let mut x = vec![0.0; dim];
            for _ in 0..5000 {
                x = g(&x);
            }
            x
        };
        let err = |x: &[f64]| {
            x.iter()
                .zip(&fixed)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        let mut aa = AndersonState::new(4, dim);
        let mut x = vec![0.0; dim];
        for _ in 0..12 {
            let gx = g(&x);
            let f: Vec<f64> = gx.iter().zip(&x).map(|(a, b)| a - b).collect();
            aa.push(&f, &gx);
            let mut next = gx.clone();
            aa.extrapolate(&f, &gx, &mut next);
            x = next;
        }
        assert!(err(&x) < 1e-8, "anderson error {}", err(&x));
        let mut y = vec![0.0; dim];
        for _ in 0..12 {
            y = g(&y);
        }
        assert!(err(&y) > 1e-1);
    }
}
