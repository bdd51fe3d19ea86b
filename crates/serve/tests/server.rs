//! The server's HTTP behaviour: bad input is a JSON 4xx and everyone else keeps being
//! served, a bounded fuzz loop gets no 5xx and no crash, a backend failure fails only its
//! session, the bearer token, idle expiry, batching of concurrent sessions, the
//! StreamVLN endpoint, the WebSocket, and graceful shutdown.

mod common;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use adanav::{
    ActOutput, ActRequest, CoreError, EpisodeStart, FeatureDims, NavModel, ReasonOutput,
    ReasonRequest,
};
use adanav_model::RgbFrame;
use adanav_run::Reasoning;
use adanav_serve::frame::{encode_jpeg, encode_png};
use adanav_serve::protocol::{CreateSession, ErrorBody, SessionSettings, StepReply};
use adanav_serve::ServeError;
use rand::{Rng, SeedableRng};

/// Raw requests: any method, path, content type and body; returns (status, body).
fn raw(url: &str, method: &str, path: &str, ctype: Option<&str>, body: &[u8]) -> (u16, String) {
    try_raw(url, method, path, ctype, body).unwrap_or_else(|e| panic!("{method} {path}: {e}"))
}

/// [`raw`], with the transport error instead of a panic.
fn try_raw(
    url: &str,
    method: &str,
    path: &str,
    ctype: Option<&str>,
    body: &[u8],
) -> Result<(u16, String), ureq::Error> {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(60)))
        .build()
        .into();
    let full = format!("{url}{path}");
    let resp = match method {
        "GET" => agent.get(&full).call(),
        "DELETE" => agent.delete(&full).call(),
        _ => {
            let mut r = agent.post(&full);
            if let Some(c) = ctype {
                r = r.header("Content-Type", c);
            }
            r.send(body)
        }
    };
    let mut resp = resp?;
    let status = resp.status().as_u16();
    let text = resp.body_mut().read_to_string().unwrap_or_default();
    Ok((status, text))
}

fn is_json_error(text: &str) -> bool {
    serde_json::from_str::<ErrorBody>(text).is_ok()
}

fn create(url: &str, instruction: &str) -> String {
    let body = serde_json::to_vec(&CreateSession {
        instruction: instruction.into(),
        settings: SessionSettings::default(),
    })
    .unwrap();
    let (s, text) = raw(url, "POST", "/v1/sessions", Some("application/json"), &body);
    assert_eq!(s, 201, "{text}");
    serde_json::from_str::<serde_json::Value>(&text).unwrap()["session_id"]
        .as_str()
        .unwrap()
        .to_string()
}

