//! Row-major matrix products on the `gemm` crate (the one burn's flex backend uses), and the
//! elementwise functions of the fused training pass: a branch-free `exp` that the compiler
//! vectorises, and the sigmoid and tanh built on it.
//!
//! Every product here runs on the calling thread (`Parallelism::None`); the fused pass splits its
//! work over threads itself, by sequences, so that results depend only on the number of parts.

use gemm::{gemm, Parallelism};

/// A matrix operand: a row-major `[rows, cols]` slice, read as stored or transposed.
#[derive(Clone, Copy)]
pub struct M<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    /// Distance between the starts of two stored rows.
    stride: usize,
    transposed: bool,
}

/// `data` as a row-major `[rows, cols]` matrix.
pub fn m(data: &[f32], rows: usize, cols: usize) -> M<'_> {
    m_strided(data, rows, cols, cols)
}

/// `data` as a row-major `[rows, cols]` matrix whose rows start `stride` apart.
pub fn m_strided(data: &[f32], rows: usize, cols: usize, stride: usize) -> M<'_> {
    assert!(
        stride >= cols && (rows == 0 || data.len() >= (rows - 1) * stride + cols),
        "matrix of {rows} x {cols} (row stride {stride}) from {} values",
        data.len()
    );
    M {
        data,
        rows,
        cols,
        stride,
        transposed: false,
    }
}

impl<'a> M<'a> {
    /// The transpose (no copy).
    pub fn t(self) -> M<'a> {
        M {
            transposed: !self.transposed,
            ..self
        }
    }

    /// Rows and columns as read.
    fn shape(&self) -> (usize, usize) {
        if self.transposed {
            (self.cols, self.rows)
        } else {
            (self.rows, self.cols)
        }
    }

    /// Row and column strides as read.
    fn strides(&self) -> (isize, isize) {
        if self.transposed {
            (1, self.stride as isize)
        } else {
            (self.stride as isize, 1)
        }
    }
}

/// `out = a b` (or `out += a b` with `accumulate`), `out` row-major `[a.rows, b.cols]` with rows
/// `out_stride` apart.
pub fn matmul_strided(out: &mut [f32], out_stride: usize, a: M, b: M, accumulate: bool) {
    let (rows, k) = a.shape();
    let (k2, cols) = b.shape();
    assert_eq!(k, k2, "matmul: inner dimensions {k} and {k2}");
    if rows == 0 || cols == 0 {
        return;
    }
    assert!(out_stride >= cols && out.len() >= (rows - 1) * out_stride + cols);
    if k == 0 {
        if !accumulate {
            for r in 0..rows {
                out[r * out_stride..r * out_stride + cols].fill(0.0);
            }
        }
        return;
    }
    let (a_rs, a_cs) = a.strides();
    let (b_rs, b_cs) = b.strides();
    // SAFETY: the asserts above and in `m` keep every index gemm forms inside the three slices:
    // `a` and `b` cover their shapes, and `out` covers `rows` rows of `cols` at `out_stride`.
    unsafe {
        gemm(
            rows,
            cols,
            k,
            out.as_mut_ptr(),
            1,
            out_stride as isize,
            accumulate,
            a.data.as_ptr(),
            a_cs,
            a_rs,
            b.data.as_ptr(),
            b_cs,
            b_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            Parallelism::None,
        );
    }
}

/// `out = a b`, or `out += a b` with `accumulate`; `out` is `[a.rows, b.cols]`, contiguous.
pub fn matmul(out: &mut [f32], a: M, b: M, accumulate: bool) {
    let cols = b.shape().1;
    matmul_strided(out, cols, a, b, accumulate);
}

