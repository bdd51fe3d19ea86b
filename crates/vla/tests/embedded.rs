//! The embedded VLA on a tiny random model: loading, the exactness of its entropy output,
//! cached decoding, reasoning entering the context, and the checkpoint round trip.

use adanav::{
    action_entropy, ActRequest, EntropyBound, EpisodeStart, NavModel, ReasonRequest,
    TokenDistributions,
};
use adanav_eval::ReasoningMode;
use adanav_vla::checkpoint::{init_random, load_checkpoint, save_checkpoint};
use adanav_vla::prompt::{build_prompt, FrameRef, Memory, Task};
use adanav_vla::vision::test_frame;
use adanav_vla::{EmbeddedModel, GenerationConfig, VlaConfig, VlaTokenizer};
use candle_core::IndexOp;

mod common;
use common::*;

#[test]
fn entropy_is_the_exact_softmax_entropy_of_the_generated_tokens() {
    let net = tiny(1);
    // Recompute the first generated token's logits directly from the prompt.
    let tok = net.tokenizer.clone();
    let special = *tok.special();
    let frame = test_frame(32, 32, 3);
    let vla = &net.vla;
    let px = vla.vision().pixels(&[&frame], vla.device()).unwrap();
    let ft = vla.vision().forward(&px).unwrap();
    let instr = tok.encode(&start("e").instruction).unwrap();
    let prompt = build_prompt(
        &special,
        &instr,
        &Memory::default(),
        &[],
        &[],
        FrameRef { frame: 0, step: 0 },
        Task::Act,
    );
    let x = vla
        .embed(std::slice::from_ref(&prompt), Some(&ft), special.pad, 0)
        .unwrap();
    let h = vla.hidden(&x, None, false).unwrap();
    let t = h.dim(1).unwrap();
    let direct = vla
        .logits(&h.i((0, t - 1)).unwrap().unsqueeze(0).unwrap())
        .unwrap()
        .squeeze(0)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let mut model = model_of(net);
    model.begin_all(&[start("e")]).unwrap();
    let out = model
        .act(&[ActRequest {
            slot: 0,
            obs: &frame,
        }])
        .unwrap();
    let TokenDistributions::FullLogits(d) = &out[0].distributions else {
        panic!("the embedded model must return full logits");
    };
    assert_eq!(d[0].len(), model.net().tokenizer.vocab_size());
    for (a, b) in d[0].iter().zip(&direct) {
        assert!((a - b).abs() < 1e-4, "logits differ: {a} vs {b}");
    }
    // Entropy from the model output equals -sum p ln p of a softmax computed here.
    let m = direct.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
    let z: f64 = direct.iter().map(|&l| (l as f64 - m).exp()).sum();
    let h0: f64 = direct
        .iter()
        .map(|&l| {
            let p = (l as f64 - m).exp() / z;
            if p > 0.0 {
                -p * p.ln()
            } else {
                0.0
            }
        })
        .sum();
    let single = TokenDistributions::FullLogits(vec![d[0].clone()]);
    let e = action_entropy(&single, EntropyBound::Lower);
    assert!(e.exact);
    assert!((e.value - h0).abs() < 1e-6, "{} vs {h0}", e.value);
    assert!(h0 > 0.0 && h0 <= (d[0].len() as f64).ln() + 1e-9);
}

#[test]
fn cached_generation_equals_full_recomputation() {
    let net = tiny(2);
    let special = *net.tokenizer.special();
    let vla = &net.vla;
    let frame = test_frame(32, 32, 9);
    let px = vla.vision().pixels(&[&frame], vla.device()).unwrap();
    let ft = vla.vision().forward(&px).unwrap();
    let instr = net.tokenizer.encode("walk past the red sofa").unwrap();
    let prompt = build_prompt(
        &special,
        &instr,
        &Memory::default(),
        &[],
        &[],
        FrameRef { frame: 0, step: 0 },
        Task::Reason(ReasoningMode::Description),
    );
    let eos = special.eos;
    let mut pick = never_eos(eos);
    let (ids, logits) = vla.generate(&prompt, Some(&ft), eos, 6, &mut pick).unwrap();
    assert_eq!(ids.len(), 6);
    // Recompute every step from scratch without a cache.
    for k in 0..ids.len() {
        let mut seq = prompt.clone();
        seq.push(adanav_vla::vla::Piece::Text(ids[..k].to_vec()));
        let x = vla.embed(&[seq], Some(&ft), special.pad, 0).unwrap();
        let h = vla.hidden(&x, None, false).unwrap();
        let t = h.dim(1).unwrap();
        let full = vla
            .logits(&h.i((0, t - 1)).unwrap().unsqueeze(0).unwrap())
            .unwrap()
            .squeeze(0)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let diff = full
            .iter()
            .zip(&logits[k])
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(diff < 1e-4, "step {k}: max logit diff {diff}");
    }
}

