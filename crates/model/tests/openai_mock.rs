//! The OpenAI-compatible backend against an in-process server replaying vLLM, llama.cpp and
//! Ollama reply shapes: parsing, token bytes, entropy brackets, retries, errors, fallbacks,
//! request shape and concurrency.

mod common;

use std::time::Duration;

use adanav::entropy::entropy_from_probs;
use adanav::{action_entropy, ActRequest, EntropyBound, EpisodeStart, NavModel, ReasonRequest};
use adanav_eval::ReasoningMode;
use adanav_model::parse::Fallback;
use adanav_model::{OpenAiConfig, OpenAiModel, RgbFrame};
use adanav_sim::Action;
use common::*;
use serde_json::json;

fn cfg(urls: Vec<String>) -> OpenAiConfig {
    OpenAiConfig {
        base_urls: urls,
        model_name: "navila".into(),
        retries: 3,
        backoff_initial_ms: 10,
        backoff_max_ms: 40,
        timeout_s: 5.0,
        connect_timeout_s: 1.0,
        ..OpenAiConfig::default()
    }
}

fn start(model: &mut OpenAiModel, n: usize) {
    let eps: Vec<EpisodeStart> = (0..n)
        .map(|i| EpisodeStart {
            episode_id: format!("ep{i}"),
            instruction: format!("Walk to the red sofa number {i}."),
            seed: i as u64,
        })
        .collect();
    model.begin_all(&eps).unwrap();
}

fn frame(v: u8) -> RgbFrame {
    RgbFrame {
        width: 8,
        height: 8,
        rgb: vec![v; 8 * 8 * 3],
    }
}

fn act1(model: &mut OpenAiModel, f: &RgbFrame) -> adanav::Result<adanav::ActOutput> {
    model
        .act(&[ActRequest { slot: 0, obs: f }])
        .map(|mut v| v.remove(0))
}

/// A full distribution over V tokens: `head` listed probabilities, the rest spread with a
/// decreasing tail; returns (probs sorted desc).
fn full_dist(head: &[f64], v: usize) -> Vec<f64> {
    let rest = 1.0 - head.iter().sum::<f64>();
    let m = v - head.len();
    // Tail weights m, m-1, ..., 1 (decreasing, all below the last head entry here).
    let z = (m * (m + 1) / 2) as f64;
    let mut p = head.to_vec();
    p.extend((0..m).map(|j| rest * (m - j) as f64 / z));
    p
}

fn topk_tok(text: &str, dist: &[f64], k: usize) -> Tok {
    let mut top = vec![(text.as_bytes().to_vec(), dist[0].ln())];
    for (j, p) in dist.iter().enumerate().take(k).skip(1) {
        top.push((format!("<alt{j}>").into_bytes(), p.ln()));
    }
    Tok {
        bytes: text.as_bytes().to_vec(),
        logprob: dist[0].ln(),
        top,
    }
}

#[test]
fn vllm_entropy_over_the_action_span_brackets_the_exact_value() {
    let v = 50;
    // Prefix tokens are near-uniform (would inflate the mean if counted); span tokens peaked.
    let flat = full_dist(&[0.05, 0.04, 0.04, 0.04, 0.04], v);
    let heads: [&[f64]; 4] = [
        &[0.6, 0.2, 0.05, 0.03, 0.02],
        &[0.9, 0.05, 0.01, 0.01, 0.005],
        &[0.4, 0.3, 0.1, 0.05, 0.05],
        &[0.97, 0.01, 0.005, 0.003, 0.002],
    ];
    let span_d: Vec<Vec<f64>> = heads.iter().map(|h| full_dist(h, v)).collect();
    let words_ = ["The", " next", " action", " is"];
    let span_words = [" move", " forward", " 75", " cm"];
    let content = "The next action is move forward 75 cm";
    for k in [5usize, 50] {
        let mut toks: Vec<Tok> = words_.iter().map(|w| topk_tok(w, &flat, k)).collect();
        toks.extend(
            span_words
                .iter()
                .zip(&span_d)
                .map(|(w, d)| topk_tok(w, d, k)),
        );
        toks.push(topk_tok(".", &flat, k)); // trailing token outside the span
        let body = vllm(&format!("{content}."), &toks);
        let server = MockServer::start(move |_, _| Reply::ok(body.clone()));
        let mut c = cfg(vec![server.url()]);
        c.vocab_size = v;
        c.top_logprobs = k as i32;
        let mut m = OpenAiModel::new(c).unwrap();
        start(&mut m, 1);
        let out = act1(&mut m, &frame(10)).unwrap();
        assert_eq!(out.actions, vec![Action::MoveForward; 3]);
        assert_eq!(out.distributions.num_tokens(), 4, "only the span's tokens");
        let exact: f64 = span_d.iter().map(|d| entropy_from_probs(d)).sum::<f64>() / 4.0;
        let h = action_entropy(&out.distributions, EntropyBound::Lower);
        assert!(
            h.lower <= exact + 1e-5 && exact <= h.upper + 1e-5,
            "k={k}: {} <= {exact} <= {}",
            h.lower,
            h.upper
        );
        if k == v {
            assert!((h.lower - exact).abs() < 1e-4 && (h.upper - exact).abs() < 1e-4);
            assert!(h.max_missing_mass < 1e-5);
        } else {
            assert!(h.lower < h.upper && h.max_missing_mass > 0.0);
        }
        // Counting every token would give a visibly higher mean (the flat prefix).
        let all_exact = (5.0 * entropy_from_probs(&flat)
            + span_d.iter().map(|d| entropy_from_probs(d)).sum::<f64>())
            / 9.0;
        assert!(all_exact > h.upper + 0.3);
        let d = m.last_act(0).unwrap();
        assert!(d.span_found && !d.parse.failed);
        let reqs = server.requests();
        assert_eq!(reqs[0]["logprobs"], true);
        assert_eq!(reqs[0]["top_logprobs"], k);
    }
}

