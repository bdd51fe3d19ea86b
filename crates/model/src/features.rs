//! The light local encoder of the UAR inputs for server-backed models. AdaNav's UAR block
//! (Eq. 6-7) takes pooled observation features o_t and instruction features I from the base
//! model; an HTTP server returns no embeddings, so both are computed here, in Rust, from what
//! the model saw. Deterministic (no RNG, no floating-point reductions whose order depends on
//! threads), a few microseconds per frame at 224 x 224, and fixed-length.
//!
//! **o_t** ([`OBS_DIM`] = 68 values, each in [0, 1]) from the RGB frame only:
//! - a 4 x 4 grid of mean colours: 48 values (cell-major, R G B per cell, / 255);
//! - a colour histogram over 8 bins per pixel (one bit per channel, threshold 128): 8 values,
//!   each the fraction of pixels in the bin;
//! - edge energy in the 4 x 3 (columns x rows) coarse cells: 12 values, the mean absolute
//!   horizontal + vertical luma difference in the cell, / 255 (doors, furniture outlines and
//!   wall corners give edges; an open floor gives none).
//!
//! **I** ([`INSTR_DIM`] = 256 values) from the instruction: a hashed bag of lower-cased words
//! and word bigrams (FNV-1a 64 of the token, bucket = hash mod 256, sign from bit 63 so that
//! collisions cancel on average instead of piling up), L2-normalised (all zeros for an empty
//! instruction).

/// Length of the observation features.
pub const OBS_DIM: usize = 4 * 4 * 3 + 8 + 4 * 3;

/// Length of the instruction features.
pub const INSTR_DIM: usize = 256;

/// Observation features o_t of an RGB8 row-major frame (`rgb.len() == width * height * 3`;
/// a mismatched or empty buffer gives all zeros).
pub fn obs_features(rgb: &[u8], width: u32, height: u32) -> Vec<f32> {
    let (w, h) = (width as usize, height as usize);
    let mut out = vec![0f32; OBS_DIM];
    if w == 0 || h == 0 || rgb.len() != w * h * 3 {
        return out;
    }
    let mut sums = [[0u64; 3]; 16];
    let mut counts = [0u64; 16];
    let mut hist = [0u64; 8];
    let mut edge = [0u64; 12];
    let mut edge_n = [0u64; 12];
    let luma = |i: usize| -> i32 {
        // Integer BT.601 luma, exact and order-independent.
        (299 * rgb[i] as i32 + 587 * rgb[i + 1] as i32 + 114 * rgb[i + 2] as i32) / 1000
    };
    for y in 0..h {
        let gy = y * 4 / h;
        let ey = y * 3 / h;
        for x in 0..w {
            let i = (y * w + x) * 3;
            let g = gy * 4 + x * 4 / w;
            for c in 0..3 {
                sums[g][c] += rgb[i + c] as u64;
            }
            counts[g] += 1;
            let bin = ((rgb[i] >= 128) as usize) << 2
                | ((rgb[i + 1] >= 128) as usize) << 1
                | (rgb[i + 2] >= 128) as usize;
            hist[bin] += 1;
            let e = ey * 4 + x * 4 / w;
            let l = luma(i);
            let mut d = 0;
            if x + 1 < w {
                d += (luma(i + 3) - l).unsigned_abs() as u64;
            }
            if y + 1 < h {
                d += (luma(i + w * 3) - l).unsigned_abs() as u64;
            }
            edge[e] += d;
            edge_n[e] += 1;
        }
    }
    for g in 0..16 {
        for c in 0..3 {
            out[g * 3 + c] = sums[g][c] as f32 / (counts[g].max(1) as f32 * 255.0);
        }
    }
    let n = (w * h) as f32;
    for b in 0..8 {
        out[48 + b] = hist[b] as f32 / n;
    }
    for e in 0..12 {
        // Two differences per pixel at most: / (2 * 255) keeps the value in [0, 1].
        out[56 + e] = edge[e] as f32 / (edge_n[e].max(1) as f32 * 510.0);
    }
    out
}

/// Instruction features I: hashed, signed bag of words and bigrams, L2-normalised.
pub fn instr_features(instruction: &str) -> Vec<f32> {
    let words: Vec<String> = instruction
        .split(|c: char| !c.is_alphanumeric() && c != '\'')
        .filter(|w| !w.is_empty())
        .map(|w| w.to_lowercase())
        .collect();
    let mut v = vec![0f64; INSTR_DIM];
    let mut add = |token: &str| {
        let h = adanav_sim::hash::fnv1a64(token.as_bytes());
        let sign = if h >> 63 == 1 { -1.0 } else { 1.0 };
        v[(h % INSTR_DIM as u64) as usize] += sign;
    };
    for w in &words {
        add(w);
    }
    for pair in words.windows(2) {
        add(&format!("{} {}", pair[0], pair[1]));
    }
    let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    v.into_iter()
        .map(|x| if norm > 0.0 { (x / norm) as f32 } else { 0.0 })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obs_features_of_plain_and_split_frames() {
        let (w, h) = (8u32, 8u32);
        let red: Vec<u8> = (0..w * h).flat_map(|_| [255u8, 0, 0]).collect();
        let f = obs_features(&red, w, h);
        assert_eq!(f.len(), OBS_DIM);
        assert_eq!(&f[0..3], &[1.0, 0.0, 0.0]);
        assert_eq!(f[48 + 4], 1.0); // bin R=1,G=0,B=0
        assert!(f[56..].iter().all(|e| *e == 0.0)); // flat: no edges
                                                    // Left half black, right half white: an edge in the middle columns only.
        let split: Vec<u8> = (0..h)
            .flat_map(|_| (0..w).flat_map(|x| if x < 4 { [0u8; 3] } else { [255u8; 3] }))
            .collect();
        let g = obs_features(&split, w, h);
        assert!(g[56 + 1] > 0.0 && g[56] == 0.0 && g[56 + 3] == 0.0);
        assert!(g.iter().all(|v| (0.0..=1.0).contains(v)));
        assert_eq!(g, obs_features(&split, w, h));
        assert_eq!(obs_features(&[1, 2], w, h), vec![0.0; OBS_DIM]);
    }

    #[test]
    fn instr_features_are_normalised_and_order_sensitive() {
        let a = instr_features("Walk past the sofa and stop at the door.");
        assert_eq!(a.len(), INSTR_DIM);
        let n: f32 = a.iter().map(|x| x * x).sum();
        assert!((n - 1.0).abs() < 1e-5);
        assert_eq!(a, instr_features("walk past the SOFA and stop at the door"));
        // Same words, other order: the bigrams differ.
        assert_ne!(a, instr_features("door the at stop and sofa the past walk"));
        assert!(instr_features("").iter().all(|x| *x == 0.0));
    }
}