#[test]
fn the_copy_head_mixes_in_the_instruction_and_decodes_as_it_trains() {
    use adanav_vla::vla::{CopySpan, Piece};
    let tok = VlaTokenizer::build(CORPUS.iter().copied()).unwrap();
    let cfg = VlaConfig {
        copy_head: true,
        ..VlaConfig::tiny()
    };
    let net = init_random(&cfg, tok, 5, serde_json::Value::Null).unwrap();
    let special = *net.tokenizer.special();
    let vla = &net.vla;
    let frame = test_frame(32, 32, 9);
    let px = vla.vision().pixels(&[&frame], vla.device()).unwrap();
    let ft = vla.vision().forward(&px).unwrap();
    let instr = net.tokenizer.encode("walk past the red sofa").unwrap();
    let prompt = build_prompt(
        &special,
        &instr,
        &Memory::default(),
        &[],
        &[],
        FrameRef { frame: 0, step: 0 },
        Task::Reason(ReasoningMode::Summary),
    );
    let span = CopySpan {
        start: 1,
        ids: &instr,
    };
    let eos = special.eos;
    let mut pick = never_eos(eos);
    let (ids, logp) = vla
        .generate_copy(&prompt, Some(&ft), eos, 6, &mut pick, Some(span))
        .unwrap();
    assert_eq!(ids.len(), 6);
    for l in &logp {
        let total: f32 = l.iter().map(|x| x.exp()).sum();
        assert!((total - 1.0).abs() < 1e-4, "mixture sums to {total}");
    }
    // The copy mixture differs from the vocabulary softmax alone.
    let (_, plain) = vla.generate(&prompt, Some(&ft), eos, 1, &mut pick).unwrap();
    let lse = |l: &[f32]| {
        let m = l.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        m + l.iter().map(|x| (x - m).exp()).sum::<f32>().ln()
    };
    let z = lse(&plain[0]);
    let diff = plain[0]
        .iter()
        .zip(&logp[0])
        .map(|(a, b)| ((a - z) - b).abs())
        .fold(0f32, f32::max);
    assert!(diff > 1e-3, "the copy head changed nothing");
    // Teacher forcing scores the generated tokens exactly as decoding did.
    let start = vla.seq_len(&prompt);
    let mut seq = prompt.clone();
    seq.push(Piece::Text(ids.clone()));
    let targets: Vec<(usize, u32)> = ids
        .iter()
        .enumerate()
        .map(|(k, &id)| (start - 1 + k, id))
        .collect();
    let (loss, _) = vla
        .loss_copy(
            &[seq],
            &[targets],
            &[1.0],
            Some(&ft),
            special.pad,
            None,
            Some(&[span]),
        )
        .unwrap();
    let decoded: f32 = -ids
        .iter()
        .zip(&logp)
        .map(|(&id, l)| l[id as usize])
        .sum::<f32>()
        / ids.len() as f32;
    let trained = loss.to_scalar::<f32>().unwrap();
    assert!(
        (decoded - trained).abs() < 1e-4,
        "decoding {decoded} vs teacher forcing {trained}"
    );
    // With the gate closed, all mass sits on the instruction's words.
    {
        let data = net.varmap.data().lock().unwrap();
        let bias = data.get("copy.gate.bias").unwrap();
        bias.set(&(bias.as_tensor().ones_like().unwrap() * -30.0).unwrap())
            .unwrap();
    }
    let (_, copied) = vla
        .generate_copy(&prompt, Some(&ft), eos, 1, &mut pick, Some(span))
        .unwrap();
    let mut words = instr.clone();
    words.sort_unstable();
    words.dedup();
    let on_instruction: f32 = words.iter().map(|&w| copied[0][w as usize].exp()).sum();
    assert!(on_instruction > 0.999, "{on_instruction}");
}

#[test]
fn a_checkpoint_without_a_copy_head_starts_a_phase_with_one() {
    use adanav_vla::checkpoint::load_checkpoint_as;
    let dir = tempfile::tempdir().unwrap();
    save_checkpoint(dir.path(), &tiny(6)).unwrap();
    let base = load_checkpoint(dir.path()).unwrap();
    let want = VlaConfig {
        copy_head: true,
        reason_actions: 8,
        ..base.config.model.clone()
    };
    let net = load_checkpoint_as(dir.path(), Some(&want)).unwrap();
    assert_eq!(net.config.model, want);
    assert_eq!(net.vla.config(), &want);
    let data = net.varmap.data().lock().unwrap();
    let gate = data
        .get("copy.gate.bias")
        .unwrap()
        .as_tensor()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(gate, vec![2.0]);
    let q = data.get("copy.query.weight").unwrap().as_tensor();
    assert_eq!(
        q.abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
        0.0
    );
    // The other weights are the checkpoint's.
    let old = base.varmap.data().lock().unwrap();
    let same = |name: &str| {
        let a = old
            .get(name)
            .unwrap()
            .as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let b = data
            .get(name)
            .unwrap()
            .as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        a == b
    };
    assert!(same("tok_emb") && same("pos_emb"));
    // Other weight shapes are refused, naming the file.
    let wider = VlaConfig {
        d_model: 32,
        ..want.clone()
    };
    let err = load_checkpoint_as(dir.path(), Some(&wider))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("config.json") && err.contains("architecture"),
        "{err}"
    );
}

