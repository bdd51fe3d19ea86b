//! The separate reasoner: a grown network starts as the trained one, its cached generation
//! equals full recomputation, reasoning calls go to it while action calls stay on the
//! action model, and its text reaches the action model's context.

use adanav::{ActRequest, EpisodeStart, NavModel, ReasonRequest, TokenDistributions};
use adanav_eval::ReasoningMode;
use adanav_model::ParserConfig;
use adanav_vla::checkpoint::{init_random, load_checkpoint_as, save_checkpoint};
use adanav_vla::prompt::{build_prompt, FrameRef, Memory, Task};
use adanav_vla::vision::{test_frame, FrameTokens};
use adanav_vla::vla::{Piece, Sequence};
use adanav_vla::{EmbeddedModel, GenerationConfig, LoadedVla, VlaConfig, VlaTokenizer};
use candle_core::{IndexOp, Tensor};

const CORPUS: &[&str] = &[
    "walk past the red sofa and stop near the blue table .",
    "move forward 25 cm",
    "move forward 75 cm",
    "turn left 15 degrees",
    "turn right 45 degrees",
    "stop",
    "i am in the kitchen . i see the red sofa on my left .",
    "done 1 of 2 . now : stop near the blue table .",
    "i am off track . the path is behind me . i should turn around .",
];

fn tiny(seed: u64) -> LoadedVla {
    let tok = VlaTokenizer::build(CORPUS.iter().copied()).unwrap();
    init_random(&VlaConfig::tiny(), tok, seed, serde_json::Value::Null).unwrap()
}

/// The tiny architecture grown as the reasoner grows the action model.
fn grown_config(base: &VlaConfig) -> VlaConfig {
    VlaConfig {
        n_layers: base.n_layers + 3,
        reason_history: base.reason_history + 4,
        max_seq: base.max_seq + 64,
        reason_actions: 4,
        ..base.clone()
    }
}

/// `net` saved and loaded back as the grown architecture.
fn grow(net: &LoadedVla) -> (tempfile::TempDir, LoadedVla) {
    let dir = tempfile::tempdir().unwrap();
    save_checkpoint(dir.path(), net).unwrap();
    let grown = load_checkpoint_as(dir.path(), Some(&grown_config(&net.config.model))).unwrap();
    (dir, grown)
}

/// A reasoning prompt over `n_hist` history frames and the tokens of those frames.
fn reasoning_input(net: &LoadedVla, n_hist: usize) -> (Sequence, FrameTokens) {
    let special = *net.tokenizer.special();
    let vla = &net.vla;
    let frames: Vec<_> = (0..=n_hist as u8).map(|s| test_frame(32, 32, s)).collect();
    let refs: Vec<_> = frames.iter().collect();
    let px = vla.vision().pixels(&refs, vla.device()).unwrap();
    let tok = vla.vision().forward(&px).unwrap();
    let instr = net.tokenizer.encode("walk past the red sofa").unwrap();
    let hist: Vec<FrameRef> = (0..n_hist)
        .map(|k| FrameRef {
            frame: k,
            step: 3 * k,
        })
        .collect();
    let prompt = build_prompt(
        &special,
        &instr,
        &Memory::default(),
        &[],
        &hist,
        FrameRef {
            frame: 0,
            step: 3 * n_hist,
        },
        Task::Reason(ReasoningMode::Summary),
    );
    let frames = FrameTokens {
        current: tok.current.narrow(0, n_hist, 1).unwrap(),
        history: tok.history.narrow(0, 0, n_hist).unwrap(),
    };
    (prompt, frames)
}

/// The next-token logits after `seq`, recomputed from scratch (no cache).
fn full_logits(net: &LoadedVla, seq: &Sequence, frames: &FrameTokens) -> Vec<f32> {
    let vla = &net.vla;
    let x = vla
        .embed(
            std::slice::from_ref(seq),
            Some(frames),
            net.tokenizer.special().pad,
            0,
        )
        .unwrap();
    let h = vla.hidden(&x, None, false).unwrap();
    let t = h.dim(1).unwrap();
    vla.logits(&h.i((0, t - 1)).unwrap().unsqueeze(0).unwrap())
        .unwrap()
        .squeeze(0)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max)
}

