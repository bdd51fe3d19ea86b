//! A stable content digest (64-bit FNV-1a) for run identities: which weights and settings
//! produced an evaluation directory's records. Stable across platforms and Rust releases
//! (std's `DefaultHasher` is not); not cryptographic, it only has to tell runs apart.

use std::collections::HashMap;

use candle_core::Tensor;

use adanav_sim::hash::Fnv1a;

/// An incremental FNV-1a 64 digest ([`adanav_sim::hash`]), printed as hex.
#[derive(Debug, Clone, Copy, Default)]
pub struct Digest(Fnv1a);

impl Digest {
    /// Feeds bytes.
    pub fn update(&mut self, bytes: &[u8]) {
        self.0.update(bytes);
    }

    /// The digest as 16 hex digits.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0.finish())
    }
}

/// The digest of named tensors: names in sorted order, each name, shape and f32 values
/// (little-endian), so the same weights give the same digest however they were loaded.
pub fn tensors_digest(tensors: &HashMap<String, Tensor>) -> candle_core::Result<String> {
    let mut names: Vec<&String> = tensors.keys().collect();
    names.sort();
    let mut d = Digest::default();
    for name in names {
        let t = &tensors[name];
        d.update(name.as_bytes());
        for &n in t.dims() {
            d.update(&(n as u64).to_le_bytes());
        }
        for v in t
            .flatten_all()?
            .to_dtype(candle_core::DType::F32)?
            .to_vec1::<f32>()?
        {
            d.update(&v.to_le_bytes());
        }
    }
    Ok(d.hex())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_reference_values_and_tensor_order() {
        // Reference values of 64-bit FNV-1a.
        assert_eq!(Digest::default().hex(), "cbf29ce484222325");
        let mut d = Digest::default();
        d.update(b"a");
        assert_eq!(d.hex(), "af63dc4c8601ec8c");
        let dev = candle_core::Device::Cpu;
        let a = Tensor::new(&[1f32, 2.0], &dev).unwrap();
        let b = Tensor::new(&[3f32], &dev).unwrap();
        let m1: HashMap<String, Tensor> =
            [("a".to_string(), a.clone()), ("b".to_string(), b.clone())].into();
        let m2: HashMap<String, Tensor> = [("b".to_string(), b), ("a".to_string(), a)].into();
        assert_eq!(tensors_digest(&m1).unwrap(), tensors_digest(&m2).unwrap());
        let m3: HashMap<String, Tensor> =
            [("a".to_string(), Tensor::new(&[1f32, 2.5], &dev).unwrap())].into();
        assert_ne!(tensors_digest(&m1).unwrap(), tensors_digest(&m3).unwrap());
    }
}