#[test]
fn reasoning_text_enters_the_context_and_changes_the_action_distribution() {
    let frame = test_frame(32, 32, 5);
    let mut model = model_of(tiny(3));
    model.begin_all(&[start("a"), start("b")]).unwrap();
    let reqs = [
        ActRequest {
            slot: 0,
            obs: &frame,
        },
        ActRequest {
            slot: 1,
            obs: &frame,
        },
    ];
    let first = model.act(&reqs).unwrap();
    let TokenDistributions::FullLogits(a0) = &first[0].distributions else {
        panic!()
    };
    let TokenDistributions::FullLogits(b0) = &first[1].distributions else {
        panic!()
    };
    assert_eq!(a0[0], b0[0], "identical slots must act identically");
    let r = model
        .reason(&[ReasonRequest {
            slot: 0,
            mode: ReasoningMode::Summary,
        }])
        .unwrap();
    assert!(r[0].tokens >= 1);
    assert!(!model.memory_texts(0).unwrap().is_empty());
    assert!(model.memory_texts(1).unwrap().is_empty());
    // Re-act at the same step (the agent's act -> reason -> act): slot 0 now reads its
    // reasoning, slot 1 reads nothing new.
    let again = model.act(&reqs).unwrap();
    let TokenDistributions::FullLogits(a1) = &again[0].distributions else {
        panic!()
    };
    let diff = a1[0]
        .iter()
        .zip(&a0[0])
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    assert!(
        diff > 1e-4,
        "the reasoning text did not change the action logits"
    );
}

#[test]
fn reasoning_calls_read_the_executed_action_texts() {
    let mut net = tiny(4);
    let cfg = VlaConfig {
        reason_actions: 2,
        ..net.config.model.clone()
    };
    net.set_context(&cfg).unwrap();
    let mut model = model_of(net);
    model.begin_all(&[start("a")]).unwrap();
    let frame = test_frame(32, 32, 5);
    let act = |m: &mut EmbeddedModel| {
        m.act(&[ActRequest {
            slot: 0,
            obs: &frame,
        }])
        .unwrap()
    };
    act(&mut model);
    model.set_executed_action(0, "move forward 75 cm").unwrap();
    // Not executed until the next frame arrives.
    assert!(model.executed_actions(0).unwrap().is_empty());
    model.observe(0, &frame).unwrap();
    assert_eq!(model.executed_actions(0).unwrap(), vec!["forward 75"]);
    // act -> reason -> act: only the last decision at a step is executed.
    act(&mut model);
    model
        .set_executed_action(0, "turn left 15 degrees")
        .unwrap();
    model
        .reason(&[ReasonRequest {
            slot: 0,
            mode: ReasoningMode::Summary,
        }])
        .unwrap();
    act(&mut model);
    model
        .set_executed_action(0, "turn right 45 degrees")
        .unwrap();
    model.observe(0, &frame).unwrap();
    assert_eq!(
        model.executed_actions(0).unwrap(),
        vec!["forward 75", "right 45"]
    );
    // "stop" moves nothing, so it is no history.
    act(&mut model);
    model.set_executed_action(0, "stop").unwrap();
    model.observe(0, &frame).unwrap();
    assert_eq!(model.executed_actions(0).unwrap().len(), 2);
    // The context setting cannot smuggle in other weight shapes.
    let mut other = tiny(4);
    let wider = VlaConfig {
        d_model: 32,
        ..other.config.model.clone()
    };
    assert!(other.set_context(&wider).is_err());
}