#[test]
fn a_grown_network_starts_as_the_trained_one() {
    let net = tiny(3);
    let (_dir, grown) = grow(&net);
    assert_eq!(grown.config.model.n_layers, net.config.model.n_layers + 3);
    // Every recency slot the small network could read (it clamps at its last row), and the
    // positions it covered, give the same logits in the grown one.
    for n_hist in [0, 2, 4, 7] {
        let (prompt, frames) = reasoning_input(&net, n_hist);
        let a = full_logits(&net, &prompt, &frames);
        let b = full_logits(&grown, &prompt, &frames);
        let d = max_diff(&a, &b);
        assert!(d < 1e-5, "{n_hist} history frames: max logit diff {d}");
    }
    // The new blocks are not dead: their input projections are non-zero and seeded by name,
    // so two loads agree bit for bit.
    let (_dir2, again) = grow(&net);
    let data = grown.varmap.data().lock().unwrap();
    let data2 = again.varmap.data().lock().unwrap();
    let qkv = data
        .get("decoder.block3.attn.qkv.weight")
        .unwrap()
        .as_tensor();
    let norm: f32 = qkv.abs().unwrap().sum_all().unwrap().to_scalar().unwrap();
    assert!(norm > 0.0);
    let same = qkv
        .eq(data2
            .get("decoder.block3.attn.qkv.weight")
            .unwrap()
            .as_tensor())
        .unwrap()
        .to_dtype(candle_core::DType::F32)
        .unwrap()
        .mean_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert_eq!(same, 1.0);
    let out = data
        .get("decoder.block4.mlp.proj.weight")
        .unwrap()
        .as_tensor();
    let z: f32 = out.abs().unwrap().sum_all().unwrap().to_scalar().unwrap();
    assert_eq!(z, 0.0);
}

#[test]
fn shrinking_or_widening_is_refused_by_name() {
    let net = tiny(3);
    let dir = tempfile::tempdir().unwrap();
    save_checkpoint(dir.path(), &net).unwrap();
    for bad in [
        VlaConfig {
            n_layers: 1,
            ..net.config.model.clone()
        },
        VlaConfig {
            d_model: 32,
            n_layers: 4,
            ..net.config.model.clone()
        },
    ] {
        let err = load_checkpoint_as(dir.path(), Some(&bad))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("config.json") && err.contains("architecture"),
            "{err}"
        );
    }
}

#[test]
fn the_grown_reasoner_s_cached_generation_equals_full_recomputation() {
    let net = tiny(5);
    let (_dir, grown) = grow(&net);
    // Make the new blocks do something, so the test covers them.
    {
        let data = grown.varmap.data().lock().unwrap();
        for name in [
            "decoder.block3.attn.out.weight",
            "decoder.block4.mlp.proj.weight",
        ] {
            let v = data.get(name).unwrap();
            let t = Tensor::randn(0f32, 0.2, v.dims(), v.device()).unwrap();
            v.set(&t).unwrap();
        }
    }
    let (prompt, frames) = reasoning_input(&grown, 6);
    let eos = grown.tokenizer.special().eos;
    let mut pick = |l: &[f32]| -> u32 {
        let mut best = 0usize;
        for (i, &x) in l.iter().enumerate() {
            if i as u32 != eos && x > l[best] {
                best = i;
            }
        }
        best as u32
    };
    let (ids, logits) = grown
        .vla
        .generate(&prompt, Some(&frames), eos, 6, &mut pick)
        .unwrap();
    assert_eq!(ids.len(), 6);
    for k in 0..ids.len() {
        let mut seq = prompt.clone();
        seq.push(Piece::Text(ids[..k].to_vec()));
        let d = max_diff(&full_logits(&grown, &seq, &frames), &logits[k]);
        assert!(d < 1e-4, "step {k}: max logit diff {d}");
    }
}

fn start(id: &str) -> EpisodeStart {
    EpisodeStart {
        episode_id: id.to_string(),
        instruction: "Walk past the red sofa and stop near the blue table.".to_string(),
        seed: 7,
    }
}

fn model_of(net: LoadedVla) -> EmbeddedModel {
    EmbeddedModel::new(net, ParserConfig::default(), GenerationConfig::default()).unwrap()
}

fn logits_of(out: &adanav::ActOutput) -> Vec<Vec<f32>> {
    match &out.distributions {
        TokenDistributions::FullLogits(l) => l.clone(),
        other => panic!("expected full logits, got {other:?}"),
    }
}

