//! The model thread: one OS thread owns the model and every session's agent state
//! ([`adanav::AgentEpisode`], the same per-episode state machine `adanav eval` drives), and
//! serves the commands the HTTP handlers send it.
//!
//! Continuous batching: the thread takes every step that has arrived, waits at most
//! `batch_wait` for the other live sessions' next frames, then runs one batched round: the
//! frames of sessions due for a decision go through one [`adanav::Agent::decide`] (one
//! batched `act`, one batched UAR forward, one batched `reason` and re-`act` for the
//! sessions that reason); the frames of sessions with queued primitives go through one
//! `observe_all`. Sessions come and go between rounds, each in its own model slot.
//!
//! A failed model call fails the sessions it names (`CoreError::Model`'s episode id; all of
//! the round when it names none) with a 502 and closes them; the other sessions of the
//! round are rewound ([`adanav::AgentEpisode::rewind`]) and run again in the next round.

use std::collections::{BTreeSet, HashMap};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use adanav::Agent;
use adanav::{ActRequest, AgentEpisode, CoreError, Deciding, EpisodeStart, NavModel};
use adanav_model::RgbFrame;
use adanav_sim::{Action, Pose};
use tokio::sync::oneshot;

use crate::error::{truncate, ApiError};
use crate::metrics::Metrics;
use crate::protocol::{CreateSession, SessionCreated, SessionState, StepReply};

/// Settings of the model thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineConfig {
    /// Sessions held at once (live or finished, until deleted or expired).
    pub max_sessions: usize,
    /// A session idle this long is dropped.
    pub idle_timeout: Duration,
    /// How long a round waits for the other live sessions' frames.
    pub batch_wait: Duration,
    /// The model's input size.
    pub frame_width: u32,
    /// See `frame_width`.
    pub frame_height: u32,
}

/// Longest accepted instruction, characters.
pub const MAX_INSTRUCTION_CHARS: usize = 4000;

/// Replies go back to the awaiting handler over a oneshot.
pub type Reply<T> = oneshot::Sender<Result<T, ApiError>>;

/// A request to the model thread.
#[derive(Debug)]
pub enum Command {
    /// Start a session.
    Create(CreateSession, Reply<SessionCreated>),
    /// Feed a frame; `all` answers with every primitive of the decision at once (the
    /// StreamVLN protocol: no frames between them).
    Step {
        /// Session id.
        id: String,
        /// The decoded frame.
        frame: RgbFrame,
        /// Drain the whole decision.
        all: bool,
        /// The replies: one per primitive executed.
        reply: Reply<Vec<StepReply>>,
    },
    /// A session's state.
    Get(String, Reply<SessionState>),
    /// Drop a session.
    Delete(String, Reply<()>),
}

struct Session {
    id: String,
    instruction: String,
    slot: Option<usize>,
    episode: AgentEpisode,
    steps: u32,
    max_steps: u32,
    finished: Option<&'static str>,
    last_seen: Instant,
    busy: bool,
}

struct StepJob {
    id: String,
    frame: RgbFrame,
    all: bool,
    reply: Reply<Vec<StepReply>>,
}

/// The model thread's state.
pub struct Engine<M> {
    model: M,
    agent: Agent,
    cfg: EngineConfig,
    sessions: HashMap<String, Session>,
    free_slots: BTreeSet<usize>,
    slots_used: usize,
    metrics: Arc<Metrics>,
}

fn model_error(e: &CoreError) -> ApiError {
    ApiError::new(
        502,
        "backend_failed",
        format!("the model failed for this session (after the backend's retries): {e}; the session is closed, create a new one"),
    )
}

fn session_id() -> String {
    format!(
        "{:016x}{:016x}",
        rand::random::<u64>(),
        rand::random::<u64>()
    )
}

impl<M: NavModel<Obs = RgbFrame>> Engine<M> {
    /// An engine over `model` with `agent`.
    pub fn new(model: M, agent: Agent, cfg: EngineConfig, metrics: Arc<Metrics>) -> Self {
        Engine {
            model,
            agent,
            cfg,
            sessions: HashMap::new(),
            free_slots: BTreeSet::new(),
            slots_used: 0,
            metrics,
        }
    }