#[test]
fn checkpoint_round_trip_and_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let net = tiny(4);
    save_checkpoint(dir.path(), &net).unwrap();
    let back = load_checkpoint(dir.path()).unwrap();
    assert_eq!(back.config, net.config);
    assert_eq!(back.tokenizer.vocab_size(), net.tokenizer.vocab_size());
    let frame = test_frame(32, 32, 1);
    let mut m1 = model_of(net);
    let mut m2 = model_of(back);
    for m in [&mut m1, &mut m2] {
        m.begin_all(&[start("x")]).unwrap();
    }
    let req = [ActRequest {
        slot: 0,
        obs: &frame,
    }];
    let o1 = m1.act(&req).unwrap();
    let o2 = m2.act(&req).unwrap();
    assert_eq!(o1[0].text, o2[0].text);
    assert_eq!(o1[0].distributions, o2[0].distributions);
    // Same seed, same initial weights.
    let a = tiny(4);
    let b = tiny(4);
    let c = tiny(5);
    let probe =
        |n: &adanav_vla::LoadedVla| n.vla.embed_tokens(&[5]).unwrap().to_vec2::<f32>().unwrap();
    assert_eq!(probe(&a), probe(&b));
    assert_ne!(probe(&a), probe(&c));
    // Errors name the file.
    std::fs::remove_file(dir.path().join("model.safetensors")).unwrap();
    let e = load_checkpoint(dir.path()).unwrap_err().to_string();
    assert!(e.contains("model.safetensors"), "{e}");
    let empty = tempfile::tempdir().unwrap();
    let e = load_checkpoint(empty.path()).unwrap_err().to_string();
    assert!(
        e.contains("config.json") && e.contains("adanav pretrain"),
        "{e}"
    );
    // A frame of the wrong size is refused with the sizes named.
    let mut m3 = model_of(tiny(6));
    m3.begin_all(&[start("y")]).unwrap();
    let big = test_frame(64, 64, 0);
    let e = m3
        .act(&[ActRequest { slot: 0, obs: &big }])
        .unwrap_err()
        .to_string();
    assert!(e.contains("64x64") && e.contains("32x32"), "{e}");
}

/// Pretraining on a tiny dataset: losses are finite, the checkpoint loads and acts, and an
/// interrupted + resumed run equals an uninterrupted one bit for bit.
#[test]
fn pretrain_runs_resumes_exactly_and_loads() {
    use adanav_vla::pretrain::{pretrain, PretrainConfig, PretrainOptions, LOG_FILE};
    let data = train_set(3);
    let mut model = VlaConfig::tiny();
    model.image_width = 32;
    // Reasoning examples read the executed actions too, and may copy.
    model.reason_actions = 4;
    model.copy_head = true;
    let cfg = PretrainConfig {
        episodes: data.path().join("r2r/train/train.json.gz"),
        model,
        epochs: 2,
        trajectories_per_batch: 2,
        action_samples: 4,
        reason_samples: 2,
        warmup_batches: 1,
        checkpoint_every: 1,
        log_every: 1,
        ..PretrainConfig::default()
    };
    let run = |out: &std::path::Path, resume: bool, max: Option<usize>| {
        pretrain(
            &cfg,
            &PretrainOptions {
                out: out.to_path_buf(),
                resume,
                max_batches_this_call: max,
                progress: &|_| {},
                provenance: serde_json::json!({"test": true}),
            },
        )
        .unwrap()
    };
    let a = tempfile::tempdir().unwrap();
    let full = run(a.path(), false, None);
    assert!(full.finished);
    assert_eq!(full.total_batches, 4); // 3 trajectories / 2 per batch = 2 batches x 2 epochs
    let b = tempfile::tempdir().unwrap();
    let part = run(b.path(), false, Some(1));
    assert!(!part.finished);
    // Without --resume an existing run is refused.
    let again = pretrain(
        &cfg,
        &PretrainOptions {
            out: b.path().to_path_buf(),
            resume: false,
            max_batches_this_call: None,
            progress: &|_| {},
            provenance: serde_json::Value::Null,
        },
    );
    assert!(again.unwrap_err().to_string().contains("--resume"));
    let rest = run(b.path(), true, None);
    assert!(rest.finished);
    let wa = std::fs::read(a.path().join("model.safetensors")).unwrap();
    let wb = std::fs::read(b.path().join("model.safetensors")).unwrap();
    assert!(
        wa == wb,
        "resumed weights differ from the uninterrupted run"
    );
    let log = std::fs::read_to_string(a.path().join(LOG_FILE)).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4);
    for l in &lines {
        let la = l["action_loss"].as_f64().unwrap();
        assert!(la.is_finite() && la > 0.0);
    }
    let mut m = EmbeddedModel::from_checkpoint(a.path()).unwrap();
    m.begin_all(&[start("z")]).unwrap();
    let f = test_frame(32, 32, 2);
    let out = m.act(&[ActRequest { slot: 0, obs: &f }]).unwrap();
    assert!(out[0].tokens >= 1);
}