#[test]
fn llamacpp_partial_utf8_tokens_are_rebuilt_from_bytes() {
    // "→" = E2 86 92, split over two tokens whose `token` text is empty.
    let mut toks = vec![
        Tok {
            bytes: vec![0xE2, 0x86],
            logprob: -0.1,
            top: vec![(vec![0xE2, 0x86], -0.1), (b"x".to_vec(), -2.5)],
        },
        Tok {
            bytes: vec![0x92],
            logprob: -0.05,
            top: vec![(vec![0x92], -0.05), (b"y".to_vec(), -3.2)],
        },
    ];
    toks.extend(words(" The next action is turn left 30 degrees"));
    let content = "→ The next action is turn left 30 degrees";
    let body = llamacpp(content, &toks);
    assert_eq!(body["choices"][0]["logprobs"]["content"][0]["token"], "");
    let server = MockServer::start(move |_, _| Reply::ok(body.clone()));
    let mut m = OpenAiModel::new(cfg(vec![server.url()])).unwrap();
    start(&mut m, 1);
    let out = act1(&mut m, &frame(3)).unwrap();
    assert_eq!(out.actions, vec![Action::TurnLeft, Action::TurnLeft]);
    let d = m.last_act(0).unwrap();
    assert_eq!(d.token_text, content);
    assert!(d.span_found);
    assert_eq!(d.span_tokens, 4); // " turn" " left" " 30" " degrees"
    assert_eq!(out.tokens as usize, toks.len());
}

#[test]
fn ollama_shape_and_its_top_logprobs_limit() {
    let toks = words("The next action is stop");
    let ok = ollama("The next action is stop", &toks);
    let server = MockServer::start(move |_, body| {
        if body["top_logprobs"].as_i64().unwrap_or(0) > 20 {
            Reply::status(
                400,
                json!({"error": {"message": "top_logprobs must be between 0 and 20", "type": "invalid_request_error", "param": null, "code": null}}),
            )
        } else {
            Reply::ok(ok.clone())
        }
    });
    let mut m = OpenAiModel::new(cfg(vec![server.url()])).unwrap();
    start(&mut m, 1);
    assert_eq!(act1(&mut m, &frame(1)).unwrap().actions, vec![Action::Stop]);
    let mut c = cfg(vec![server.url()]);
    c.top_logprobs = 50;
    let mut m = OpenAiModel::new(c).unwrap();
    start(&mut m, 1);
    let err = act1(&mut m, &frame(1)).unwrap_err().to_string();
    assert!(
        err.contains("HTTP 400") && err.contains("between 0 and 20"),
        "{err}"
    );
    assert!(err.contains("--top-logprobs"), "{err}");
    assert_eq!(m.stats().attempts, 1, "4xx is not retried");
}

#[test]
fn vllm_max_logprobs_rejection_names_the_server_flag() {
    let server = MockServer::start(|_, _| {
        Reply::status(
            400,
            json!({"object": "error", "message": "Requested sample logprobs of -1, which is greater than max allowed: 20", "type": "BadRequestError", "param": null, "code": 400}),
        )
    });
    let mut c = cfg(vec![server.url()]);
    c.top_logprobs = -1;
    let mut m = OpenAiModel::new(c).unwrap();
    start(&mut m, 1);
    let err = act1(&mut m, &frame(1)).unwrap_err().to_string();
    assert!(
        err.contains("--max-logprobs") && err.contains("max allowed: 20"),
        "{err}"
    );
}

