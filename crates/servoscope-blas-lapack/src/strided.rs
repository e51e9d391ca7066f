//! Fortran arrays and scalars as the routines see them: column-major views with a leading
//! dimension, and the by-pointer character and integer arguments.

use nalgebra::{DMatrix, RealField};
use std::os::raw::{c_char, c_int};

/// Column-major view of a read-only Fortran array: element (i, j) is `data[i + j * ld]`.
pub(crate) struct Strided<'a, T> {
    data: &'a [T],
    ld: usize,
}

impl<T: Copy> Strided<'_, T> {
    pub(crate) fn get(&self, i: usize, j: usize) -> T {
        self.data[i + j * self.ld]
    }
}

/// Column-major view of a Fortran array the routine writes.
pub(crate) struct StridedMut<'a, T> {
    data: &'a mut [T],
    ld: usize,
}

impl<T: Copy> StridedMut<'_, T> {
    pub(crate) fn get(&self, i: usize, j: usize) -> T {
        self.data[i + j * self.ld]
    }
    pub(crate) fn set(&mut self, i: usize, j: usize, value: T) {
        self.data[i + j * self.ld] = value;
    }
}

/// Elements a Fortran `rows × cols` array with leading dimension `ld` spans.
fn span(rows: usize, cols: usize, ld: usize) -> usize {
    if rows == 0 || cols == 0 {
        0
    } else {
        ld * (cols - 1) + rows
    }
}

/// A read-only input array. Inputs may alias each other (BLAS allows A = B), so they are
/// shared slices.
///
/// # Safety
/// `ptr` must point to at least `span(rows, cols, ld)` valid elements that nothing writes
/// while the view lives.
pub(crate) unsafe fn strided<'a, T>(
    ptr: *const T,
    rows: usize,
    cols: usize,
    ld: usize,
) -> Strided<'a, T> {
    let len = span(rows, cols, ld);
    let data = if len == 0 {
        &[]
    } else {
        std::slice::from_raw_parts(ptr, len)
    };
    Strided { data, ld }
}

/// An output (or in-out) array.
///
/// # Safety
/// `ptr` must point to at least `span(rows, cols, ld)` valid elements that no other view or
/// argument of the call overlaps (as BLAS/LAPACK require of outputs).
pub(crate) unsafe fn strided_mut<'a, T>(
    ptr: *mut T,
    rows: usize,
    cols: usize,
    ld: usize,
) -> StridedMut<'a, T> {
    let len = span(rows, cols, ld);
    let data = if len == 0 {
        &mut []
    } else {
        std::slice::from_raw_parts_mut(ptr, len)
    };
    StridedMut { data, ld }
}

/// A character argument, upper-cased.
pub(crate) fn upper(c: *const c_char) -> u8 {
    // SAFETY: callers pass a pointer to one character, as the Fortran ABI requires.
    unsafe { (*c as u8).to_ascii_uppercase() }
}

/// An integer argument.
pub(crate) fn dim(ptr: *const c_int) -> i64 {
    // SAFETY: the Fortran ABI passes every integer argument by pointer.
    unsafe { i64::from(*ptr) }
}

/// Writes the `info` output.
pub(crate) fn set_info(info: *mut c_int, value: c_int) {
    // SAFETY: `info` is an output integer of the routine.
    unsafe { *info = value };
}

/// Reads the `uplo` triangle of an n×n symmetric Fortran array into a full matrix.
pub(crate) fn symmetric_from<T: RealField + Copy>(
    a: &StridedMut<T>,
    n: usize,
    uplo: u8,
) -> DMatrix<T> {
    DMatrix::from_fn(n, n, |i, j| {
        let (r, c) = if (uplo == b'U') == (i <= j) {
            (i, j)
        } else {
            (j, i)
        };
        a.get(r, c)
    })
}

/// Whether (i, j) lies in the `uplo` triangle (diagonal included).
pub(crate) fn in_triangle(uplo: u8, i: usize, j: usize) -> bool {
    if uplo == b'U' {
        i <= j
    } else {
        i >= j
    }
}