/// On-policy memory (`memory_own_prob`): the action examples read texts the weights being
/// trained generate, at most `memory_own_per_batch` per batch, logged; the run stays exact
/// under resume; and the option changes what is learned (other weights than without it).
#[test]
fn pretrain_with_own_memory_texts_generates_them_and_resumes_exactly() {
    use adanav_vla::pretrain::{pretrain, PretrainConfig, PretrainOptions, LOG_FILE};
    let data = train_set(3);
    let mut model = VlaConfig::tiny();
    model.image_width = 32;
    model.copy_head = true;
    model.max_reason_tokens = 6;
    let base = PretrainConfig {
        episodes: data.path().join("r2r/train/train.json.gz"),
        model,
        epochs: 1,
        trajectories_per_batch: 2,
        action_samples: 4,
        reason_samples: 2,
        warmup_batches: 1,
        checkpoint_every: 1,
        log_every: 1,
        // Every action example keeps a text of every mode.
        memory_none_prob: 0.0,
        memory_empty_prob: 0.0,
        ..PretrainConfig::default()
    };
    let own = PretrainConfig {
        memory_own_prob: Some(1.0),
        memory_own_per_batch: 3,
        ..base.clone()
    };
    let run = |cfg: &PretrainConfig, out: &std::path::Path, resume: bool, max: Option<usize>| {
        pretrain(
            cfg,
            &PretrainOptions {
                out: out.to_path_buf(),
                resume,
                max_batches_this_call: max,
                progress: &|_| {},
                provenance: serde_json::Value::Null,
            },
        )
        .unwrap()
    };
    let a = tempfile::tempdir().unwrap();
    assert!(run(&own, a.path(), false, None).finished);
    let log = std::fs::read_to_string(a.path().join(LOG_FILE)).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{log}");
    for l in &lines {
        // The cap binds: 2 trajectories x 4 examples x 4 modes want 32 texts.
        assert_eq!(l["own_texts"], 3, "{log}");
        let differ = l["own_texts_differ"].as_u64().unwrap();
        assert!(differ <= 3, "{log}");
    }
    // Interrupted after one batch and resumed: the same weights.
    let b = tempfile::tempdir().unwrap();
    run(&own, b.path(), false, Some(1));
    assert!(run(&own, b.path(), true, None).finished);
    let weights = |d: &std::path::Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert!(
        weights(a.path()) == weights(b.path()),
        "resumed weights differ"
    );
    // Without the option no text is generated and the log says nothing of it.
    let c = tempfile::tempdir().unwrap();
    run(&base, c.path(), false, None);
    let plain = std::fs::read_to_string(c.path().join(LOG_FILE)).unwrap();
    assert!(!plain.contains("own_texts"), "{plain}");
    // A random tiny network's own texts are not the oracle's: the examples it trains on
    // differ, and so do the weights.
    let differ: u64 = lines
        .iter()
        .map(|l| l["own_texts_differ"].as_u64().unwrap())
        .sum();
    assert!(differ > 0, "{log}");
    assert!(weights(a.path()) != weights(c.path()));
    // A probability outside [0, 1] is refused by name.
    let bad = PretrainConfig {
        memory_own_prob: Some(1.5),
        ..base.clone()
    };
    let d = tempfile::tempdir().unwrap();
    let e = pretrain(
        &bad,
        &PretrainOptions {
            out: d.path().to_path_buf(),
            resume: false,
            max_batches_this_call: None,
            progress: &|_| {},
            provenance: serde_json::Value::Null,
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("memory_own_prob"), "{e}");
}

/// Trains the tiny network with Adam on `n` action examples whose label (one of four
/// action texts) is carried only by the current frame's colour (`by_frame`) or only by one
/// keyword hidden among random instruction words, and returns the first and last loss.
fn fit_labels(by_frame: bool, n: usize, steps: usize) -> (f32, f32) {
    use adanav::adamw::{AdamW, AdamWParams};
    use adanav_model::sim_env::RgbFrame;
    use adanav_vla::vla::Piece;
    use rand::{Rng, SeedableRng};
    let net = tiny(3);
    let tok = &net.tokenizer;
    let sp = *tok.special();
    let cfg = net.vla.config().clone();
    let texts = [
        "move forward 75 cm",
        "turn left 30 degrees",
        "turn right 45 degrees",
        "stop",
    ];
    let keys = ["move", "left", "right", "stop"].map(|w| tok.encode(w).unwrap()[0]);
    let filler = tok.encode(CORPUS[0]).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (mut frames, mut seqs, mut targets) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let label = i % 4;
        let colour = if by_frame {
            [
                [200u8, 30, 30],
                [30, 200, 30],
                [30, 30, 200],
                [200, 200, 30],
            ][label]
        } else {
            [100, 100, 100]
        };
        let pixels = (cfg.image_width * cfg.image_height) as usize;
        let rgb: Vec<u8> = (0..pixels)
            .flat_map(|_| colour.map(|c| c.saturating_add(rng.random_range(0..40))))
            .collect();
        frames.push(RgbFrame {
            width: cfg.image_width,
            height: cfg.image_height,
            rgb,
        });
        let mut instr: Vec<u32> = (0..16)
            .map(|_| filler[rng.random_range(0..filler.len())])
            .filter(|id| !keys.contains(id))
            .collect();
        if !by_frame {
            let at = rng.random_range(0..instr.len());
            instr.insert(at, keys[label]);
        }
        let mut seq = build_prompt(
            &sp,
            &instr,
            &Memory::default(),
            &[],
            &[],
            FrameRef { frame: i, step: 3 },
            Task::Act,
        );
        let start = net.vla.seq_len(&seq);
        let mut ids = tok.encode(texts[label]).unwrap();
        seq.push(Piece::Text(ids.clone()));
        ids.push(sp.eos);
        targets.push(
            ids.iter()
                .enumerate()
                .map(|(k, &id)| (start - 1 + k, id))
                .collect::<Vec<_>>(),
        );
        seqs.push(seq);
    }
    let mut opt = AdamW::new(
        net.varmap.all_vars(),
        AdamWParams {
            lr: 1e-2,
            beta1: 0.9,
            beta2: 0.95,
            eps: 1e-8,
            weight_decay: 0.0,
        },
    )
    .unwrap();
    let refs: Vec<&RgbFrame> = frames.iter().collect();
    let weights = vec![1f32; n];
    let (mut first, mut last) = (f32::NAN, f32::NAN);
    for step in 0..steps {
        let px = net.vla.vision().pixels(&refs, net.vla.device()).unwrap();
        let ft = net.vla.vision().forward(&px).unwrap();
        let loss = net
            .vla
            .loss(&seqs, &targets, &weights, Some(&ft), sp.pad)
            .unwrap();
        let v = loss.to_scalar::<f32>().unwrap();
        if step == 0 {
            first = v;
        }
        last = v;
        opt.step(Some(&loss.backward().unwrap())).unwrap();
    }
    (first, last)
}

