//! Small dense symmetric positive definite systems (a few hundred rows at most), row-major: the
//! Cholesky factor in place, then solves with it on `N` interleaved right-hand sides.

/// Overwrites the lower triangle of `a` (`n × n`, row-major, symmetric) with its Cholesky factor
/// `L` (`A = L Lᵀ`). `Err(j)` when the pivot of row `j` is not positive and finite: `A` is not
/// numerically positive definite.
pub(crate) fn cholesky_in_place(a: &mut [f64], n: usize) -> Result<(), usize> {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if d <= 0.0 || !d.is_finite() {
            return Err(j);
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    Ok(())
}

/// Solves `L Lᵀ x = b` in place for `N` interleaved right-hand sides (`b`: `n` rows), with `l`
/// from [`cholesky_in_place`]. Allocates nothing.
pub(crate) fn cholesky_solve_in_place<const N: usize>(l: &[f64], n: usize, b: &mut [[f64; N]]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            for c in 0..N {
                s[c] -= l[i * n + k] * b[k][c];
            }
        }
        for c in 0..N {
            s[c] /= l[i * n + i];
        }
        b[i] = s;
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            for c in 0..N {
                s[c] -= l[k * n + i] * b[k][c];
            }
        }
        for c in 0..N {
            s[c] /= l[i * n + i];
        }
        b[i] = s;
    }
}
