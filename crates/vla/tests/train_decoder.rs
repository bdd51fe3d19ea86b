//! The decoder's host training pass (`Vla::loss_copy_host` + `Vla::host_backward`) against
//! candle's autograd through the same model (`Vla::loss_copy`): equal losses and equal
//! gradients for every parameter, on sequences of different lengths (so with padding),
//! with the copy head and the auxiliary frame-action loss on.

use adanav_eval::ReasoningMode;
use adanav_vla::checkpoint::init_random;
use adanav_vla::prompt::{build_prompt, FrameRef, Memory, Task};
use adanav_vla::train_decoder::HostDecoder;
use adanav_vla::vision::test_frame;
use adanav_vla::vla::{CopySpan, Piece};
use adanav_vla::{VlaConfig, VlaTokenizer};
use candle_core::Tensor;

const CORPUS: &[&str] = &[
    "walk past the red sofa and stop near the blue table .",
    "go up the stairs , turn left at the lamp and wait by the bed .",
    "move forward 25 cm",
    "turn left 15 degrees",
    "stop",
    "done 1 of 2 . now : stop near the blue table .",
];

#[test]
fn host_pass_gives_candles_losses_and_gradients() {
    let tok = VlaTokenizer::build(CORPUS.iter().copied()).unwrap();
    let cfg = VlaConfig {
        copy_head: true,
        ..VlaConfig::tiny()
    };
    let net = init_random(&cfg, tok, 11, serde_json::Value::Null).unwrap();
    let special = *net.tokenizer.special();
    let vla = &net.vla;
    let frames: Vec<_> = (0..3).map(|i| test_frame(32, 32, 20 + i)).collect();
    let refs: Vec<_> = frames.iter().collect();
    let px = vla.vision().pixels(&refs, vla.device()).unwrap();
    let ft = vla.vision().forward(&px).unwrap();
    let instrs = [
        "walk past the red sofa",
        "go up the stairs , turn left at the lamp and wait by the bed .",
        "stop near the blue table .",
    ];
    let outs = [
        "done 1 of 2 . now : stop",
        "move forward 25 cm",
        "turn left 15 degrees",
    ];
    let mut seqs = Vec::new();
    let mut targets = Vec::new();
    let mut frame_actions = Vec::new();
    let mut instr_ids = Vec::new();
    for (i, (ins, out)) in instrs.iter().zip(outs).enumerate() {
        let ids = net.tokenizer.encode(ins).unwrap();
        let mut seq = build_prompt(
            &special,
            &ids,
            &Memory::default(),
            &[],
            &[],
            FrameRef { frame: i, step: i },
            Task::Reason(ReasoningMode::Summary),
        );
        let start = vla.seq_len(&seq);
        let oids = net.tokenizer.encode(out).unwrap();
        seq.push(Piece::Text(oids.clone()));
        targets.push(
            oids.iter()
                .enumerate()
                .map(|(k, &id)| (start - 1 + k, id))
                .collect::<Vec<_>>(),
        );
        // An auxiliary action label at the frame's last visual token.
        frame_actions.push(vec![(start - 2, (i % 3) as u32)]);
        seqs.push(seq);
        instr_ids.push(ids);
    }
    let lens: Vec<usize> = seqs.iter().map(|s| vla.seq_len(s)).collect();
    assert!(
        lens.iter().min() < lens.iter().max(),
        "lengths differ: padding is exercised"
    );
    let spans: Vec<CopySpan> = instr_ids
        .iter()
        .map(|ids| CopySpan { start: 1, ids })
        .collect();
    let weights = [1.0f32, 3.2, 0.5];
    let total = |loss: &Tensor, aux: &Option<Tensor>| -> Tensor {
        match aux {
            Some(a) => (loss + (a * 0.5).unwrap()).unwrap(),
            None => loss.clone(),
        }
    };

    let (l_ref, a_ref) = vla
        .loss_copy(
            &seqs,
            &targets,
            &weights,
            Some(&ft),
            special.pad,
            Some(&frame_actions),
            Some(&spans),
        )
        .unwrap();
    let g_ref = total(&l_ref, &a_ref).backward().unwrap();

    let host = HostDecoder::from_decoder(vla.decoder()).unwrap();
    let pass = vla
        .loss_copy_host(
            &host,
            &seqs,
            &targets,
            &weights,
            Some(&ft),
            special.pad,
            Some(&frame_actions),
            Some(&spans),
        )
        .unwrap();
    let (l_h, a_h) = (pass.loss.clone(), pass.aux.clone());
    let mut g_h = total(&l_h, &a_h).backward().unwrap();
    vla.host_backward(&host, vec![pass], &mut g_h).unwrap();

    let lv = |t: &Tensor| t.to_scalar::<f32>().unwrap();
    assert!((lv(&l_ref) - lv(&l_h)).abs() < 1e-5, "target loss");
    assert!(
        (lv(a_ref.as_ref().unwrap()) - lv(a_h.as_ref().unwrap())).abs() < 1e-5,
        "aux loss"
    );

    let data = net.varmap.data().lock().unwrap();
    let mut names: Vec<_> = data.keys().cloned().collect();
    names.sort();
    let mut decoder_params = 0;
    for name in names {
        let var = &data[&name];
        let r = g_ref.get(var.as_tensor());
        let h = g_h.get(var.as_tensor());
        let (r, h) = match (r, h) {
            (None, None) => continue,
            (Some(r), Some(h)) => (r, h),
            _ => panic!("{name}: a gradient on one path only"),
        };
        let rv = r.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let hv = h.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let scale = rv.iter().fold(0f32, |m, v| m.max(v.abs()));
        let diff = rv
            .iter()
            .zip(&hv)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            diff <= 2e-5 * scale.max(1.0),
            "{name}: max |diff| {diff} at scale {scale}"
        );
        if name.starts_with("decoder.") {
            decoder_params += 1;
            assert!(scale > 0.0, "{name}: the decoder gradient is zero");
        }
    }
    assert_eq!(decoder_params, vla.decoder().params().len());
}