/// Adds `bias` to every row of `x` (`[rows, bias.len()]`).
pub fn add_bias(x: &mut [f32], bias: &[f32]) {
    for row in x.chunks_exact_mut(bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

/// Adds the column sums of `x` (`[rows, out.len()]`) to `out`.
pub fn add_column_sums(out: &mut [f32], x: &[f32]) {
    for row in x.chunks_exact(out.len()) {
        for (o, v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

/// `max(x, 0)` in place.
pub fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

/// Zeroes the gradient `g` where the ReLU output `y` is 0 (burn's rule: no gradient at 0).
pub fn relu_backward(g: &mut [f32], y: &[f32]) {
    for (g, &y) in g.iter_mut().zip(y) {
        if y <= 0.0 {
            *g = 0.0;
        }
    }
}

/// `e^x` for f32, within 2 ulp over the normal range: Cody-Waite reduction by ln 2 and a
/// degree-6 polynomial (Cephes `expf`), written without branches so that loops over it vectorise.
/// Saturates at the smallest normal float (about 1.2e-38) below -87.3 and near `f32::MAX` above
/// 88.7.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.336_54, 88.722_83);
    // Round to nearest by the 1.5 * 2^23 trick (|x log2 e| < 2^22 here): `f32::round` is a libm
    // call that keeps the loop from vectorising.
    const ROUND: f32 = 12_582_912.0;
    let n = (x * std::f32::consts::LOG2_E + ROUND) - ROUND;
    let r = x - n * 0.693_359_4 - n * (-2.121_944_4e-4);
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 5e-1;
    let p = p * r * r + r + 1.0;
    // 2^n by the exponent bits; n is in [-126, 128] after the clamp, so split it in two halves to
    // stay inside the normal range.
    let n = n as i32;
    let half = n >> 1;
    let s1 = f32::from_bits(((half + 127) as u32) << 23);
    let s2 = f32::from_bits(((n - half + 127) as u32) << 23);
    p * s1 * s2
}

/// The logistic function.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// The hyperbolic tangent, as `1 - 2 / (e^(2x) + 1)` (absolute error about 1e-7).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (exp(2.0 * x) + 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_sigmoid_and_tanh_match_the_standard_library() {
        let mut worst = [0.0f64; 3];
        let mut x = -90.0f32;
        while x < 90.0 {
            let e = exp(x) as f64;
            let want = (x as f64).exp();
            if want > 1e-37 && want < 3e38 {
                worst[0] = worst[0].max(((e - want) / want).abs());
            }
            worst[1] = worst[1].max((sigmoid(x) as f64 - 1.0 / (1.0 + (-x as f64).exp())).abs());
            worst[2] = worst[2].max((tanh(x) as f64 - (x as f64).tanh()).abs());
            x += 0.0137;
        }
        assert!(worst[0] < 3e-7, "exp relative error {}", worst[0]);
        assert!(worst[1] < 2e-7, "sigmoid absolute error {}", worst[1]);
        assert!(worst[2] < 3e-7, "tanh absolute error {}", worst[2]);
        assert!(exp(-200.0) <= 1.2e-38, "saturates at the smallest normal");
        assert!(exp(200.0).is_finite());
    }

    #[test]
    fn products_match_a_plain_triple_loop_in_every_orientation() {
        let (r, k, c) = (5, 7, 3);
        let a: Vec<f32> = (0..r * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * c).map(|i| (i as f32 * 0.71).cos()).collect();
        let naive = |i: usize, j: usize| (0..k).map(|l| a[i * k + l] * b[l * c + j]).sum::<f32>();
        let mut out = vec![1.0; r * c];
        matmul(&mut out, m(&a, r, k), m(&b, k, c), false);
        // a^T stored as [k, r] and b^T as [c, k]
        let at: Vec<f32> = (0..k * r).map(|i| a[(i % r) * k + i / r]).collect();
        let bt: Vec<f32> = (0..c * k).map(|i| b[(i % k) * c + i / k]).collect();
        let mut out_t = vec![0.0; r * c];
        matmul(&mut out_t, m(&at, k, r).t(), m(&bt, c, k).t(), false);
        let mut acc = vec![1.0; r * c];
        matmul(&mut acc, m(&a, r, k), m(&b, k, c), true);
        let mut strided = vec![9.0; r * (c + 2)];
        matmul_strided(&mut strided, c + 2, m(&a, r, k), m(&b, k, c), false);
        for i in 0..r {
            for j in 0..c {
                let want = naive(i, j);
                assert!((out[i * c + j] - want).abs() < 1e-5);
                assert!((out_t[i * c + j] - want).abs() < 1e-5);
                assert!((acc[i * c + j] - want - 1.0).abs() < 1e-5);
                assert!((strided[i * (c + 2) + j] - want).abs() < 1e-5);
            }
            assert_eq!(
                strided[i * (c + 2) + c],
                9.0,
                "the gap between rows is left alone"
            );
        }
    }
}
