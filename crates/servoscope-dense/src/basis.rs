//! Completing orthonormal columns to a basis.

use nalgebra::{DMatrix, DVector, RealField};

/// Up to this many rows the residual of every candidate is computed exactly; above, the
/// residuals are tracked (see [`complete_basis`]).
const EXACT_ROWS: usize = 64;

/// Extends the orthonormal columns `q` (rows × k) to `cols` orthonormal columns (k ≤ cols ≤
/// rows; `cols = rows` gives a full basis), the first k being `q`'s. Each new column is the
/// unit vector e_i with the largest residual after projecting out the columns so far (the
/// first on ties), orthogonalised by modified Gram–Schmidt twice. Up to 64 rows every
/// candidate is orthogonalised and its residual measured (O(rows² · cols²), what the BLAS
/// shim's small matrices need); above, the residual of e_i is tracked as 1 − Σ_b b_i²
/// (O(rows · cols²), for the tall unfoldings of the TP transformation, 10⁴–10⁵ rows).
///
/// # Panics
/// If `cols < k` or `cols > rows`.
pub fn complete_basis<T: RealField + Copy>(q: &DMatrix<T>, cols: usize) -> DMatrix<T> {
    let rows = q.nrows();
    assert!(
        q.ncols() <= cols && cols <= rows,
        "complete_basis: {} columns of {rows} rows to {cols}",
        q.ncols()
    );
    let mut basis: Vec<DVector<T>> = q.column_iter().map(|c| c.into_owned()).collect();
    // covered[i] = Σ_b b_i² = 1 − (residual of e_i)², for the tracked variant.
    let mut covered: Vec<T> = if rows > EXACT_ROWS {
        (0..rows)
            .map(|i| basis.iter().fold(T::zero(), |s, b| s + b[i] * b[i]))
            .collect()
    } else {
        Vec::new()
    };
    while basis.len() < cols {
        let (norm, x) = if rows > EXACT_ROWS {
            let mut e = 0;
            for i in 1..rows {
                if covered[i] < covered[e] {
                    e = i;
                }
            }
            let x = orthogonalised(&basis, rows, e);
            (x.norm(), x)
        } else {
            let mut best: Option<(T, DVector<T>)> = None;
            for e in 0..rows {
                let x = orthogonalised(&basis, rows, e);
                let norm = x.norm();
                if best.as_ref().is_none_or(|(n, _)| norm > *n) {
                    best = Some((norm, x));
                }
            }
            best.expect("rows ≥ cols > 0")
        };
        let x = x / norm;
        for (c, xi) in covered.iter_mut().zip(x.iter()) {
            *c += *xi * *xi;
        }
        basis.push(x);
    }
    if basis.is_empty() {
        return DMatrix::zeros(rows, 0);
    }
    DMatrix::from_columns(&basis)
}

/// The unit vector e_`e` with the `basis` projected out (modified Gram–Schmidt, twice).
fn orthogonalised<T: RealField + Copy>(basis: &[DVector<T>], rows: usize, e: usize) -> DVector<T> {
    let mut x = DVector::<T>::zeros(rows);
    x[e] = T::one();
    for _ in 0..2 {
        for b in basis {
            let p = b.dot(&x);
            x -= b * p;
        }
    }
    x
}