/// A PNG header claiming `w` x `h` pixels (the IHDR chunk with its CRC, no pixel data).
fn png_header(w: u32, h: u32) -> Vec<u8> {
    fn crc32(data: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for &b in data {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend(w.to_be_bytes());
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    out.extend(13u32.to_be_bytes());
    out.extend(&ihdr);
    out.extend(crc32(&ihdr).to_be_bytes());
    out
}

fn embedded_server(reasoning: Reasoning) -> (common::Running, u32, u32) {
    let m = common::model();
    let sim = m.sim_config();
    let parts = common::parts(&m, sim, reasoning);
    let (w, h) = (sim.camera.width, sim.camera.height);
    (common::Running::start(m, parts, common::config(sim)), w, h)
}

#[test]
fn bad_input_gets_a_json_4xx_and_the_server_keeps_serving() {
    let (server, w, h) = embedded_server(Reasoning::None);
    let url = server.url.clone();
    let good = create(&url, "walk past the sofa and stop at the table");
    let png = encode_png(&common::frame(w, h, 1)).unwrap();
    let jpeg = encode_jpeg(&common::frame(300, 200, 2), 90).unwrap();
    let step = format!("/v1/sessions/{good}/step");
    // (what, path, content type, body, expected status)
    type Case<'a> = (&'a str, String, Option<&'a str>, Vec<u8>, u16);
    let cases: Vec<Case<'_>> = vec![
        (
            "not an image",
            step.clone(),
            Some("image/png"),
            b"hello there".to_vec(),
            415,
        ),
        (
            "truncated JPEG",
            step.clone(),
            Some("image/jpeg"),
            jpeg[..jpeg.len() / 2].to_vec(),
            400,
        ),
        (
            "0x0 image",
            step.clone(),
            Some("image/png"),
            png_header(0, 0),
            400,
        ),
        (
            "20000x20000 image",
            step.clone(),
            Some("image/png"),
            png_header(20000, 20000),
            413,
        ),
        (
            "body over the limit",
            step.clone(),
            Some("image/png"),
            vec![7u8; (1 << 20) + 10],
            413,
        ),
        (
            "empty body",
            step.clone(),
            Some("image/png"),
            Vec::new(),
            400,
        ),
        (
            "malformed JSON",
            "/v1/sessions".into(),
            Some("application/json"),
            b"{\"instruction\": ".to_vec(),
            400,
        ),
        (
            "unknown field",
            "/v1/sessions".into(),
            Some("application/json"),
            br#"{"instruction":"go","x":1}"#.to_vec(),
            400,
        ),
        (
            "empty instruction",
            "/v1/sessions".into(),
            Some("application/json"),
            br#"{"instruction":"  "}"#.to_vec(),
            400,
        ),
        (
            "unknown session",
            "/v1/sessions/0123abc/step".into(),
            Some("image/png"),
            png.clone(),
            404,
        ),
        (
            "path traversal",
            "/v1/sessions/..%2F..%2Fetc%2Fpasswd/step".into(),
            Some("image/png"),
            png.clone(),
            404,
        ),
        (
            "multipart without image",
            step.clone(),
            Some("multipart/form-data; boundary=XX"),
            b"--XX\r\nContent-Disposition: form-data; name=\"other\"\r\n\r\nabc\r\n--XX--\r\n"
                .to_vec(),
            400,
        ),
        (
            "broken multipart",
            step.clone(),
            Some("multipart/form-data; boundary=XX"),
            b"--XX\r\ngarbage".to_vec(),
            400,
        ),
        (
            "eval_vln without multipart",
            "/eval_vln".into(),
            Some("application/json"),
            b"{}".to_vec(),
            400,
        ),
    ];
    for (what, path, ctype, body, want) in cases {
        let (s, text) = raw(&url, "POST", &path, ctype, &body);
        assert_eq!(s, want, "{what}: {text}");
        assert!(is_json_error(&text), "{what}: not a JSON error: {text}");
    }
    // The session that got the bad frames still steps, with a resized JPEG and a PNG.
    let (s, text) = raw(&url, "POST", &step, Some("image/jpeg"), &jpeg);
    assert_eq!(s, 200, "{text}");
    let reply: StepReply = serde_json::from_str(&text).unwrap();
    assert!(reply.decision && reply.action_text.is_some() && !reply.primitives.is_empty());
    assert_eq!(reply.primitives[0], reply.action);
    // A finished session refuses steps with 409; GET shows why.
    let c = server.client();
    let short = c
        .create(&CreateSession {
            instruction: "turn around".into(),
            settings: SessionSettings {
                max_steps: Some(1),
                ..SessionSettings::default()
            },
        })
        .unwrap();
    let r = c.step(&short.session_id, &png, "image/png").unwrap();
    assert!(r.done);
    match c.step(&short.session_id, &png, "image/png") {
        Err(ServeError::Api {
            status: 409, code, ..
        }) => assert_eq!(code, "session_finished"),
        other => panic!("expected 409, got {other:?}"),
    }
    let st = c.state(&short.session_id).unwrap();
    assert!(st.finished.is_some() && st.steps == 1 && st.entropies.len() == 1);
    // Deleted sessions are unknown.
    c.delete(&short.session_id).unwrap();
    assert!(matches!(
        c.state(&short.session_id),
        Err(ServeError::Api { status: 404, .. })
    ));
    assert_eq!(server.server.as_ref().unwrap().metrics.server_errors(), 0);
}

#[test]
fn fuzzed_requests_never_crash_the_server_or_get_a_5xx() {
    let (server, w, h) = embedded_server(Reasoning::None);
    let url = server.url.clone();
    let good = create(&url, "go to the kitchen");
    let png = encode_png(&common::frame(w, h, 3)).unwrap();
    let jpeg = encode_jpeg(&common::frame(w, h, 4), 80).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let paths = [
        "/v1/sessions".to_string(),
        format!("/v1/sessions/{good}/step"),
        format!("/v1/sessions/{good}"),
        "/v1/sessions/nope/step".into(),
        "/eval_vln".into(),
        "/v1/ws".into(),
        "/v1/info".into(),
        "/healthz".into(),
        "/metrics".into(),
        "/../../etc/passwd".into(),
        "/v1/sessions/%00/step".into(),
    ];
    let ctypes = [
        None,
        Some("image/png"),
        Some("image/jpeg"),
        Some("application/json"),
        Some("multipart/form-data; boundary=B"),
        Some("multipart/form-data"),
        Some("text/plain"),
    ];
    let t0 = std::time::Instant::now();
    let (mut n, mut broken) = (0, 0);
    while n < 400 && t0.elapsed() < Duration::from_secs(90) {
        n += 1;
        let path = &paths[rng.random_range(0..paths.len())];
        let method = ["POST", "POST", "POST", "GET", "DELETE"][rng.random_range(0..5)];
        let ctype = ctypes[rng.random_range(0..ctypes.len())];
        let len = rng.random_range(0..2000);
        let mut body: Vec<u8> = match rng.random_range(0..5) {
            0 => (0..len).map(|_| rng.random()).collect(),
            1 => png[..rng.random_range(0..png.len())].to_vec(),
            2 => {
                let mut j = jpeg.clone();
                for _ in 0..8 {
                    let i = rng.random_range(0..j.len());
                    j[i] = rng.random();
                }
                j
            }
            3 => {
                let s = r#"{"instruction":"go","settings":{"max_steps":3,"episode_id":"e"},"reset":true}"#;
                s.as_bytes()[..rng.random_range(0..s.len())].to_vec()
            }
            _ => {
                let mut m = b"--B\r\nContent-Disposition: form-data; name=\"image\"; filename=\"f.png\"\r\n\r\n".to_vec();
                m.extend(&png[..rng.random_range(0..png.len())]);
                m.extend(b"\r\n--B\r\nContent-Disposition: form-data; name=\"json\"\r\n\r\n{\"reset\":true,\"instruction\":\"go\"}\r\n--B--\r\n");
                m
            }
        };
        if rng.random_range(0..20) == 0 {
            body = vec![0u8; (1 << 20) + 1];
        }
        let (s, text) = match try_raw(&url, method, path, ctype, &body) {
            Ok(r) => r,
            Err(e) => {
                // A server may answer (404, 413) and close before reading a large body:
                // the client then sees a broken pipe. The server must still be up.
                assert_eq!(raw(&url, "GET", "/healthz", None, b"").0, 200, "after {e}");
                broken += 1;
                continue;
            }
        };
        assert!(
            s < 500,
            "{method} {path} {ctype:?} ({} bytes) -> {s}: {text}",
            body.len()
        );
        if s >= 400 {
            assert!(is_json_error(&text), "{method} {path} -> {s}: {text}");
        }
    }
    assert!(
        broken < n / 10,
        "{broken} of {n} requests lost their connection"
    );
    // Still serving.
    let other = create(&url, "walk to the bed");
    let (s, text) = raw(
        &url,
        "POST",
        &format!("/v1/sessions/{other}/step"),
        Some("image/png"),
        &png,
    );
    assert_eq!(s, 200, "{text}");
    assert_eq!(server.server.as_ref().unwrap().metrics.server_errors(), 0);
}

/// The embedded model, failing every call of the slots whose instruction says "fail" (as a
/// VLM server that is down for one session's requests would), and slowing calls by `delay`.
struct Flaky {
    inner: adanav_vla::EmbeddedModel,
    failing: Vec<Option<String>>,
    delay: Duration,
}

impl Flaky {
    fn check(&self, call: &'static str, slot: usize) -> adanav::Result<()> {
        std::thread::sleep(self.delay);
        match self.failing.get(slot) {
            Some(Some(id)) => Err(CoreError::Model {
                call,
                episode_id: id.clone(),
                problem: "connection refused (after 2 retries)".into(),
                source: None,
            }),
            _ => Ok(()),
        }
    }
}

impl NavModel for Flaky {
    type Obs = RgbFrame;
    fn feature_dims(&self) -> FeatureDims {
        self.inner.feature_dims()
    }
    fn begin(&mut self, slot: usize, e: &EpisodeStart) -> adanav::Result<()> {
        if self.failing.len() <= slot {
            self.failing.resize(slot + 1, None);
        }
        self.failing[slot] = e.instruction.contains("fail").then(|| e.episode_id.clone());
        self.inner.begin(slot, e)
    }
    fn act(&mut self, r: &[ActRequest<'_, RgbFrame>]) -> adanav::Result<Vec<ActOutput>> {
        for q in r {
            self.check("act", q.slot)?;
        }
        self.inner.act(r)
    }
    fn reason(&mut self, r: &[ReasonRequest]) -> adanav::Result<Vec<ReasonOutput>> {
        self.inner.reason(r)
    }
    fn observe_all(&mut self, r: &[ActRequest<'_, RgbFrame>]) -> adanav::Result<()> {
        self.inner.observe_all(r)
    }
    fn end(&mut self, slots: &[usize]) -> adanav::Result<()> {
        self.inner.end(slots)
    }
}

fn flaky_server(delay: Duration, batch_wait: Duration) -> (common::Running, u32, u32) {
    let inner = common::model();
    let sim = inner.sim_config();
    let parts = common::parts(&inner, sim, Reasoning::None);
    let mut cfg = common::config(sim);
    cfg.engine.batch_wait = batch_wait;
    let m = Flaky {
        inner,
        failing: Vec::new(),
        delay,
    };
    let (w, h) = (sim.camera.width, sim.camera.height);
    (common::Running::start(m, parts, cfg), w, h)
}

#[test]
fn a_backend_failure_fails_only_its_session() {
    // A long batch wait puts the failing and the healthy session in the same round.
    let (server, w, h) = flaky_server(Duration::ZERO, Duration::from_millis(300));
    let c = server.client();
    let bad = c
        .create(&CreateSession {
            instruction: "fail now".into(),
            settings: SessionSettings::default(),
        })
        .unwrap();
    let good = c
        .create(&CreateSession {
            instruction: "walk to the sofa".into(),
            settings: SessionSettings::default(),
        })
        .unwrap();
    let png = encode_png(&common::frame(w, h, 5)).unwrap();
    let (c1, c2, p1, p2) = (c.clone(), c.clone(), png.clone(), png.clone());
    let (b, g) = (bad.session_id.clone(), good.session_id.clone());
    let t1 = std::thread::spawn(move || c1.step(&b, &p1, "image/png"));
    let t2 = std::thread::spawn(move || c2.step(&g, &p2, "image/png"));
    match t1.join().unwrap() {
        Err(ServeError::Api {
            status: 502,
            code,
            message,
            ..
        }) => {
            assert_eq!(code, "backend_failed");
            assert!(message.contains("connection refused"), "{message}");
        }
        other => panic!("expected 502, got {other:?}"),
    }
    let r = t2.join().unwrap().expect("the healthy session is served");
    assert!(r.decision);
    for _ in 0..3 {
        c.step(&good.session_id, &png, "image/png").unwrap();
    }
    assert_eq!(
        c.state(&bad.session_id).unwrap().finished.as_deref(),
        Some("failed")
    );
}

#[test]
fn concurrent_sessions_share_batched_rounds() {
    let (server, w, h) = flaky_server(Duration::from_millis(20), Duration::from_millis(20));
    let c = server.client();
    let png = Arc::new(encode_png(&common::frame(w, h, 6)).unwrap());
    let handles: Vec<_> = (0..6)
        .map(|i| {
            let (c, png) = (c.clone(), png.clone());
            std::thread::spawn(move || {
                let s = c
                    .create(&CreateSession {
                        instruction: format!("walk to room {i}"),
                        settings: SessionSettings::default(),
                    })
                    .unwrap();
                for _ in 0..4 {
                    c.step(&s.session_id, &png, "image/png").unwrap();
                }
            })
        })
        .collect();
    for h in handles {
        h.join().unwrap();
    }
    let text = raw(&server.url, "GET", "/metrics", None, b"").1;
    let value = |name: &str| -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{name} ")))
            .unwrap_or_else(|| panic!("{name} missing in {text}"))
            .trim()
            .parse()
            .unwrap()
    };
    let (rounds, decisions) = (
        value("adanav_decision_rounds_total"),
        value("adanav_decisions_total"),
    );
    assert!(
        decisions >= 6.0 && decisions / rounds > 1.5,
        "{decisions} decisions in {rounds} rounds"
    );
    assert!(
        text.contains("adanav_step_latency_seconds_count 24"),
        "{text}"
    );
    assert!(text.contains("adanav_sessions_created_total 6"));
}

#[test]
fn the_bearer_token_guards_every_endpoint_but_healthz() {
    let m = common::model();
    let sim = m.sim_config();
    let parts = common::parts(&m, sim, Reasoning::None);
    let mut cfg = common::config(sim);
    cfg.api_key = Some("s3cret".into());
    let server = common::Running::start(m, parts, cfg);
    assert_eq!(raw(&server.url, "GET", "/healthz", None, b"").0, 200);
    for path in ["/v1/info", "/metrics", "/v1/sessions/x"] {
        let (s, text) = raw(&server.url, "GET", path, None, b"");
        assert_eq!(s, 401, "{path}");
        assert!(is_json_error(&text));
    }
    let (s, _) = raw(
        &server.url,
        "POST",
        "/v1/sessions",
        Some("application/json"),
        br#"{"instruction":"go"}"#,
    );
    assert_eq!(s, 401);
    let wrong = adanav_serve::client::NavClient::new(
        &server.url,
        Some("s3creT".into()),
        Duration::from_secs(5),
    );
    assert!(matches!(
        wrong.info(),
        Err(ServeError::Api { status: 401, .. })
    ));
    let right = adanav_serve::client::NavClient::new(
        &server.url,
        Some("s3cret".into()),
        Duration::from_secs(5),
    );
    assert_eq!(right.info().unwrap().frame_width, sim.camera.width);
}

#[test]
fn idle_sessions_expire() {
    let m = common::model();
    let sim = m.sim_config();
    let parts = common::parts(&m, sim, Reasoning::None);
    let mut cfg = common::config(sim);
    cfg.engine.idle_timeout = Duration::from_millis(200);
    let server = common::Running::start(m, parts, cfg);
    let c = server.client();
    let s = c
        .create(&CreateSession {
            instruction: "go".into(),
            settings: SessionSettings::default(),
        })
        .unwrap();
    assert!(c.state(&s.session_id).is_ok());
    std::thread::sleep(Duration::from_millis(900));
    let png = encode_png(&common::frame(sim.camera.width, sim.camera.height, 1)).unwrap();
    assert!(matches!(
        c.step(&s.session_id, &png, "image/png"),
        Err(ServeError::Api { status: 404, .. })
    ));
}

#[test]
fn eval_vln_speaks_streamvln_and_the_websocket_streams_decisions() {
    let (server, w, h) = embedded_server(Reasoning::Always);
    let url = server.url.clone();
    let png = encode_png(&common::frame(w, h, 8)).unwrap();
    let multipart = |json: &str| {
        let mut m = b"--B\r\nContent-Disposition: form-data; name=\"image\"; filename=\"rgb.png\"\r\nContent-Type: image/png\r\n\r\n".to_vec();
        m.extend(&png);
        m.extend(b"\r\n--B\r\nContent-Disposition: form-data; name=\"depth\"; filename=\"d.png\"\r\n\r\nxx\r\n");
        m.extend(
            format!(
                "--B\r\nContent-Disposition: form-data; name=\"json\"\r\n\r\n{json}\r\n--B--\r\n"
            )
            .as_bytes(),
        );
        m
    };
    let ct = Some("multipart/form-data; boundary=B");
    let (s, text) = raw(
        &url,
        "POST",
        "/eval_vln",
        ct,
        &multipart(r#"{"reset": false}"#),
    );
    assert_eq!(s, 400, "no episode yet and no instruction: {text}");
    let (s, text) = raw(
        &url,
        "POST",
        "/eval_vln",
        ct,
        &multipart(r#"{"reset": true, "instruction": "walk to the door"}"#),
    );
    assert_eq!(s, 200, "{text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let actions = v["action"].as_array().unwrap();
    assert!(
        !actions.is_empty()
            && actions
                .iter()
                .all(|a| (0..=3).contains(&a.as_u64().unwrap())),
        "{text}"
    );
    let (s, _) = raw(
        &url,
        "POST",
        "/eval_vln",
        ct,
        &multipart(r#"{"reset": false}"#),
    );
    assert!(
        s == 200 || s == 409,
        "continues the episode (or it stopped)"
    );

    // The WebSocket: a session per connection, frames in, decisions out, errors in-band.
    let ws_url = format!("{}/v1/ws", url.replace("http://", "ws://"));
    let replies = Arc::new(Mutex::new(Vec::new()));
    let r2 = replies.clone();
    server.rt.block_on(async move {
        use futures_util::{SinkExt, StreamExt};
        use tokio_tungstenite::tungstenite::Message;
        let (mut ws, _) = tokio_tungstenite::connect_async(ws_url).await.unwrap();
        ws.send(Message::binary(png.clone())).await.unwrap();
        ws.send(Message::text(r#"{"instruction": "walk to the door"}"#))
            .await
            .unwrap();
        ws.send(Message::binary(b"not an image".to_vec()))
            .await
            .unwrap();
        for _ in 0..3 {
            ws.send(Message::binary(png.clone())).await.unwrap();
        }
        for _ in 0..6 {
            match ws.next().await.unwrap().unwrap() {
                Message::Text(t) => r2.lock().unwrap().push(t.to_string()),
                other => panic!("unexpected {other:?}"),
            }
        }
        ws.close(None).await.unwrap();
    });
    let replies = replies.lock().unwrap();
    assert!(replies[0].contains("no_session"), "{}", replies[0]);
    assert!(replies[1].contains("session_id"), "{}", replies[1]);
    assert!(replies[2].contains("unsupported_image"), "{}", replies[2]);
    let first: StepReply = serde_json::from_str(&replies[3]).unwrap();
    assert!(
        first.decision && first.reasoning.is_some(),
        "always reasons: {}",
        replies[3]
    );
}

#[test]
fn shutdown_lets_in_flight_steps_finish() {
    let (mut server, w, h) = flaky_server(Duration::from_millis(400), Duration::ZERO);
    let c = server.client();
    let s = c
        .create(&CreateSession {
            instruction: "walk to the sofa".into(),
            settings: SessionSettings::default(),
        })
        .unwrap();
    let png = encode_png(&common::frame(w, h, 9)).unwrap();
    let c2 = c.clone();
    let id = s.session_id.clone();
    let t = std::thread::spawn(move || c2.step(&id, &png, "image/png"));
    std::thread::sleep(Duration::from_millis(150));
    let t0 = std::time::Instant::now();
    server.shutdown();
    let r = t.join().unwrap().expect("the in-flight step is answered");
    assert!(r.decision);
    assert!(t0.elapsed() < Duration::from_secs(10));
    assert!(c.healthz().is_err(), "the server is gone");
}
