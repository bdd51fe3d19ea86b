//! `adanav robot`: a robot running rosbridge_server, driven by a navigation server. Per
//! step it takes the newest `sensor_msgs/CompressedImage`, posts it to the server, publishes
//! the decision's text on a `std_msgs/String` topic and executes the returned primitive as
//! velocity commands (a forward step of `forward_step` metres at `linear_speed`, a turn of
//! `turn_angle_deg` at `angular_speed`; repeated at `publish_hz` for the primitive's
//! duration, then zero). The robot is stopped (zero velocity) on STOP, when the server is
//! lost, and when `stop` fires (Ctrl-C).

use std::future::Future;
use std::time::{Duration, Instant, SystemTime};

use adanav_sim::Action;
use serde_json::json;

use crate::client::NavClient;
use crate::error::{Result, ServeError};
use crate::protocol::{CreateSession, SessionSettings, StepReply};
use crate::rosbridge::{compressed_image_data, twist_msg, twist_type, Rosbridge, Velocity};

/// Settings of the robot client.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotConfig {
    /// The instruction to follow.
    pub instruction: String,
    /// The camera topic (`sensor_msgs/CompressedImage`).
    pub image_topic: String,
    /// The velocity topic.
    pub cmd_topic: String,
    /// Publish `geometry_msgs/TwistStamped` with this frame id instead of `Twist`.
    pub stamped_frame: Option<String>,
    /// The topic of the action and reasoning texts (`std_msgs/String`).
    pub text_topic: String,
    /// Forward speed, m/s.
    pub linear_speed: f64,
    /// Turn rate, rad/s.
    pub angular_speed: f64,
    /// Rate of the velocity commands during a primitive, Hz.
    pub publish_hz: f64,
    /// After a primitive, frames arriving within this time are skipped for the newest.
    pub settle: Duration,
    /// Length of a forward primitive, metres (the server's model's).
    pub forward_step: f64,
    /// Angle of a turn primitive, degrees (the server's model's).
    pub turn_angle_deg: f64,
    /// Step budget of the session (default: the server's).
    pub max_steps: Option<u32>,
}

/// How a robot run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotEnd {
    /// The model chose STOP.
    Stop,
    /// The session's step budget ran out.
    Budget,
    /// The stop signal (Ctrl-C) fired.
    Interrupted,
}

/// What a robot run did.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotRun {
    /// Primitives received and executed (STOP included).
    pub steps: u32,
    /// Why it ended.
    pub end: RobotEnd,
}

/// The velocity and duration of one primitive.
pub fn motion(action: Action, cfg: &RobotConfig) -> (Velocity, Duration) {
    let secs = |d: f64, v: f64| Duration::from_secs_f64(if v > 0.0 { d / v } else { 0.0 });
    let turn = cfg.turn_angle_deg.to_radians();
    match action {
        Action::Stop => (Velocity::default(), Duration::ZERO),
        Action::MoveForward => (
            Velocity {
                linear_x: cfg.linear_speed,
                angular_z: 0.0,
            },
            secs(cfg.forward_step, cfg.linear_speed),
        ),
        Action::TurnLeft => (
            Velocity {
                linear_x: 0.0,
                angular_z: cfg.angular_speed,
            },
            secs(turn, cfg.angular_speed),
        ),
        Action::TurnRight => (
            Velocity {
                linear_x: 0.0,
                angular_z: -cfg.angular_speed,
            },
            secs(turn, cfg.angular_speed),
        ),
    }
}

/// The `std_msgs/String` text of a step: the decision's action text and reasoning, or the
/// queued primitive.
pub fn step_text(r: &StepReply) -> String {
    let name = match r.primitive() {
        Some(Action::Stop) => "STOP",
        Some(Action::MoveForward) => "MOVE_FORWARD",
        Some(Action::TurnLeft) => "TURN_LEFT",
        Some(Action::TurnRight) => "TURN_RIGHT",
        None => "?",
    };
    let mut s = format!("step {}: {name}", r.step);
    if let Some(t) = &r.action_text {
        s.push_str(&format!(" | action: {t}"));
    }
    if let Some(rs) = &r.reasoning {
        s.push_str(&format!(" | {}: {}", rs.mode.name(), rs.text));
    }
    s
}

struct Io<'a> {
    rb: Rosbridge,
    cfg: &'a RobotConfig,
}

