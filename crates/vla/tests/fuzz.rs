//! Fuzzing on stable Rust (proptest): every parser of outside input takes arbitrary and
//! near-valid input without panicking, and gives an error or a well-formed value. Run with
//! more cases: `PROPTEST_CASES=100000 cargo test -p adanav-model --test fuzz --release`.
//!
//! Covered: the NaVILA and NaVid action parsers; the OpenAI-compatible response parser
//! (vLLM, SGLang, llama.cpp and Ollama shapes) through to the action entropy; the episode,
//! gt and trajectory file readers (plain and gzip, truncated and mutated); the TOML configs
//! (dataset, pretraining, training, OpenAI backend).

use std::path::Path;

use adanav::{action_entropy, EntropyBound, TrainConfig};
use adanav_model::openai::response::parse_completion;
use adanav_model::{parse_action, OpenAiConfig, ParserConfig, ParserKind};
use adanav_sim::dataset::DatasetConfig;
use adanav_vla::pretrain::PretrainConfig;
use proptest::prelude::*;
use serde_json::{json, Value};

/// Cases per property (a few thousand in CI; `PROPTEST_CASES` overrides).
fn cases(default: u32) -> ProptestConfig {
    let n = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default);
    ProptestConfig {
        cases: n,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// Action-like texts: the phrases the parsers look for, with odd numbers and units mixed in.
fn action_text() -> impl Strategy<Value = String> {
    let word = prop_oneof![
        Just("move".to_string()),
        Just("forward".to_string()),
        Just("turn".to_string()),
        Just("left".to_string()),
        Just("right".to_string()),
        Just("stop".to_string()),
        Just("cm".to_string()),
        Just("degrees".to_string()),
        Just("The next action is".to_string()),
        Just("meters".to_string()),
        any::<i64>().prop_map(|n| n.to_string()),
        any::<f64>().prop_map(|x| x.to_string()),
        Just("1e309".to_string()),
        Just("-0".to_string()),
        "[ -~]{0,12}",
        "\\PC{0,6}",
    ];
    prop::collection::vec(word, 0..12).prop_map(|w| w.join(" "))
}

fn parser_config() -> impl Strategy<Value = ParserConfig> {
    (
        prop_oneof![Just(ParserKind::Navila), Just(ParserKind::Navid)],
        prop_oneof![Just(15.0), Just(30.0), 0.001f64..400.0],
        prop_oneof![Just(25.0), 0.001f64..500.0],
        0u32..6,
    )
        .prop_map(|(kind, turn, fwd, reps)| ParserConfig {
            kind,
            turn_angle_deg: turn,
            forward_step_cm: fwd,
            navid_max_repeats: reps,
            ..ParserConfig::default()
        })
}

/// A JSON value of bounded depth with the keys the response shapes use.
fn json_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        any::<f64>().prop_map(|x| json!(x)),
        "\\PC{0,8}".prop_map(Value::from),
    ];
    let keys = prop_oneof![
        Just("choices"),
        Just("message"),
        Just("content"),
        Just("logprobs"),
        Just("token"),
        Just("logprob"),
        Just("top_logprobs"),
        Just("bytes"),
        Just("usage"),
        Just("prompt_tokens"),
        Just("completion_tokens"),
        Just("finish_reason"),
        Just("reasoning_content"),
        Just("completion_probabilities"),
        Just("probs"),
        Just("tok_str"),
        Just("prob"),
        Just("error"),
        Just("id"),
    ];
    leaf.prop_recursive(4, 48, 6, move |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..5).prop_map(Value::Array),
            prop::collection::vec((keys.clone(), inner), 0..6).prop_map(|kv| {
                Value::Object(kv.into_iter().map(|(k, v)| (k.to_string(), v)).collect())
            }),
        ]
    })
}

