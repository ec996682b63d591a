//! L-BFGS memory and the two-loop recursion (Nocedal & Wright, algorithm 7.4) on flat `f64`
//! vectors, with the initial inverse Hessian supplied by the caller (a sparse Cholesky solve).

use crate::linalg::dot;

#[derive(Debug, Clone)]
pub(crate) struct LbfgsState {
    m: usize,
    dim: usize,
    s: Vec<f64>,
    y: Vec<f64>,
    rho: Vec<f64>,
    alpha: Vec<f64>,
    head: usize,
    len: usize,
}

impl LbfgsState {
    pub(crate) fn new(m: usize, dim: usize) -> Self {
        let m = m.clamp(1, 64);
        Self {
            m,
            dim,
            s: vec![0.0; m * dim],
            y: vec![0.0; m * dim],
            rho: vec![0.0; m],
            alpha: vec![0.0; m],
            head: 0,
            len: 0,
        }
    }

    pub(crate) fn history(&self) -> usize {
        self.m
    }

    pub(crate) fn dim(&self) -> usize {
        self.dim
    }

    pub(crate) fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
    }

    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// Stores the pair `s = x₊ − x`, `y = ∇₊ − ∇` given as `x₊, x, ∇₊, ∇`; skipped unless
    /// `yᵀs > 0` (curvature condition), which keeps the implied Hessian positive definite.
    pub(crate) fn push(&mut self, x_new: &[f64], x_old: &[f64], g_new: &[f64], g_old: &[f64]) {
        let d = self.dim;
        let c = self.head;
        let (s, y) = (
            &mut self.s[c * d..(c + 1) * d],
            &mut self.y[c * d..(c + 1) * d],
        );
        let mut ys = 0.0;
        let mut ss = 0.0;
        let mut yy = 0.0;
        for k in 0..d {
            s[k] = x_new[k] - x_old[k];
            y[k] = g_new[k] - g_old[k];
            ys += s[k] * y[k];
            ss += s[k] * s[k];
            yy += y[k] * y[k];
        }
        if ys > 1e-12 * (ss * yy).sqrt() && ys.is_finite() {
            self.rho[c] = 1.0 / ys;
            self.head = (self.head + 1) % self.m;
            self.len = (self.len + 1).min(self.m);
        }
    }

    /// First loop: turns `q` (the gradient on entry) into the vector the initial inverse Hessian
    /// is applied to.
    pub(crate) fn first_loop(&mut self, q: &mut [f64]) {
        let d = self.dim;
        for j in 0..self.len {
            let c = (self.head + self.m - 1 - j) % self.m;
            let s = &self.s[c * d..(c + 1) * d];
            let a = self.rho[c] * dot(s, q);
            self.alpha[c] = a;
            for (qk, yk) in q.iter_mut().zip(&self.y[c * d..(c + 1) * d]) {
                *qk -= a * yk;
            }
        }
    }

    /// Second loop: `z` (`H₀ q` on entry) becomes the approximate `H ∇`.
    pub(crate) fn second_loop(&self, z: &mut [f64]) {
        let d = self.dim;
        for j in (0..self.len).rev() {
            let c = (self.head + self.m - 1 - j) % self.m;
            let b = self.rho[c] * dot(&self.y[c * d..(c + 1) * d], z);
            let coef = self.alpha[c] - b;
            for (zk, sk) in z.iter_mut().zip(&self.s[c * d..(c + 1) * d]) {
                *zk += coef * sk;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a quadratic with Hessian diag(1..=n) and H₀ = I, the two-loop direction after n
    /// exact steps is the Newton direction.
    #[test]
    fn recovers_newton_on_a_quadratic() {
        let n = 4;
        let h: Vec<f64> = (1..=n).map(|k| k as f64).collect();
        let grad = |x: &[f64]| -> Vec<f64> { x.iter().zip(&h).map(|(a, b)| a * b - 1.0).collect() };
        let mut st = LbfgsState::new(8, n);
        let mut x = vec![0.0; n];
        for _ in 0..12 {
            let g = grad(&x);
            let mut q = g.clone();
            st.first_loop(&mut q);
            st.second_loop(&mut q);
            // exact line search on the quadratic along -q
            let hq: f64 = q.iter().zip(&h).map(|(a, b)| a * a * b).sum();
            let t = dot(&g, &q) / hq.max(1e-300);
            let xn: Vec<f64> = x.iter().zip(&q).map(|(a, b)| a - t * b).collect();
            let gn = grad(&xn);
            st.push(&xn, &x, &gn, &g);
            x = xn;
        }
        for (k, v) in x.iter().enumerate() {
            assert!((v - 1.0 / h[k]).abs() < 1e-9, "{x:?}");
        }
    }
}
