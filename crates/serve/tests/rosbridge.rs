//! `adanav robot` against a local WebSocket peer that speaks the rosbridge v2 JSON
//! protocol as documented (advertise / subscribe / publish; CompressedImage data in
//! base64): the real rosbridge_server needs ROS, which these machines cannot install.
//! The robot follows the server to the end of its budget, halts on a lost server, and
//! halts on the stop signal.

mod common;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use adanav_run::Reasoning;
use adanav_serve::frame::encode_jpeg;
use adanav_serve::robot::{run_robot, RobotConfig, RobotEnd};
use base64::Engine as _;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

/// A rosbridge peer on 127.0.0.1:0: records every operation it receives and publishes a
/// camera frame on the subscribed topic every 20 ms once subscribed.
async fn peer(frame: Vec<u8>) -> (String, Arc<Mutex<Vec<Value>>>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("ws://{}", listener.local_addr().unwrap());
    let ops = Arc::new(Mutex::new(Vec::new()));
    let seen = ops.clone();
    tokio::spawn(async move {
        let (stream, _) = listener.accept().await.unwrap();
        let ws = tokio_tungstenite::accept_async(stream).await.unwrap();
        let (mut tx, mut rx) = ws.split();
        let data = base64::engine::general_purpose::STANDARD.encode(&frame);
        let topic: Arc<Mutex<Option<String>>> = Arc::default();
        // Reading runs apart from publishing, so a robot that does not read its socket
        // while it moves (a full TCP buffer) never delays what it sends from being seen.
        let t = topic.clone();
        tokio::spawn(async move {
            while let Some(Ok(Message::Text(text))) = rx.next().await {
                let v: Value = serde_json::from_str(&text).unwrap();
                if v["op"] == "subscribe" {
                    *t.lock().unwrap() = v["topic"].as_str().map(str::to_string);
                }
                seen.lock().unwrap().push(v);
            }
            seen.lock().unwrap().push(json!({"op": "_closed"}));
        });
        let mut tick = tokio::time::interval(Duration::from_millis(20));
        loop {
            tick.tick().await;
            let name = topic.lock().unwrap().clone();
            if let Some(name) = name {
                let msg = json!({"op": "publish", "topic": name, "msg": {
                    "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "camera"},
                    "format": "jpeg", "data": data}});
                if tx.send(Message::text(msg.to_string())).await.is_err() {
                    break;
                }
            }
        }
    });
    (url, ops)
}

fn robot_config(max_steps: u32, stamped: bool, forward_step: f64) -> RobotConfig {
    RobotConfig {
        instruction: "walk forward past the sofa and stop at the table".into(),
        image_topic: "/camera/image_raw/compressed".into(),
        cmd_topic: "/cmd_vel".into(),
        stamped_frame: stamped.then(|| "base_link".to_string()),
        text_topic: "/adanav/action".into(),
        // Fast motions keep the test short: 25 cm at 5 m/s is 50 ms.
        linear_speed: 5.0,
        angular_speed: 10.0,
        publish_hz: 50.0,
        settle: Duration::from_millis(10),
        forward_step,
        turn_angle_deg: 15.0,
        max_steps: Some(max_steps),
    }
}