/// A well-formed chat completion in the vLLM / llama.cpp shape, then perturbed.
fn completion_body() -> impl Strategy<Value = String> {
    let token = (
        "[a-z ]{0,6}",
        prop_oneof![any::<f64>(), -30.0f64..0.0, Just(f64::NEG_INFINITY)],
        prop::collection::vec(("[a-z ]{0,4}", -40.0f64..0.0), 0..6),
    );
    (
        prop::collection::vec(token, 0..8),
        "\\PC{0,20}",
        any::<bool>(),
        any::<bool>(),
    )
        .prop_map(|(tokens, content, with_usage, with_bytes)| {
            let content_list: Vec<Value> = tokens
                .iter()
                .map(|(t, lp, top)| {
                    let mut v = json!({
                        "token": t,
                        "logprob": if lp.is_finite() { json!(lp) } else { json!("-inf") },
                        "top_logprobs": top.iter().map(|(t, lp)| json!({"token": t, "logprob": lp})).collect::<Vec<_>>(),
                    });
                    if with_bytes {
                        v["bytes"] = json!(t.as_bytes());
                    }
                    v
                })
                .collect();
            let mut body = json!({
                "choices": [{
                    "message": {"role": "assistant", "content": content},
                    "logprobs": {"content": content_list},
                    "finish_reason": "stop",
                }]
            });
            if with_usage {
                body["usage"] = json!({"prompt_tokens": 12, "completion_tokens": tokens.len()});
            }
            body.to_string()
        })
}

/// Cuts, flips or inserts bytes of `text` at positions drawn from `cuts`.
fn mutate(text: &[u8], ops: &[(u8, usize, u8)]) -> Vec<u8> {
    let mut b = text.to_vec();
    for &(op, at, byte) in ops {
        if b.is_empty() {
            b.push(byte);
            continue;
        }
        let i = at % b.len();
        match op % 4 {
            0 => b.truncate(i),
            1 => b[i] = byte,
            2 => b.insert(i, byte),
            _ => {
                b.remove(i);
            }
        }
    }
    b
}

fn sample_files() -> (tempfile::TempDir, Vec<u8>, Vec<u8>) {
    use adanav_sim::dataset::generate_dataset;
    let dir = tempfile::tempdir().unwrap();
    let cfg = DatasetConfig {
        train_episodes: 0,
        val_seen_episodes: 0,
        val_unseen_episodes: 2,
        train_houses: 0,
        val_unseen_houses: 1,
        ..DatasetConfig::default()
    };
    generate_dataset(&cfg, dir.path(), &|_| {}).unwrap();
    let split = dir.path().join("r2r/val_unseen");
    let read = |name: &str| adanav_sim::episode::read_maybe_gz(&split.join(name)).unwrap();
    let episodes = read("val_unseen.json.gz");
    let gt = read("val_unseen_gt.json.gz");
    (dir, episodes, gt)
}

/// Writes `bytes` to `dir/name` (gzip when `gz`) and returns the path.
fn put(dir: &Path, name: &str, bytes: &[u8], gz: bool) -> std::path::PathBuf {
    let p = dir.join(if gz {
        format!("{name}.json.gz")
    } else {
        format!("{name}.json")
    });
    if gz {
        adanav_sim::write_atomic(&p, bytes).unwrap();
    } else {
        std::fs::write(&p, bytes).unwrap();
    }
    p
}