    /// Serves `rx` until every sender is gone (the server shut down), finishing the steps
    /// already received, then ends every slot.
    pub fn run(mut self, rx: Receiver<Command>) {
        let mut jobs: Vec<StepJob> = Vec::new();
        let sweep = Duration::from_millis(500).min(self.cfg.idle_timeout);
        let mut open = true;
        while open || !jobs.is_empty() {
            if jobs.is_empty() {
                match rx.recv_timeout(sweep) {
                    Ok(c) => self.accept(c, &mut jobs),
                    Err(RecvTimeoutError::Timeout) => {
                        self.expire();
                        continue;
                    }
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            }
            // Gather the other live sessions' frames for one batched round.
            let deadline = Instant::now() + self.cfg.batch_wait;
            while open && jobs.len() < self.live() {
                let now = Instant::now();
                if now >= deadline {
                    break;
                }
                match rx.recv_timeout(deadline - now) {
                    Ok(c) => self.accept(c, &mut jobs),
                    Err(RecvTimeoutError::Timeout) => break,
                    Err(RecvTimeoutError::Disconnected) => open = false,
                }
            }
            while open {
                match rx.try_recv() {
                    Ok(c) => self.accept(c, &mut jobs),
                    Err(std::sync::mpsc::TryRecvError::Empty) => break,
                    Err(std::sync::mpsc::TryRecvError::Disconnected) => open = false,
                }
            }
            jobs = self.round(std::mem::take(&mut jobs));
            self.expire();
        }
        let slots: Vec<usize> = self.sessions.values().filter_map(|s| s.slot).collect();
        let _ = self.model.end(&slots);
    }

    /// Sessions that can still post a frame.
    fn live(&self) -> usize {
        self.sessions
            .values()
            .filter(|s| s.finished.is_none())
            .count()
    }

    fn accept(&mut self, c: Command, jobs: &mut Vec<StepJob>) {
        match c {
            Command::Create(req, reply) => {
                let r = self.create(req);
                let _ = reply.send(r);
            }
            Command::Get(id, reply) => {
                let _ = reply.send(self.state(&id));
            }
            Command::Delete(id, reply) => {
                let r = match self.sessions.remove(&id) {
                    Some(s) => {
                        self.release(s.slot);
                        self.metrics.sessions(0, 0, self.sessions.len());
                        Ok(())
                    }
                    None => Err(ApiError::unknown_session(&id)),
                };
                let _ = reply.send(r);
            }
            Command::Step {
                id,
                frame,
                all,
                reply,
            } => {
                let Some(s) = self.sessions.get_mut(&id) else {
                    let _ = reply.send(Err(ApiError::unknown_session(&id)));
                    return;
                };
                s.last_seen = Instant::now();
                if let Some(why) = s.finished {
                    let _ = reply.send(Err(ApiError::new(
                        409,
                        "session_finished",
                        format!(
                            "the session ended ({why}): create a new session for the next episode"
                        ),
                    )));
                    return;
                }
                if s.busy {
                    let _ = reply.send(Err(ApiError::new(
                        409,
                        "step_in_flight",
                        "a step of this session is still being served: post the next frame after its reply",
                    )));
                    return;
                }
                s.busy = true;
                jobs.push(StepJob {
                    id,
                    frame,
                    all,
                    reply,
                });
            }
        }
    }

    fn create(&mut self, req: CreateSession) -> Result<SessionCreated, ApiError> {
        let instruction = req.instruction.trim().to_string();
        if instruction.is_empty() {
            return Err(ApiError::bad_request(
                "bad_instruction",
                "the instruction is empty",
            ));
        }
        if instruction.chars().count() > MAX_INSTRUCTION_CHARS {
            return Err(ApiError::bad_request(
                "bad_instruction",
                format!("the instruction is longer than {MAX_INSTRUCTION_CHARS} characters"),
            ));
        }
        let server_max = self.agent.cfg.max_steps;
        let max_steps = match req.settings.max_steps {
            None => server_max,
            Some(n) if (1..=server_max).contains(&n) => n,
            Some(n) => {
                return Err(ApiError::bad_request(
                    "bad_settings",
                    format!("settings.max_steps {n} is outside 1..={server_max}"),
                ))
            }
        };
        if let Some(e) = &req.settings.episode_id {
            if e.is_empty() || e.len() > 256 {
                return Err(ApiError::bad_request(
                    "bad_settings",
                    "settings.episode_id must have 1 to 256 bytes",
                ));
            }
        }
        if self.sessions.len() >= self.cfg.max_sessions {
            self.expire();
            if self.sessions.len() >= self.cfg.max_sessions {
                return Err(ApiError::new(
                    429,
                    "too_many_sessions",
                    format!(
                        "the server holds its maximum of {} sessions: delete finished ones or retry later",
                        self.cfg.max_sessions
                    ),
                ));
            }
        }
        let id = session_id();
        let episode_id = req
            .settings
            .episode_id
            .clone()
            .unwrap_or_else(|| id.clone());
        let slot = match self.free_slots.pop_first() {
            Some(s) => s,
            None => {
                self.slots_used += 1;
                self.slots_used - 1
            }
        };
        let start = EpisodeStart {
            episode_id: episode_id.clone(),
            instruction: instruction.clone(),
            seed: 0,
        };
        let agent = &self.agent;
        let episode =
            match agent.begin_episode(&mut self.model, slot, start, "", req.settings.rollout_index)
            {
                Ok(e) => e,
                Err(e) => {
                    self.release(Some(slot));
                    return Err(ApiError::new(
                        502,
                        "backend_failed",
                        format!("starting the session failed: {e}"),
                    ));
                }
            };
        self.sessions.insert(
            id.clone(),
            Session {
                id: id.clone(),
                instruction,
                slot: Some(slot),
                episode,
                steps: 0,
                max_steps,
                finished: None,
                last_seen: Instant::now(),
                busy: false,
            },
        );
        self.metrics.sessions(1, 0, self.sessions.len());
        Ok(SessionCreated {
            session_id: id,
            episode_id,
            max_steps,
            frame_width: self.cfg.frame_width,
            frame_height: self.cfg.frame_height,
        })
    }

    fn state(&self, id: &str) -> Result<SessionState, ApiError> {
        let s = self
            .sessions
            .get(id)
            .ok_or_else(|| ApiError::unknown_session(id))?;
        let r = s.episode.rollout();
        Ok(SessionState {
            session_id: s.id.clone(),
            episode_id: r.record.episode_id.clone(),
            instruction: s.instruction.clone(),
            steps: s.steps,
            decisions: s.episode.decision_steps(),
            queued: s.episode.queued(),
            entropies: r.decisions.iter().map(|d| d.draft_entropy.value).collect(),
            reasoning_calls: r.record.reasoning_calls.clone(),
            last_reasoning: r
                .record
                .steps
                .iter()
                .rev()
                .find_map(|st| st.reasoning_text.clone()),
            finished: s.finished.map(str::to_string),
            idle_s: s.last_seen.elapsed().as_secs_f64(),
        })
    }

    fn release(&mut self, slot: Option<usize>) {
        if let Some(slot) = slot {
            let _ = self.model.end(&[slot]);
            self.free_slots.insert(slot);
        }
    }

    /// Drops sessions idle past the timeout (never one with a step in flight).
    fn expire(&mut self) {
        let timeout = self.cfg.idle_timeout;
        let old: Vec<String> = self
            .sessions
            .values()
            .filter(|s| !s.busy && s.last_seen.elapsed() > timeout)
            .map(|s| s.id.clone())
            .collect();
        if old.is_empty() {
            return;
        }
        for id in &old {
            if let Some(s) = self.sessions.remove(id) {
                self.release(s.slot);
            }
        }
        self.metrics
            .sessions(0, old.len() as u64, self.sessions.len());
    }

    /// One batched round over `jobs`; returns the jobs to run again (sessions rewound after
    /// another session's model failure).
    fn round(&mut self, jobs: Vec<StepJob>) -> Vec<StepJob> {
        // Take the sessions out of the map so that the round can hold them all mutably.
        let mut work: Vec<(Session, StepJob)> = Vec::with_capacity(jobs.len());
        for job in jobs {
            match self.sessions.remove(&job.id) {
                Some(s) => work.push((s, job)),
                None => {
                    let _ = job.reply.send(Err(ApiError::unknown_session(&job.id)));
                }
            }
        }
        let mut failed: Vec<(usize, ApiError)> = Vec::new();
        let mut retry: Vec<usize> = Vec::new();
        // Frames of sessions with queued primitives: the model's frame history only.
        let observed: Vec<usize> = (0..work.len())
            .filter(|&k| !work[k].0.episode.needs_decision())
            .collect();
        if !observed.is_empty() {
            let reqs: Vec<ActRequest<'_, RgbFrame>> = observed
                .iter()
                .filter_map(|&k| {
                    Some(ActRequest {
                        slot: work[k].0.slot?,
                        obs: &work[k].1.frame,
                    })
                })
                .collect();
            if let Err(e) = self.model.observe_all(&reqs) {
                let err = model_error(&e);
                failed.extend(observed.iter().map(|&k| (k, err.clone())));
            }
        }
        let due: Vec<usize> = (0..work.len())
            .filter(|&k| work[k].0.episode.needs_decision())
            .collect();
        if !due.is_empty() {
            let marks: Vec<_> = due.iter().map(|&k| work[k].0.episode.mark()).collect();
            let agent = &self.agent;
            let result = {
                let mut items: Vec<Deciding<'_, RgbFrame>> = Vec::with_capacity(due.len());
                for (k, (s, job)) in work.iter_mut().enumerate() {
                    if let (true, Some(slot)) = (due.contains(&k), s.slot) {
                        items.push(Deciding {
                            slot,
                            episode: &mut s.episode,
                            obs: &job.frame,
                        });
                    }
                }
                agent.decide(&mut self.model, &mut items)
            };
            match result {
                Ok(()) => self.metrics.decision_round(due.len()),
                Err(e) => {
                    let named = match &e {
                        CoreError::Model { episode_id, .. } if !episode_id.is_empty() => {
                            Some(episode_id.clone())
                        }
                        _ => None,
                    };
                    let err = model_error(&e);
                    for (&k, mark) in due.iter().zip(marks) {
                        let s = &mut work[k].0;
                        let innocent = named
                            .as_ref()
                            .is_some_and(|n| n != &s.episode.rollout().record.episode_id);
                        if innocent {
                            s.episode.rewind(mark);
                            retry.push(k);
                        } else {
                            failed.push((k, err.clone()));
                        }
                    }
                }
            }
        }
        let mut again = Vec::new();
        for (k, (mut s, job)) in work.into_iter().enumerate() {
            if let Some((_, err)) = failed.iter().find(|(f, _)| *f == k) {
                s.finished = Some("failed");
                s.busy = false;
                let slot = s.slot.take();
                self.release(slot);
                let _ = job.reply.send(Err(err.clone()));
                self.sessions.insert(s.id.clone(), s);
                continue;
            }
            if retry.contains(&k) {
                self.sessions.insert(s.id.clone(), s);
                again.push(job);
                continue;
            }
            let replies = self.execute(&mut s, job.all);
            s.busy = false;
            s.last_seen = Instant::now();
            self.sessions.insert(s.id.clone(), s);
            let _ = job.reply.send(replies);
        }
        again
    }

    /// Pops the primitive(s) to execute now and ends the session on STOP or its budget.
    fn execute(&mut self, s: &mut Session, all: bool) -> Result<Vec<StepReply>, ApiError> {
        let mut out = Vec::new();
        while let Some((action, call)) = s.episode.next_primitive() {
            if let Some(m) = call.as_ref().and_then(|c| c.mode) {
                self.metrics.reasoning(m.name());
            }
            // The server does not know the robot's pose: the record keeps the decisions.
            s.episode.record_step(
                action,
                call.as_ref(),
                Pose {
                    position: [0.0; 3],
                    heading: 0.0,
                },
                f64::NAN,
            );
            let step = s.steps;
            s.steps += 1;
            let done = action == Action::Stop || s.steps >= s.max_steps;
            out.push(StepReply::new(step, action, call.as_ref(), done));
            if done {
                s.finished = Some(if action == Action::Stop {
                    "stop"
                } else {
                    "max_steps"
                });
                s.episode.finish(false);
                let slot = s.slot.take();
                self.release(slot);
                break;
            }
            if !all {
                break;
            }
        }
        if out.is_empty() {
            return Err(ApiError::new(
                500,
                "internal",
                format!(
                    "session {} had no primitive to execute after its decision",
                    truncate(&s.id, 64)
                ),
            ));
        }
        Ok(out)
    }
}