/// What the peer saw, once the robot closed the connection (at most 20 s).
fn after_close(ops: &Mutex<Vec<Value>>) -> Vec<Value> {
    for _ in 0..1000 {
        let v = ops.lock().unwrap().clone();
        if v.last().is_some_and(|l| l["op"] == "_closed") {
            return v;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("the robot never closed the connection");
}

fn published(ops: &[Value], topic: &str) -> Vec<Value> {
    ops.iter()
        .filter(|v| v["op"] == "publish" && v["topic"] == topic)
        .map(|v| v["msg"].clone())
        .collect()
}

fn is_zero(twist: &Value) -> bool {
    twist["linear"]["x"].as_f64() == Some(0.0) && twist["angular"]["z"].as_f64() == Some(0.0)
}

fn setup() -> (common::Running, Vec<u8>, f64) {
    let m = common::model();
    let sim = m.sim_config();
    let parts = common::parts(&m, sim, Reasoning::Every(2));
    let frame = encode_jpeg(&common::frame(320, 240, 3), 85).unwrap();
    (
        common::Running::start(m, parts, common::config(sim)),
        frame,
        sim.agent.forward_step,
    )
}

#[test]
fn the_robot_follows_the_server_through_rosbridge() {
    let (server, frame, step) = setup();
    let client = server.client();
    let (run, ops) = server.rt.block_on(async {
        let (url, ops) = peer(frame).await;
        let run = run_robot(
            client,
            &url,
            &robot_config(5, false, step),
            std::future::pending(),
        )
        .await;
        (run, ops)
    });
    let run = run.unwrap();
    assert!(
        matches!(run.end, RobotEnd::Budget | RobotEnd::Stop),
        "{run:?}"
    );
    assert!(run.steps >= 1 && run.steps <= 5);
    let ops = after_close(&ops);
    let advertised: Vec<(&str, &str)> = ops
        .iter()
        .filter(|v| v["op"] == "advertise")
        .map(|v| (v["topic"].as_str().unwrap(), v["type"].as_str().unwrap()))
        .collect();
    assert!(advertised.contains(&("/cmd_vel", "geometry_msgs/Twist")));
    assert!(advertised.contains(&("/adanav/action", "std_msgs/String")));
    assert!(ops.iter().any(|v| v["op"] == "subscribe"
        && v["type"] == "sensor_msgs/CompressedImage"
        && v["topic"] == "/camera/image_raw/compressed"));
    let texts = published(&ops, "/adanav/action");
    assert_eq!(texts.len(), run.steps as usize);
    assert!(
        texts[0]["data"].as_str().unwrap().contains("action:"),
        "{:?}",
        texts[0]
    );
    assert!(
        texts[0]["data"].as_str().unwrap().contains("description")
            || texts[0]["data"].as_str().unwrap().contains("summary")
            || texts[0]["data"]
                .as_str()
                .unwrap()
                .contains("error_correction"),
        "every-2 reasons at the first decision: {:?}",
        texts[0]
    );
    let cmds = published(&ops, "/cmd_vel");
    assert!(cmds.iter().any(|t| !is_zero(t)), "the robot moved");
    assert!(
        is_zero(cmds.last().unwrap()),
        "the robot ends halted: {:?}",
        &ops[ops.len().saturating_sub(4)..]
    );
}

#[test]
fn the_robot_halts_when_the_server_is_lost() {
    let (mut server, frame, step) = setup();
    let client = server.client();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let (url, ops) = rt.block_on(peer(frame));
    // Slow motions: the server goes away while the robot executes its first primitives.
    let mut cfg = robot_config(400, true, step);
    cfg.linear_speed = 0.5;
    cfg.angular_speed = 0.5;
    let handle =
        rt.spawn(async move { run_robot(client, &url, &cfg, std::future::pending()).await });
    std::thread::sleep(Duration::from_millis(400));
    server.shutdown();
    let run = rt.block_on(handle).unwrap();
    assert!(run.is_err(), "a lost server is an error: {run:?}");
    let ops = after_close(&ops);
    let cmds = published(&ops, "/cmd_vel");
    let last = cmds.last().unwrap();
    assert!(
        last["header"]["frame_id"] == "base_link",
        "TwistStamped: {last}"
    );
    assert!(
        is_zero(&last["twist"]),
        "halted after losing the server: {last}"
    );
}

#[test]
fn the_robot_halts_on_the_stop_signal() {
    let (server, frame, step) = setup();
    let client = server.client();
    let (run, ops) = server.rt.block_on(async {
        let (url, ops) = peer(frame).await;
        let mut cfg = robot_config(400, false, step);
        cfg.linear_speed = 0.5;
        cfg.angular_speed = 0.5;
        let stop = tokio::time::sleep(Duration::from_millis(300));
        let run = run_robot(client, &url, &cfg, stop).await;
        (run, ops)
    });
    assert_eq!(run.unwrap().end, RobotEnd::Interrupted);
    let ops = after_close(&ops);
    let cmds = published(&ops, "/cmd_vel");
    assert!(is_zero(cmds.last().unwrap()));
}