/// The learning machinery end to end (encoder, embedding pool, fused ops, decoder, loss,
/// optimizer): labels carried only by the frame, or only by one instruction word, are fit.
/// A broken gradient path into either input would leave the loss at the label marginal
/// (ln 4 / 5 tokens ~ 0.28 per token).
#[test]
fn labels_carried_only_by_the_frame_or_only_by_a_word_are_learned() {
    let (f0, f1) = fit_labels(true, 16, 100);
    assert!(f1 < 0.05, "frame-only labels: loss {f0} -> {f1}");
    let (w0, w1) = fit_labels(false, 16, 200);
    assert!(w1 < 0.1, "word-only labels: loss {w0} -> {w1}");
}

/// A checkpoint without the pretraining-only heads (made before they existed) loads, with
/// those heads at zero and the same actions; any other missing variable is an error that
/// names it.
#[test]
fn checkpoints_without_the_training_heads_load_and_other_gaps_are_named() {
    let net = tiny(5);
    let dir = tempfile::tempdir().unwrap();
    save_checkpoint(dir.path(), &net).unwrap();
    let w = dir.path().join("model.safetensors");
    let all = candle_core::safetensors::load(&w, &candle_core::Device::Cpu).unwrap();
    let keep = |drop: &dyn Fn(&str) -> bool| {
        let kept: std::collections::HashMap<String, candle_core::Tensor> = all
            .iter()
            .filter(|(k, _)| !drop(k))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        candle_core::safetensors::save(&kept, &w).unwrap();
    };
    keep(&|k: &str| k.starts_with("aux_action.") || k.starts_with("vision.aux."));
    let back = load_checkpoint(dir.path()).unwrap();
    let data = back.varmap.data().lock().unwrap();
    let head = data.get("aux_action.weight").unwrap().as_tensor().clone();
    assert_eq!(
        head.abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
        0.0
    );
    drop(data);
    let frame = test_frame(32, 32, 1);
    let act = |n: &adanav_vla::LoadedVla| {
        let px = n.vla.vision().pixels(&[&frame], n.vla.device()).unwrap();
        n.vla
            .vision()
            .forward(&px)
            .unwrap()
            .current
            .to_vec3::<f32>()
            .unwrap()
    };
    assert_eq!(act(&back), act(&net));
    keep(&|k: &str| k == "tok_emb");
    let e = load_checkpoint(dir.path()).unwrap_err().to_string();
    assert!(e.contains("tok_emb") && e.contains("missing"), "{e}");
}

#[test]
fn a_checkpoint_as_dagger_learner_drives_the_rollouts() {
    use adanav_vla::pretrain::{build_trajectories, PretrainConfig};
    use adanav_vla::trajectory::{Executor, TrajectoryConfig};
    let data = train_set(2);
    let ck = tempfile::tempdir().unwrap();
    save_checkpoint(ck.path(), &tiny(3)).unwrap();
    let cfg = PretrainConfig {
        episodes: data.path().join("r2r/train/train.json.gz"),
        policy_from: Some(ck.path().to_path_buf()),
        trajectory: TrajectoryConfig {
            noise_levels: vec![0.0],
            policy_levels: vec![1.0],
            max_decisions: 12,
            ..TrajectoryConfig::default()
        },
        ..PretrainConfig::default()
    };
    let (_, a) = build_trajectories(&cfg, &|_| {}).unwrap();
    let (_, b) = build_trajectories(&cfg, &|_| {}).unwrap();
    assert_eq!(a, b, "a greedy learner gives deterministic rollouts");
    // The untrained learner's texts rarely parse; where they do, its macro is executed.
    for t in &a {
        assert_eq!(t.policy_share, 1.0);
        for d in &t.decisions {
            if d.executor == Executor::Policy {
                assert_ne!(d.executed_text, "stop");
            } else {
                assert_eq!(d.executed_text, d.action_text);
            }
        }
    }
    let missing = PretrainConfig {
        policy_from: Some(data.path().join("no-such-checkpoint")),
        ..cfg
    };
    let e = build_trajectories(&missing, &|_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("no-such-checkpoint"), "{e}");
}