proptest! {
    #![proptest_config(cases(4000))]

    /// Arbitrary text, and text made of the words the parsers look for: no panic; a parse
    /// that succeeds queues a bounded number of primitives.
    #[test]
    fn action_parsers_never_panic(text in prop_oneof![action_text(), "\\PC{0,80}"], cfg in parser_config()) {
        let out = parse_action(&text, &cfg);
        if out.failed {
            prop_assert!(out.actions.is_empty());
        }
        prop_assert!(out.actions.len() <= 10_000, "{} primitives from {text:?}", out.actions.len());
    }

    /// Arbitrary bodies and near-valid completions: an error string or a completion whose
    /// token distributions give a finite or NaN entropy, never a panic.
    #[test]
    fn response_parser_never_panics(
        body in prop_oneof![
            "\\PC{0,200}",
            json_value().prop_map(|v| v.to_string()),
            completion_body(),
        ],
        ops in prop::collection::vec((any::<u8>(), any::<usize>(), any::<u8>()), 0..3),
        vocab in 1usize..200_000,
    ) {
        let body = String::from_utf8_lossy(&mutate(body.as_bytes(), &ops)).into_owned();
        if let Ok(c) = parse_completion(&body) {
            let _ = c.token_text();
            let _ = c.span_tokens("forward");
            let d = c.distributions(None, vocab);
            for bound in [EntropyBound::Lower, EntropyBound::Upper] {
                let _ = action_entropy(&d, bound);
            }
        }
        let _ = adanav_model::openai::response::error_message(&body);
    }

    /// Arbitrary TOML-ish text for every config: a clean error or a value, never a panic;
    /// a value that parses also validates without panicking.
    #[test]
    fn configs_never_panic(
        text in prop_oneof![
            "\\PC{0,120}",
            prop::collection::vec(
                (
                    prop_oneof![
                        Just("seed"), Just("lr"), Just("iterations"), Just("group_size"),
                        Just("train_episodes"), Just("epochs"), Just("base_url"),
                        Just("[model]"), Just("[prior]"), Just("[reward]"), Just("d_model"),
                        Just("n_layers"), Just("max_seq"), Just("concurrency"), Just("tau0"),
                    ],
                    prop_oneof![
                        any::<i64>().prop_map(|n| n.to_string()),
                        any::<f64>().prop_map(|x| x.to_string()),
                        Just("nan".to_string()), Just("inf".to_string()),
                        Just("\"x\"".to_string()), Just("[1, 2]".to_string()),
                        Just("-1".to_string()), Just("0".to_string()),
                    ],
                ),
                0..8,
            ).prop_map(|kv| kv.into_iter().map(|(k, v)| if k.starts_with('[') { format!("{k}\n") } else { format!("{k} = {v}\n") }).collect::<String>()),
        ]
    ) {
        if let Ok(c) = toml::from_str::<DatasetConfig>(&text) { let _ = c.validate(); }
        if let Ok(c) = toml::from_str::<TrainConfig>(&text) { let _ = c.validate(); }
        if let Ok(c) = toml::from_str::<OpenAiConfig>(&text) { let _ = c.validate(); }
        if let Ok(c) = toml::from_str::<PretrainConfig>(&text) { let _ = c.model.validate(); }
    }
}

proptest! {
    #![proptest_config(cases(1500))]

    /// Episode, gt and trajectory files, arbitrary or cut and mutated from valid ones, plain
    /// and gzip: an error naming the file, or a parsed file, never a panic.
    #[test]
    fn file_readers_never_panic(
        which in 0u8..3,
        arbitrary in any::<bool>(),
        junk in prop::collection::vec(any::<u8>(), 0..200),
        ops in prop::collection::vec((any::<u8>(), any::<usize>(), any::<u8>()), 1..4),
        gz in any::<bool>(),
    ) {
        thread_local! {
            static SAMPLE: (tempfile::TempDir, Vec<u8>, Vec<u8>) = sample_files();
        }
        let dir = tempfile::tempdir().unwrap();
        let trajectories = br#"{"1": [{"position": [0.0, 0.0, 0.0], "heading": 0.0, "stop": false}, {"position": [1.0, 0.0, NaN], "heading": 0.5, "stop": true}]}"#.to_vec();
        let base = SAMPLE.with(|s| match which {
            0 => s.1.clone(),
            1 => s.2.clone(),
            _ => trajectories.clone(),
        });
        let bytes = if arbitrary { junk } else { mutate(&base, &ops) };
        let p = put(dir.path(), "f", &bytes, gz);
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let err = match which {
            0 => adanav_sim::read_episodes(&p).err().map(|e| e.to_string()),
            1 => adanav_sim::read_gt(&p).err().map(|e| e.to_string()),
            _ => adanav_eval::score::read_trajectories(&p).err().map(|e| e.to_string()),
        };
        if let Some(e) = err {
            prop_assert!(e.contains(&name), "the error does not name {name}: {e}");
        }
    }
}