/// Runs each frame's decision (act; with `reason`, then a summary and act again) and
/// returns the summaries' texts and every executed act's logits.
fn run(
    model: &mut EmbeddedModel,
    frames: &[adanav_model::RgbFrame],
    reason: bool,
) -> (Vec<String>, Vec<Vec<Vec<f32>>>) {
    model.begin_all(&[start("r")]).unwrap();
    let mut texts = Vec::new();
    let mut logits = Vec::new();
    for f in frames {
        let mut a = model.act(&[ActRequest { slot: 0, obs: f }]).unwrap();
        if reason {
            let r = model
                .reason(&[ReasonRequest {
                    slot: 0,
                    mode: ReasoningMode::Summary,
                }])
                .unwrap();
            texts.push(r[0].text.clone());
            a = model.act(&[ActRequest { slot: 0, obs: f }]).unwrap();
        }
        model.set_executed_action(0, &a[0].text).unwrap();
        logits.push(logits_of(&a[0]));
    }
    (texts, logits)
}

fn same_logits(a: &[Vec<Vec<f32>>], b: &[Vec<Vec<f32>>]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| x.len() == y.len() && x.iter().zip(y).all(|(p, q)| max_diff(p, q) < 1e-6))
}

#[test]
fn reasoning_calls_go_to_the_reasoner_and_its_text_reaches_the_action_model() {
    let frames: Vec<_> = (0..5).map(|s| test_frame(32, 32, 20 + s)).collect();
    let (_dir, reasoner) = grow(&tiny(12));
    let (_d2, reasoner_again) = grow(&tiny(12));
    let mut paired = model_of(tiny(11)).with_reasoner(reasoner).unwrap();
    assert!(paired.reasoner().is_some());
    // The reasoner alone writes the same texts: it reads its own frame cache, the shared
    // memory and the executed actions exactly as a model of its own would.
    let mut alone = model_of(reasoner_again);
    let (texts_paired, with_reasoning) = run(&mut paired, &frames, true);
    let (texts_alone, _) = run(&mut alone, &frames, true);
    assert_eq!(texts_paired, texts_alone);
    assert_eq!(texts_paired.len(), frames.len());
    // The action model without a reasoner writes other texts (another network).
    let mut own = model_of(tiny(11));
    let (texts_own, _) = run(&mut own, &frames, true);
    assert_ne!(texts_paired, texts_own);
    // Action calls stay on the action model and its frames: without reasoning, the paired
    // model acts exactly as the action model alone...
    let (_, paired_plain) = run(&mut paired, &frames, false);
    let (_, own_plain) = run(&mut own, &frames, false);
    assert!(same_logits(&paired_plain, &own_plain));
    // ...and the reasoner's texts enter its context.
    assert!(!same_logits(&with_reasoning, &paired_plain));
}

#[test]
fn call_stats_count_what_each_kind_of_call_reads_and_decodes() {
    let frames: Vec<_> = (0..6).map(|s| test_frame(32, 32, 40 + s)).collect();
    let (_dir, reasoner) = grow(&tiny(12));
    let mut paired = model_of(tiny(11)).with_reasoner(reasoner).unwrap();
    let mut own = model_of(tiny(11));
    for m in [&mut paired, &mut own] {
        m.reset_call_stats();
        run(m, &frames, true);
    }
    let (p, o) = (paired.call_stats(), own.call_stats());
    // Two action calls and one reasoning call per decision.
    assert_eq!((p.act.calls, p.reason.calls), (12, 6));
    assert_eq!((o.act.calls, o.reason.calls), (12, 6));
    // The reasoner reads more of the episode (more frames, the executed actions).
    assert!(p.reason.prompt_tokens > o.reason.prompt_tokens);
    assert!(p.reason.prompt_per_call() > p.act.prompt_per_call());
    assert!(p.reason.generated_tokens >= 6 && p.act.generated_tokens >= 12);
    assert!(p.reason.wall_s > 0.0 && p.act.wall_s > 0.0);
    paired.reset_call_stats();
    assert_eq!(paired.call_stats(), Default::default());
}

#[test]
fn a_checkpoint_with_a_reasoner_directory_loads_it_and_names_it_in_its_identity() {
    let dir = tempfile::tempdir().unwrap();
    save_checkpoint(dir.path(), &tiny(1)).unwrap();
    let plain = EmbeddedModel::from_checkpoint(dir.path()).unwrap();
    assert!(plain.reasoner().is_none());
    assert!(plain.identity().unwrap().get("reasoner").is_none());
    let (_g, reasoner) = grow(&tiny(2));
    save_checkpoint(&dir.path().join("reasoner"), &reasoner).unwrap();
    let paired = EmbeddedModel::from_checkpoint(dir.path()).unwrap();
    assert_eq!(
        paired.reasoner().unwrap().config.model.n_layers,
        reasoner.config.model.n_layers
    );
    let id = paired.identity().unwrap();
    assert_eq!(id["weights"], plain.identity().unwrap()["weights"]);
    assert!(id["reasoner"]["weights"].is_string());
}