#[test]
fn instruction_spans_make_the_summary_clause_a_piece_of_the_instruction() {
    // A committed checkpoint, so that the summary has its trained "done k of n . now : ..."
    // form; the constraint itself is unit-tested in adanav_vla::span.
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/vla-phase10");
    let instruction = "Walk past the red sofa and turn left into the kitchen. \
                       Go straight and stop near the blue table.";
    let normalized = adanav_vla::oracle::normalize_text(instruction);
    let words: Vec<&str> = normalized.split(' ').collect();
    let summary_clause = |spans: bool| -> (String, Vec<String>) {
        let mut model = EmbeddedModel::from_checkpoint(&dir).unwrap();
        model.set_generation(GenerationConfig {
            instruction_spans: spans,
            ..GenerationConfig::default()
        });
        model
            .begin_all(&[EpisodeStart {
                episode_id: "e".into(),
                instruction: instruction.into(),
                seed: 1,
            }])
            .unwrap();
        for k in 0..3 {
            let frame = test_frame(64, 64, 10 + k);
            model
                .act(&[ActRequest {
                    slot: 0,
                    obs: &frame,
                }])
                .unwrap();
        }
        let r = model
            .reason(&[ReasonRequest {
                slot: 0,
                mode: ReasoningMode::Summary,
            }])
            .unwrap();
        let text = r[0].text.clone();
        let clause = text
            .split(" now : ")
            .nth(1)
            .unwrap_or_else(|| panic!("no 'now :' in {text:?}"))
            .split(" .")
            .next()
            .unwrap()
            .split(' ')
            .map(str::to_string)
            .collect();
        (text, clause)
    };
    let (text, clause) = summary_clause(true);
    assert!(!clause.is_empty() && clause[0] != ".", "{text}");
    let n = clause.len();
    assert!(
        words.windows(n).any(|w| w == clause.as_slice()),
        "{clause:?} is not a span of the instruction ({text})"
    );
    // Without the constraint the same model decodes the text freely (it may or may not
    // happen to be a span); both are well-formed summaries.
    let (free, _) = summary_clause(false);
    assert!(free.starts_with("done "), "{free}");
}

/// Self-taught texts, the pass itself: each example gets one score per sample and one for
/// the oracle's text; a text is kept exactly when the best sample scores at least the
/// oracle's, the kept text is that best sample (its score recomputed), and the same
/// generator seed gives the same outcome.
#[test]
fn self_taught_pass_keeps_the_best_own_text_only_when_it_is_as_useful_as_the_oracles() {
    use adanav_vla::self_taught::{
        self_taught_pass, usefulness, ActionCheck, SelfTaughtConfig, SelfTaughtExample,
    };
    use rand::SeedableRng;
    let net = tiny(5);
    let special = *net.tokenizer.special();
    let frames: Vec<_> = (0..3).map(|s| test_frame(32, 32, s)).collect();
    let refs: Vec<_> = frames.iter().collect();
    let px = net.vla.vision().pixels(&refs, net.vla.device()).unwrap();
    let ft = net.vla.vision().forward(&px).unwrap();
    let instruction = net.tokenizer.encode(CORPUS[0]).unwrap();
    let at = |f: usize| FrameRef { frame: f, step: f };
    let prompt = build_prompt(
        &special,
        &instruction,
        &Memory::default(),
        &[],
        &[at(0)],
        at(1),
        Task::Reason(ReasoningMode::Summary),
    );
    let check = |f: usize, text: &str| ActionCheck {
        history: vec![at(0)],
        current: at(f),
        target: net.tokenizer.encode(text).unwrap(),
    };
    let example = |oracle: Vec<u32>| SelfTaughtExample {
        reason: 0,
        instruction: instruction.clone(),
        mode: ReasoningMode::Summary,
        prompt: prompt.clone(),
        oracle,
        checks: vec![check(1, "move forward 25 cm"), check(2, "stop")],
    };
    let cfg = SelfTaughtConfig {
        samples: 5,
        ..SelfTaughtConfig::default()
    };
    let oracle = net.tokenizer.encode(CORPUS[9]).unwrap();
    // The best of many samples becomes the oracle's text of a second example, so one of the
    // two examples is likely kept and the other likely not; the rule holds either way.
    let wide = SelfTaughtConfig {
        samples: 24,
        ..cfg.clone()
    };
    let first = self_taught_pass(
        &net,
        &wide,
        &[example(oracle.clone())],
        &ft,
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(1),
    )
    .unwrap();
    let strong = first[0].kept.clone().unwrap_or(oracle.clone());
    let examples = [example(oracle), example(strong)];
    let run = |seed: u64| {
        self_taught_pass(
            &net,
            &cfg,
            &examples,
            &ft,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed),
        )
        .unwrap()
    };
    let out = run(9);
    assert_eq!(out.len(), 2);
    for (ex, o) in examples.iter().zip(&out) {
        assert_eq!(o.sample_scores.len(), 5);
        assert!(o.oracle_score.is_finite() && o.oracle_score < 0.0, "{o:?}");
        let oracle_score = usefulness(&net, ex, &ex.oracle, &ft).unwrap();
        assert_eq!(o.oracle_score, oracle_score);
        let best = o
            .sample_scores
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(o.kept.is_some(), best >= o.oracle_score, "{o:?}");
        if let Some(text) = &o.kept {
            assert_eq!(usefulness(&net, ex, text, &ft).unwrap(), best);
        }
    }
    assert_eq!(run(9), out, "the same seed gave another outcome");
    assert_ne!(
        run(10)[0].sample_scores,
        out[0].sample_scores,
        "another seed drew the same texts"
    );
}

