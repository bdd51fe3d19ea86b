use adanav_model::embedded::transformer::Decoder;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use std::time::Instant;
fn main() {
    let dev = Device::Cpu;
    for (layers, d, heads) in [
        (3usize, 128usize, 4usize),
        (1, 128, 4),
        (3, 96, 3),
        (3, 128, 2),
    ] {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
        let dec = Decoder::new(d, layers, heads, 4, vb).unwrap();
        let (b, t_len) = (64usize, 110usize);
        let x =
            candle_core::Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, t_len, d), &dev).unwrap())
                .unwrap();
        for _ in 0..2 {
            let t = Instant::now();
            let h = dec.forward(x.as_tensor(), None, true).unwrap();
            let l = h.sqr().unwrap().sum_all().unwrap();
            let f = t.elapsed().as_secs_f64();
            let _g = l.backward().unwrap();
            println!(
                "decoder L={layers} d={d} H={heads} B={b} T={t_len}: fwd {f:.3}s fwd+bwd {:.3}s",
                t.elapsed().as_secs_f64()
            );
        }
    }
}
