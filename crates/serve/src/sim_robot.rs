//! `adanav sim-robot`: simulated robots over HTTP. Each robot plays simulator episodes
//! against a server the way a real robot would (a frame per primitive, the primitive of the
//! reply executed), and writes the same [`EpisodeRecord`] as `adanav eval` through
//! [`adanav::push_step`], from the decision the server returned. With the same checkpoint,
//! trigger and seed, and PNG frames (lossless), the records equal in-process `adanav eval`'s
//! except for the timings: the closed-loop test pins that.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use adanav::{EnvSource, NavEnv};
use adanav_eval::EpisodeRecord;
use adanav_model::{SimEnvConfig, SimEnvSource};
use adanav_sim::Episode;

use crate::client::NavClient;
use crate::error::{Result, ServeError};
use crate::frame::{encode_jpeg, encode_png};
use crate::protocol::{CreateSession, ServerInfo, SessionSettings};

/// How the robots encode their frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameCodec {
    /// Lossless: the server sees the rendered frame exactly.
    Png,
    /// Lossy, at this quality (what a camera would send).
    Jpeg(u8),
}

/// What a run of simulated robots produced.
#[derive(Debug, Clone, Default)]
pub struct SimRobotRun {
    /// The records, in the input order of the episodes.
    pub records: Vec<EpisodeRecord>,
    /// Round-trip time of every step request as the robot saw it, milliseconds.
    pub latencies_ms: Vec<f64>,
    /// Wall time of the run, seconds.
    pub wall_s: f64,
    /// Env steps taken (primitives, STOP included).
    pub env_steps: u64,
}

/// The simulator settings of the server's model (camera, step lengths, budget).
pub fn sim_config(info: &ServerInfo) -> SimEnvConfig {
    SimEnvConfig {
        agent: info.sim.agent,
        camera: info.sim.camera,
    }
}

/// Plays `episodes` on `robots` concurrent robots against `client`'s server (rollout index
/// 0, like `adanav eval`); `on_done(i, record)` gets episode `i` when it ends. Stops at
/// the first failed request (the error names the episode).
pub fn run_sim_robots(
    client: &NavClient,
    episodes: Vec<Episode>,
    sim: SimEnvConfig,
    robots: usize,
    codec: FrameCodec,
    on_done: impl FnMut(usize, &EpisodeRecord) -> Result<()> + Send,
) -> Result<SimRobotRun> {
    if robots == 0 {
        return Err(ServeError::Config {
            field: "robots",
            problem: "must be at least 1".into(),
        });
    }
    let source = SimEnvSource::new(episodes, sim)?;
    let n = source.len();
    let next = AtomicUsize::new(0);
    let out: Mutex<(Vec<Option<EpisodeRecord>>, Vec<f64>, u64)> =
        Mutex::new(((0..n).map(|_| None).collect(), Vec::new(), 0));
    let on_done = Mutex::new(on_done);
    let t0 = Instant::now();
    let failed: Mutex<Option<ServeError>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..robots.min(n.max(1)) {
            scope.spawn(|| loop {
                if failed.lock().map(|f| f.is_some()).unwrap_or(true) {
                    return;
                }
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= n {
                    return;
                }
                let run = source
                    .make(i)
                    .map_err(ServeError::from)
                    .and_then(|env| play(client, env, codec));
                match run {
                    Ok((record, lat)) => {
                        let mut g = out.lock().unwrap_or_else(|e| e.into_inner());
                        g.2 += record.steps.len() as u64;
                        g.1.extend(lat);
                        let done = on_done.lock().unwrap_or_else(|e| e.into_inner())(i, &record);
                        g.0[i] = Some(record);
                        if let Err(e) = done {
                            *failed.lock().unwrap_or_else(|e| e.into_inner()) = Some(e);
                        }
                    }
                    Err(e) => {
                        let mut f = failed.lock().unwrap_or_else(|e| e.into_inner());
                        if f.is_none() {
                            *f = Some(e);
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = failed.into_inner().unwrap_or_else(|e| e.into_inner()) {
        return Err(e);
    }
    let (records, latencies_ms, env_steps) = out.into_inner().unwrap_or_else(|e| e.into_inner());
    Ok(SimRobotRun {
        records: records.into_iter().flatten().collect(),
        latencies_ms,
        wall_s: t0.elapsed().as_secs_f64(),
        env_steps,
    })
}

/// One episode over HTTP, recorded as the agent loop records it.
fn play(
    client: &NavClient,
    mut env: adanav_model::SimEnv,
    codec: FrameCodec,
) -> Result<(EpisodeRecord, Vec<f64>)> {
    let id = env.episode_id().to_string();
    let created = client.create(&CreateSession {
        instruction: env.instruction().to_string(),
        settings: SessionSettings {
            episode_id: Some(id.clone()),
            ..SessionSettings::default()
        },
    })?;
    let clock = Instant::now();
    let obs = env.reset()?;
    let pose = env.pose();
    let mut record = EpisodeRecord {
        episode_id: id.clone(),
        scene_id: env.scene_id().to_string(),
        start_position: pose.position,
        start_heading: pose.heading,
        ..EpisodeRecord::default()
    };
    let mut lat = Vec::new();
    let sid = created.session_id;
    let result = drive(client, &sid, &mut env, obs, codec, &mut record, &mut lat);
    // A session that ended by its own rule is kept by the server until it expires; delete
    // it either way so that the server's slots stay free.
    let _ = client.delete(&sid);
    result?;
    record.wall_ms = clock.elapsed().as_secs_f64() * 1e3;
    Ok((record, lat))
}

/// Steps `env` with the server's primitives until the episode ends.
fn drive(
    client: &NavClient,
    sid: &str,
    env: &mut adanav_model::SimEnv,
    mut obs: adanav_model::RgbFrame,
    codec: FrameCodec,
    record: &mut EpisodeRecord,
    lat: &mut Vec<f64>,
) -> Result<()> {
    let id = env.episode_id().to_string();
    loop {
        let (bytes, ctype) = match codec {
            FrameCodec::Png => (encode_png(&obs), "image/png"),
            FrameCodec::Jpeg(q) => (encode_jpeg(&obs, q), "image/jpeg"),
        };
        let bytes = bytes.map_err(|e| ServeError::Config {
            field: "frame",
            problem: format!("encoding the frame of episode {id}: {e}"),
        })?;
        let t = Instant::now();
        let reply = client.step(sid, &bytes, ctype)?;
        lat.push(t.elapsed().as_secs_f64() * 1e3);
        let action = reply.primitive().ok_or_else(|| ServeError::Http {
            url: client.base().to_string(),
            problem: format!("episode {id}: the server returned action {}", reply.action),
        })?;
        let (o, done) = env.step(action)?;
        obs = o;
        let call = reply.model_call();
        adanav::push_step(
            record,
            action,
            call.as_ref(),
            env.pose(),
            env.distance_to_goal(),
        );
        if done || reply.done {
            return Ok(());
        }
    }
}

/// The `q`-quantile of `v` (nearest rank; 0 for an empty slice).
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let rank = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len());
    s[rank - 1]
}
