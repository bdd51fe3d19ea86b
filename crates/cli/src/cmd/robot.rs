//! `adanav robot`: drive a robot that runs rosbridge_server (adanav_serve::robot): camera
//! frames from a `sensor_msgs/CompressedImage` topic to a navigation server (`--server`, or
//! the model in-process on a loopback server), velocity commands and the decision texts
//! back; the robot is halted on STOP, on a lost server and on Ctrl-C.

use std::time::Duration;

use anyhow::Context;

use adanav_serve::client::NavClient;
use adanav_serve::robot::{run_robot, RobotConfig};

use super::serve::{ModelFlags, ServerFlags};

/// Arguments of `adanav robot`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// rosbridge WebSocket, e.g. ws://192.168.1.20:9090.
    #[arg(long)]
    pub rosbridge: String,
    /// The navigation server; without it the model runs in this process.
    #[arg(long)]
    pub server: Option<String>,
    /// Environment variable holding the server's bearer token.
    #[arg(long)]
    pub server_key_env: Option<String>,
    /// The instruction.
    #[arg(long)]
    pub instruction: String,
    /// Camera topic (sensor_msgs/CompressedImage).
    #[arg(long, default_value = "/camera/image_raw/compressed")]
    pub image_topic: String,
    /// Velocity topic.
    #[arg(long, default_value = "/cmd_vel")]
    pub cmd_topic: String,
    /// Publish geometry_msgs/TwistStamped with this frame id instead of Twist.
    #[arg(long)]
    pub twist_stamped: Option<String>,
    /// Topic of the action and reasoning texts (std_msgs/String).
    #[arg(long, default_value = "/adanav/action")]
    pub text_topic: String,
    /// Forward speed, m/s.
    #[arg(long, default_value_t = 0.25)]
    pub linear_speed: f64,
    /// Turn rate, rad/s.
    #[arg(long, default_value_t = 0.5)]
    pub angular_speed: f64,
    /// Velocity command rate during a primitive, Hz.
    #[arg(long, default_value_t = 10.0)]
    pub publish_hz: f64,
    /// Milliseconds after a primitive during which newer frames replace older ones.
    #[arg(long, default_value_t = 200)]
    pub settle_ms: u64,
    /// Step budget of the episode (default: the server's).
    #[arg(long)]
    pub max_steps: Option<u32>,
    /// Seconds a server request may take before the server counts as lost.
    #[arg(long, default_value_t = 30.0)]
    pub timeout_s: f64,
    #[command(flatten)]
    pub model: ModelFlags,
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.linear_speed > 0.0 && args.angular_speed > 0.0) {
        anyhow::bail!("--linear-speed and --angular-speed must be positive");
    }
    let rt = super::serve::runtime()?;
    // In-process: the model behind a loopback server on a free port, the same code path.
    let local = match &args.server {
        Some(_) => None,
        None => {
            let (model, parts, sim) = args.model.load()?;
            let flags = ServerFlags {
                listen: "127.0.0.1:0".parse()?,
                api_key_env: None,
                max_body_bytes: adanav_serve::server::DEFAULT_MAX_BODY,
                max_sessions: 4,
                idle_timeout_s: 300.0,
                batch_wait_ms: 0.0,
            };
            let cfg = flags.config(sim, format!("{:?}", parts.trigger))?;
            Some(super::serve::start(
                &rt,
                model,
                parts,
                cfg,
                std::future::pending(),
            )?)
        }
    };
    let base = match (&args.server, &local) {
        (Some(s), _) => s.clone(),
        (None, Some(l)) => format!("http://{}", l.addr),
        (None, None) => unreachable!("a local server was started"),
    };
    let client = NavClient::new(
        &base,
        super::sim_robot::token(args.server_key_env.as_deref())?,
        Duration::from_secs_f64(args.timeout_s),
    );
    let c = client.clone();
    let info = rt
        .block_on(async move { tokio::task::spawn_blocking(move || c.info()).await })
        .context("asking the server for its settings")?
        .with_context(|| format!("reaching the server {base}"))?;
    let cfg = RobotConfig {
        instruction: args.instruction.clone(),
        image_topic: args.image_topic.clone(),
        cmd_topic: args.cmd_topic.clone(),
        stamped_frame: args.twist_stamped.clone(),
        text_topic: args.text_topic.clone(),
        linear_speed: args.linear_speed,
        angular_speed: args.angular_speed,
        publish_hz: args.publish_hz,
        settle: Duration::from_millis(args.settle_ms),
        forward_step: info.sim.agent.forward_step,
        turn_angle_deg: info.sim.agent.turn_angle_deg,
        max_steps: args.max_steps,
    };
    let run = rt.block_on(run_robot(client, &args.rosbridge, &cfg, async {
        let _ = tokio::signal::ctrl_c().await;
    }));
    if let Some(l) = local {
        rt.block_on(l.shutdown())
            .context("stopping the in-process server")?;
    }
    let run = run.context("driving the robot (it was sent a zero velocity)")?;
    println!("robot: {} primitives, ended by {:?}", run.steps, run.end);
    Ok(())
}