impl Io<'_> {
    async fn velocity(&mut self, v: Velocity) -> Result<()> {
        let msg = twist_msg(v, self.cfg.stamped_frame.as_deref(), SystemTime::now());
        let topic = self.cfg.cmd_topic.clone();
        self.rb.publish(&topic, msg).await
    }

    async fn halt(&mut self) -> Result<()> {
        self.velocity(Velocity::default()).await
    }

    /// The newest frame: waits for one, then keeps taking newer ones for `settle`.
    async fn frame(&mut self) -> Result<Vec<u8>> {
        let topic = self.cfg.image_topic.clone();
        let mut newest = None;
        while newest.is_none() {
            let msg = self.rb.next_on(&topic).await?;
            newest = compressed_image_data(&msg);
        }
        let until = Instant::now() + self.cfg.settle;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            match tokio::time::timeout(left, self.rb.next_on(&topic)).await {
                Ok(msg) => {
                    if let Some(d) = compressed_image_data(&msg?) {
                        newest = Some(d);
                    }
                }
                Err(_) => break,
            }
        }
        newest.ok_or_else(|| ServeError::Rosbridge {
            url: String::new(),
            problem: "no image".into(),
        })
    }

    /// Executes a primitive: the velocity at `publish_hz` for its duration, then zero.
    async fn execute(&mut self, action: Action) -> Result<()> {
        let (v, d) = motion(action, self.cfg);
        let period = Duration::from_secs_f64(1.0 / self.cfg.publish_hz.max(0.1));
        let t0 = Instant::now();
        while t0.elapsed() < d {
            self.velocity(v).await?;
            tokio::time::sleep(period.min(d.saturating_sub(t0.elapsed()))).await;
        }
        self.halt().await
    }
}

/// Drives the robot at `rosbridge_url` with `client`'s server until STOP, the step budget,
/// or `stop`; a lost server or rosbridge is an error, after the robot was halted (when
/// rosbridge still answers).
pub async fn run_robot(
    client: NavClient,
    rosbridge_url: &str,
    cfg: &RobotConfig,
    stop: impl Future<Output = ()>,
) -> Result<RobotRun> {
    let rb = Rosbridge::connect(rosbridge_url).await?;
    let mut io = Io { rb, cfg };
    let ty = twist_type(cfg.stamped_frame.is_some());
    io.rb.advertise(&cfg.cmd_topic, ty).await?;
    io.rb.advertise(&cfg.text_topic, "std_msgs/String").await?;
    io.rb
        .subscribe(&cfg.image_topic, "sensor_msgs/CompressedImage")
        .await?;
    io.halt().await?;
    let req = CreateSession {
        instruction: cfg.instruction.clone(),
        settings: SessionSettings {
            max_steps: cfg.max_steps,
            ..SessionSettings::default()
        },
    };
    let c = client.clone();
    let created = blocking(move || c.create(&req)).await;
    let created = match created {
        Ok(c) => c,
        Err(e) => {
            let _ = io.halt().await;
            return Err(e);
        }
    };
    let sid = created.session_id;
    tokio::pin!(stop);
    let mut steps = 0;
    let result: Result<RobotEnd> = async {
        loop {
            let frame = tokio::select! {
                f = io.frame() => f?,
                _ = &mut stop => return Ok(RobotEnd::Interrupted),
            };
            let (c, id) = (client.clone(), sid.clone());
            let reply = tokio::select! {
                r = blocking(move || c.step(&id, &frame, "image/jpeg")) => r?,
                _ = &mut stop => return Ok(RobotEnd::Interrupted),
            };
            let action = reply.primitive().ok_or_else(|| ServeError::Http {
                url: client.base().to_string(),
                problem: format!("the server returned action {}", reply.action),
            })?;
            let topic = cfg.text_topic.clone();
            io.rb
                .publish(&topic, json!({"data": step_text(&reply)}))
                .await?;
            steps += 1;
            if action == Action::Stop {
                return Ok(RobotEnd::Stop);
            }
            tokio::select! {
                r = io.execute(action) => r?,
                _ = &mut stop => return Ok(RobotEnd::Interrupted),
            }
            if reply.done {
                return Ok(RobotEnd::Budget);
            }
        }
    }
    .await;
    // Halt first, whatever happened: the robot must not keep its last velocity.
    let halted = io.halt().await;
    let c = client.clone();
    let _ = blocking(move || c.delete(&sid)).await;
    io.rb.close().await;
    let end = result?;
    halted?;
    Ok(RobotRun { steps, end })
}

async fn blocking<T: Send + 'static>(f: impl FnOnce() -> Result<T> + Send + 'static) -> Result<T> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ServeError::Http {
            url: String::new(),
            problem: format!("client task failed: {e}"),
        })?
}
