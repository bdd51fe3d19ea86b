//! The f32 matrix product every host-side dense layer runs (the inference engine and the
//! decoder's training pass): register-tiled, with AVX-512 / AVX2 + FMA paths chosen at run
//! time and a portable fallback. A leaf module, so the engine and the training decoder both
//! import it and neither imports the other for it.

/// `out[m, n] = x[m, k] wt[k, n]` (row-major). Each element is one multiply-add chain over
/// `k` in order, fused where the CPU has FMA, so results do not depend on `m`, on a row's
/// neighbours or on the SIMD width used.
pub fn matmul(x: &[f32], m: usize, k: usize, wt: &[f32], n: usize, out: &mut [f32]) {
    assert!(x.len() >= m * k && wt.len() >= k * n && out.len() >= m * n);
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F; the sizes were checked above.
            unsafe { matmul_avx512(x, m, k, wt, n, out) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA; the sizes were checked above.
            unsafe { matmul_avx2(x, m, k, wt, n, out) };
            return;
        }
    }
    tiled::<16, 4, false>(x, m, k, wt, n, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn matmul_avx512(x: &[f32], m: usize, k: usize, wt: &[f32], n: usize, out: &mut [f32]) {
    tiled::<32, 8, true>(x, m, k, wt, n, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn matmul_avx2(x: &[f32], m: usize, k: usize, wt: &[f32], n: usize, out: &mut [f32]) {
    tiled::<16, 4, true>(x, m, k, wt, n, out);
}

/// Register-tiled product: `MB` rows by `NB` columns of accumulators per tile, the weight
/// row of the tile loaded once per input element and reused for the `MB` rows.
#[inline(always)]
fn tiled<const NB: usize, const MB: usize, const FMA: bool>(
    x: &[f32],
    m: usize,
    k: usize,
    wt: &[f32],
    n: usize,
    out: &mut [f32],
) {
    let full = m / MB * MB;
    let mut i0 = 0;
    while i0 < full {
        rows::<NB, MB, FMA>(&x[i0 * k..], k, wt, n, &mut out[i0 * n..]);
        i0 += MB;
    }
    while i0 < m {
        rows::<NB, 1, FMA>(&x[i0 * k..], k, wt, n, &mut out[i0 * n..]);
        i0 += 1;
    }
}

/// `a b + c`, fused when `FMA` (one rounding) or not (two): the kernels' one multiply-add,
/// shared with the engine's attention dot products.
#[inline(always)]
pub(crate) fn fmadd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        c + a * b
    }
}

/// `R` rows of the product: full `NB`-column tiles, then the remaining columns one by one
/// (the same chain per element).
#[inline(always)]
fn rows<const NB: usize, const R: usize, const FMA: bool>(
    x: &[f32],
    k: usize,
    wt: &[f32],
    n: usize,
    out: &mut [f32],
) {
    assert!(x.len() >= R * k && wt.len() >= k * n && out.len() >= (R - 1) * n + n);
    let nfull = n / NB * NB;
    let (xp, wp) = (x.as_ptr(), wt.as_ptr());
    let mut j0 = 0;
    while j0 < nfull {
        let mut acc = [[0f32; NB]; R];
        for kk in 0..k {
            // SAFETY: kk < k, j0 + NB <= n and r < R, within the lengths asserted above.
            let w = unsafe { &*(wp.add(kk * n + j0) as *const [f32; NB]) };
            for (r, a) in acc.iter_mut().enumerate() {
                // SAFETY: as above.
                let xv = unsafe { *xp.add(r * k + kk) };
                for c in 0..NB {
                    a[c] = fmadd::<FMA>(xv, w[c], a[c]);
                }
            }
        }
        for (r, a) in acc.iter().enumerate() {
            out[r * n + j0..r * n + j0 + NB].copy_from_slice(a);
        }
        j0 += NB;
    }
    for r in 0..R {
        for j in nfull..n {
            let mut a = 0f32;
            for kk in 0..k {
                a = fmadd::<FMA>(x[r * k + kk], wt[kk * n + j], a);
            }
            out[r * n + j] = a;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(x: &[f32], m: usize, k: usize, wt: &[f32], n: usize) -> Vec<f32> {
        let mut o = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut a = 0f64;
                for kk in 0..k {
                    a += x[i * k + kk] as f64 * wt[kk * n + j] as f64;
                }
                o[i * n + j] = a as f32;
            }
        }
        o
    }

    fn data(len: usize, seed: u32) -> Vec<f32> {
        (0..len)
            .map(|i| {
                let h = (i as u32).wrapping_mul(2654435761).wrapping_add(seed * 97);
                (h % 2001) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn matmul_matches_a_naive_product_and_rows_are_batch_invariant() {
        for (m, k, n) in [
            (1, 96, 288),
            (7, 96, 134),
            (13, 384, 96),
            (6, 5, 33),
            (74, 96, 384),
        ] {
            let x = data(m * k, 1);
            let wt = data(k * n, 2);
            let mut out = vec![0f32; m * n];
            matmul(&x, m, k, &wt, n, &mut out);
            let want = naive(&x, m, k, &wt, n);
            for (a, b) in out.iter().zip(&want) {
                assert!(
                    (a - b).abs() < 1e-4 * (1.0 + b.abs()),
                    "{m}x{k}x{n}: {a} vs {b}"
                );
            }
            // Each row alone gives the same bits as inside the batch.
            for i in 0..m {
                let mut one = vec![0f32; n];
                matmul(&x[i * k..(i + 1) * k], 1, k, &wt, n, &mut one);
                assert_eq!(one, out[i * n..(i + 1) * n], "row {i} of {m}x{k}x{n}");
            }
        }
    }
}