/// Self-taught texts in pretraining: at most `per_batch` reasoning examples per batch are
/// scored, the log counts them and the kept ones, a resumed run is bit-identical, the
/// option changes what is learned, a run without it logs nothing of it, and a bad setting
/// is refused by name.
#[test]
fn pretrain_with_self_taught_texts_counts_them_and_resumes_exactly() {
    use adanav_vla::pretrain::{pretrain, PretrainConfig, PretrainOptions, LOG_FILE};
    use adanav_vla::self_taught::SelfTaughtConfig;
    let data = train_set(3);
    let mut model = VlaConfig::tiny();
    model.image_width = 32;
    model.copy_head = true;
    model.max_reason_tokens = 6;
    let base = PretrainConfig {
        episodes: data.path().join("r2r/train/train.json.gz"),
        model,
        epochs: 1,
        trajectories_per_batch: 2,
        action_samples: 3,
        reason_samples: 4,
        warmup_batches: 1,
        checkpoint_every: 1,
        log_every: 1,
        ..PretrainConfig::default()
    };
    let taught = PretrainConfig {
        self_taught: Some(SelfTaughtConfig {
            per_batch: 3,
            samples: 3,
            modes: ReasoningMode::ALL.to_vec(),
            ..SelfTaughtConfig::default()
        }),
        ..base.clone()
    };
    let run = |cfg: &PretrainConfig, out: &std::path::Path, resume: bool, max: Option<usize>| {
        pretrain(
            cfg,
            &PretrainOptions {
                out: out.to_path_buf(),
                resume,
                max_batches_this_call: max,
                progress: &|_| {},
                provenance: serde_json::Value::Null,
            },
        )
    };
    let a = tempfile::tempdir().unwrap();
    assert!(run(&taught, a.path(), false, None).unwrap().finished);
    let log = std::fs::read_to_string(a.path().join(LOG_FILE)).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{log}");
    let mut kept = 0;
    for l in &lines {
        // The cap binds: 2 trajectories x 4 reasoning examples want 8.
        assert_eq!(l["self_taught"], 3, "{log}");
        let k = l["self_taught_kept"].as_u64().unwrap_or(0);
        let d = l["self_taught_differ"].as_u64().unwrap_or(0);
        assert!(d <= k && k <= 3, "{log}");
        kept += k;
    }
    let b = tempfile::tempdir().unwrap();
    run(&taught, b.path(), false, Some(1)).unwrap();
    assert!(run(&taught, b.path(), true, None).unwrap().finished);
    let weights = |d: &std::path::Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert!(
        weights(a.path()) == weights(b.path()),
        "resumed weights differ"
    );
    let c = tempfile::tempdir().unwrap();
    run(&base, c.path(), false, None).unwrap();
    let plain = std::fs::read_to_string(c.path().join(LOG_FILE)).unwrap();
    assert!(!plain.contains("self_taught"), "{plain}");
    // A random tiny network's samples beat the oracle's text somewhere (6 examples, 3
    // samples each), and the examples it then trains on differ.
    assert!(kept > 0, "{log}");
    assert!(weights(a.path()) != weights(c.path()));
    let bad = PretrainConfig {
        self_taught: Some(SelfTaughtConfig {
            samples: 0,
            ..SelfTaughtConfig::default()
        }),
        ..base.clone()
    };
    let d = tempfile::tempdir().unwrap();
    let e = run(&bad, d.path(), false, None).unwrap_err().to_string();
    assert!(e.contains("samples") && e.contains("[self_taught]"), "{e}");
}