#[test]
fn a_reasoner_that_cannot_share_the_context_is_refused_by_name() {
    // Another vocabulary: the memory's token ids would mean other words.
    let other_tok = VlaTokenizer::build(["go up the stairs", "turn around"]).unwrap();
    let other = init_random(&VlaConfig::tiny(), other_tok, 1, serde_json::Value::Null).unwrap();
    let err = model_of(tiny(1))
        .with_reasoner(other)
        .unwrap_err()
        .to_string();
    assert!(err.contains("tokenizer"), "{err}");
    // Other frames.
    let tok = VlaTokenizer::build(CORPUS.iter().copied()).unwrap();
    let wide = VlaConfig {
        image_width: 64,
        ..VlaConfig::tiny()
    };
    let other = init_random(&wide, tok, 1, serde_json::Value::Null).unwrap();
    let err = model_of(tiny(1))
        .with_reasoner(other)
        .unwrap_err()
        .to_string();
    assert!(err.contains("image_width"), "{err}");
    // Through a directory, the error names it.
    let dir = tempfile::tempdir().unwrap();
    let other_tok = VlaTokenizer::build(["go up the stairs"]).unwrap();
    save_checkpoint(
        dir.path(),
        &init_random(&VlaConfig::tiny(), other_tok, 1, serde_json::Value::Null).unwrap(),
    )
    .unwrap();
    let err = model_of(tiny(1))
        .with_reasoner_dir(dir.path())
        .unwrap_err()
        .to_string();
    assert!(err.contains(&dir.path().display().to_string()), "{err}");
}

#[test]
fn a_reasoner_phase_learns_reasoning_only() {
    use adanav_sim::dataset::{generate_dataset, DatasetConfig};
    use adanav_vla::pretrain::{pretrain, PretrainConfig, PretrainOptions, LOG_FILE};
    let data = tempfile::tempdir().unwrap();
    let dcfg = DatasetConfig {
        train_episodes: 2,
        val_seen_episodes: 0,
        val_unseen_episodes: 0,
        train_houses: 1,
        val_unseen_houses: 0,
        ..DatasetConfig::default()
    };
    generate_dataset(&dcfg, data.path(), &|_| {}).unwrap();
    // A small action model, then a reasoner grown from it.
    let mut model = VlaConfig::tiny();
    model.copy_head = true;
    let base_cfg = PretrainConfig {
        episodes: data.path().join("r2r/train/train.json.gz"),
        model: model.clone(),
        epochs: 1,
        trajectories_per_batch: 2,
        action_samples: 2,
        reason_samples: 1,
        warmup_batches: 1,
        log_every: 1,
        ..PretrainConfig::default()
    };
    let opts = |out: &std::path::Path| PretrainOptions {
        out: out.to_path_buf(),
        resume: false,
        max_batches_this_call: None,
        progress: &|_| {},
        provenance: serde_json::Value::Null,
    };
    let base = tempfile::tempdir().unwrap();
    pretrain(&base_cfg, &opts(base.path())).unwrap();
    let rcfg = PretrainConfig {
        init_from: Some(base.path().to_path_buf()),
        model: grown_config(&model),
        action_samples: 0,
        reason_samples: 4,
        aux_vision_weight: 0.0,
        aux_action_weight: 0.0,
        ..base_cfg.clone()
    };
    let out = tempfile::tempdir().unwrap();
    let done = pretrain(&rcfg, &opts(out.path())).unwrap();
    assert!(done.finished);
    let log = std::fs::read_to_string(out.path().join(LOG_FILE)).unwrap();
    let line: serde_json::Value = serde_json::from_str(log.lines().last().unwrap()).unwrap();
    assert_eq!(line["action_loss"].as_f64().unwrap(), 0.0);
    let lr = line["reason_loss"].as_f64().unwrap();
    assert!(lr.is_finite() && lr > 0.0, "{line}");
    // It pairs with the action model it grew from.
    let paired = EmbeddedModel::from_checkpoint(base.path())
        .unwrap()
        .with_reasoner_dir(out.path())
        .unwrap();
    assert_eq!(
        paired.reasoner().unwrap().config.model.n_layers,
        model.n_layers + 3
    );
}