#[test]
fn server_errors_are_retried_with_backoff() {
    let body = vllm(
        "The next action is move forward 25 cm",
        &words("The next action is move forward 25 cm"),
    );
    let server = MockServer::start(move |n, _| match n {
        0 => Reply::status(
            500,
            json!({"object": "error", "message": "CUDA out of memory", "code": 500}),
        ),
        1 => Reply::status(503, json!({"error": {"message": "loading model"}})),
        _ => Reply::ok(body.clone()),
    });
    let mut m = OpenAiModel::new(cfg(vec![server.url()])).unwrap();
    start(&mut m, 1);
    let out = act1(&mut m, &frame(1)).unwrap();
    assert_eq!(out.actions, vec![Action::MoveForward]);
    let s = m.stats();
    assert_eq!(
        (s.requests, s.attempts, s.retries, s.failures),
        (1, 3, 2, 0)
    );
    // A server that never recovers: a clear error after retries + 1 attempts.
    let down = MockServer::start(|_, _| Reply::status(502, json!({"error": "bad gateway"})));
    let mut m = OpenAiModel::new(cfg(vec![down.url()])).unwrap();
    start(&mut m, 1);
    let err = act1(&mut m, &frame(1)).unwrap_err().to_string();
    assert!(
        err.contains("gave up after 4 attempts") && err.contains("502"),
        "{err}"
    );
    assert!(err.contains("--resume"), "{err}");
}

#[test]
fn a_reply_slower_than_the_timeout_is_retried() {
    let body = vllm("The next action is stop", &words("The next action is stop"));
    let server = MockServer::start(move |n, _| {
        let r = Reply::ok(body.clone());
        if n == 0 {
            r.delayed(Duration::from_millis(1500))
        } else {
            r
        }
    });
    let mut c = cfg(vec![server.url()]);
    c.timeout_s = 0.4;
    let mut m = OpenAiModel::new(c).unwrap();
    start(&mut m, 1);
    assert_eq!(act1(&mut m, &frame(1)).unwrap().actions, vec![Action::Stop]);
    assert_eq!(m.stats().retries, 1);
}

#[test]
fn a_dead_server_is_skipped_and_urls_rotate() {
    // Bind then drop a listener: connecting to that port is refused.
    let dead = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        format!("http://127.0.0.1:{}/v1", l.local_addr().unwrap().port())
    };
    let body = vllm("The next action is stop", &words("The next action is stop"));
    let (b1, b2) = (body.clone(), body);
    let a = MockServer::start(move |_, _| Reply::ok(b1.clone()));
    let b = MockServer::start(move |_, _| Reply::ok(b2.clone()));
    let mut m = OpenAiModel::new(cfg(vec![dead, a.url(), b.url()])).unwrap();
    start(&mut m, 4);
    let frames: Vec<RgbFrame> = (0..4).map(|i| frame(i as u8)).collect();
    let reqs: Vec<ActRequest<'_, RgbFrame>> = (0..4)
        .map(|i| ActRequest {
            slot: i,
            obs: &frames[i],
        })
        .collect();
    let outs = m.act(&reqs).unwrap();
    assert!(outs.iter().all(|o| o.actions == vec![Action::Stop]));
    assert!(!a.requests().is_empty() && !b.requests().is_empty());
    assert!(m.stats().retries >= 1);
}

#[test]
fn parse_failures_are_counted_and_return_no_actions() {
    let body = vllm("I cannot decide.", &words("I cannot decide."));
    let server = MockServer::start(move |_, _| Reply::ok(body.clone()));
    let mut c = cfg(vec![server.url()]);
    c.parser.fallback = Fallback::TurnRight;
    let mut m = OpenAiModel::new(c).unwrap();
    start(&mut m, 1);
    let out = act1(&mut m, &frame(1)).unwrap();
    assert!(
        out.actions.is_empty(),
        "the agent loop counts it and takes its fallback"
    );
    let d = m.last_act(0).unwrap();
    assert!(d.parse.failed);
    assert_eq!(d.parse.actions_or_fallback(), vec![Action::TurnRight]);
    assert_eq!(m.stats().parse_failures, 1);
    // Entropy then covers every generated token (there is no span).
    assert_eq!(out.distributions.num_tokens(), 3);
}

#[test]
fn prompts_carry_frames_instruction_and_reasoning() {
    let act = vllm(
        "The next action is turn right 15 degrees",
        &words("The next action is turn right 15 degrees"),
    );
    let reason = vllm("I am in the hallway; the sofa is ahead.", &[]);
    let server = MockServer::start(move |_, body| {
        if body.get("logprobs").is_some() {
            Reply::ok(act.clone())
        } else {
            Reply::ok(reason.clone())
        }
    });
    let mut m = OpenAiModel::new(cfg(vec![server.url()])).unwrap();
    start(&mut m, 1);
    for v in 1..=3u8 {
        act1(&mut m, &frame(v * 40)).unwrap();
    }
    let r = m
        .reason(&[ReasonRequest {
            slot: 0,
            mode: ReasoningMode::Description,
        }])
        .unwrap();
    assert_eq!(r[0].text, "I am in the hallway; the sofa is ahead.");
    act1(&mut m, &frame(120)).unwrap(); // the re-act at the same step
    act1(&mut m, &frame(200)).unwrap();
    let reqs = server.requests();
    assert_eq!(reqs.len(), 6);
    for q in &reqs {
        let imgs = image_urls(q);
        assert_eq!(imgs.len(), 8, "7 history frames + the current one");
        assert!(imgs
            .iter()
            .all(|u| u.starts_with("data:image/jpeg;base64,")));
        assert!(prompt_text(q).contains("Walk to the red sofa number 0."));
        assert_eq!(q["model"], "navila");
    }
    // First call: 7 black padding frames, all the same.
    let first = image_urls(&reqs[0]);
    assert!(first[..7].iter().all(|u| u == &first[0]) && first[7] != first[0]);
    // Third call: history = frames 1, 2 at the end of the padding.
    let third = image_urls(&reqs[2]);
    assert_eq!(third[5], first[7]);
    assert_eq!(third[6], image_urls(&reqs[1])[7]);
    // The reasoning call uses its mode prompt and no logprobs.
    assert!(prompt_text(&reqs[3]).contains("Describe where you are now"));
    assert!(reqs[3].get("top_logprobs").is_none());
    // The re-act reuses the current frame (history unchanged) and shows the reasoning.
    assert_eq!(image_urls(&reqs[4]), image_urls(&reqs[2]));
    assert!(
        prompt_text(&reqs[4]).contains("Your earlier description reasoning: I am in the hallway")
    );
    // The next step's frame pushes frame 3 into history; the reasoning stays in context.
    let sixth = image_urls(&reqs[5]);
    assert_eq!(sixth[6], image_urls(&reqs[2])[7]);
    assert!(prompt_text(&reqs[5]).contains("I am in the hallway"));
}

#[test]
fn observed_frames_of_queued_steps_enter_the_history() {
    let act = vllm(
        "The next action is move forward 75 cm",
        &words("The next action is move forward 75 cm"),
    );
    let server = MockServer::start(move |_, _| Reply::ok(act.clone()));
    let mut m = OpenAiModel::new(cfg(vec![server.url()])).unwrap();
    start(&mut m, 1);
    act1(&mut m, &frame(10)).unwrap();
    // Two steps drain the queued "forward x3" without a model call; their frames are seen.
    m.observe(0, &frame(20)).unwrap();
    m.observe(0, &frame(30)).unwrap();
    assert_eq!(server.requests().len(), 1, "observe sends nothing");
    act1(&mut m, &frame(40)).unwrap();
    let reqs = server.requests();
    let (first, second) = (image_urls(&reqs[0]), image_urls(&reqs[1]));
    // History now ends with the act frame and both observed frames, then the current one.
    assert_eq!(second[4], first[7]);
    assert!(second[5] != second[4] && second[6] != second[5] && second[7] != second[6]);
    assert!(
        second[..4].iter().all(|u| u == &first[0]),
        "black padding before them"
    );
}

#[test]
fn a_batch_runs_concurrently_within_the_limit() {
    let body = vllm("The next action is stop", &words("The next action is stop"));
    let server =
        MockServer::start(move |_, _| Reply::ok(body.clone()).delayed(Duration::from_millis(150)));
    let mut c = cfg(vec![server.url()]);
    c.concurrency = 3;
    let mut m = OpenAiModel::new(c).unwrap();
    start(&mut m, 8);
    let frames: Vec<RgbFrame> = (0..8).map(|i| frame(i as u8)).collect();
    let reqs: Vec<ActRequest<'_, RgbFrame>> = (0..8)
        .map(|i| ActRequest {
            slot: i,
            obs: &frames[i],
        })
        .collect();
    let outs = m.act(&reqs).unwrap();
    assert_eq!(outs.len(), 8);
    let peak = server
        .max_in_flight
        .load(std::sync::atomic::Ordering::SeqCst);
    assert!((2..=3).contains(&peak), "peak in flight {peak}");
    let s = m.stats();
    assert_eq!((s.requests, s.action_calls), (8, 8));
    assert!(s.completion_tokens == 8 * 5 && s.prompt_tokens == 8 * 2100);
}
