//! The rosbridge v2 protocol, as much of it as a navigating robot needs: JSON operations
//! (`advertise`, `subscribe`, `publish`) over a WebSocket to a robot's rosbridge_server,
//! and the three message types involved (`sensor_msgs/CompressedImage` in,
//! `geometry_msgs/Twist` or `TwistStamped` and `std_msgs/String` out). `uint8[]` fields
//! arrive base64-encoded, as rosbridge sends them by default.
//!
//! Tested against a local WebSocket peer speaking this protocol (the real rosbridge_server
//! needs ROS, which the development machines cannot install).

use base64::Engine as _;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

use crate::error::{Result, ServeError};

/// A WebSocket to a rosbridge server.
pub struct Rosbridge {
    url: String,
    ws: tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
}

/// A velocity command (ROS REP 103: x forward, z up; positive angular z turns left).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Velocity {
    /// Forward speed, m/s.
    pub linear_x: f64,
    /// Turn rate, rad/s (positive = counter-clockwise = left).
    pub angular_z: f64,
}

/// `geometry_msgs/Twist`, or `TwistStamped` with a header in `frame_id`.
pub fn twist_msg(v: Velocity, stamped: Option<&str>, now: std::time::SystemTime) -> Value {
    let twist = json!({
        "linear": {"x": v.linear_x, "y": 0.0, "z": 0.0},
        "angular": {"x": 0.0, "y": 0.0, "z": v.angular_z},
    });
    match stamped {
        None => twist,
        Some(frame_id) => {
            let t = now
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap_or_default();
            json!({
                "header": {
                    "stamp": {"sec": t.as_secs(), "nanosec": t.subsec_nanos()},
                    "frame_id": frame_id,
                },
                "twist": twist,
            })
        }
    }
}

/// The ROS type name of the velocity topic.
pub fn twist_type(stamped: bool) -> &'static str {
    if stamped {
        "geometry_msgs/TwistStamped"
    } else {
        "geometry_msgs/Twist"
    }
}

/// The image bytes of a `sensor_msgs/CompressedImage` message (`data` in base64, or as
/// an array of bytes, which some rosbridge settings send).
pub fn compressed_image_data(msg: &Value) -> Option<Vec<u8>> {
    match msg.get("data")? {
        Value::String(s) => base64::engine::general_purpose::STANDARD.decode(s).ok(),
        Value::Array(a) => a
            .iter()
            .map(|v| v.as_u64().and_then(|b| u8::try_from(b).ok()))
            .collect(),
        _ => None,
    }
}

impl Rosbridge {
    /// Connects to `url` (e.g. `ws://robot:9090`).
    pub async fn connect(url: &str) -> Result<Rosbridge> {
        let (ws, _) =
            tokio_tungstenite::connect_async(url)
                .await
                .map_err(|e| ServeError::Rosbridge {
                    url: url.to_string(),
                    problem: format!("connecting: {e}"),
                })?;
        Ok(Rosbridge {
            url: url.to_string(),
            ws,
        })
    }

    fn err(&self, problem: impl Into<String>) -> ServeError {
        ServeError::Rosbridge {
            url: self.url.clone(),
            problem: problem.into(),
        }
    }

    /// Sends one operation.
    pub async fn send(&mut self, op: Value) -> Result<()> {
        let text = op.to_string();
        let r = self.ws.send(Message::text(text)).await;
        r.map_err(|e| self.err(format!("sending: {e}")))
    }

    /// `advertise`.
    pub async fn advertise(&mut self, topic: &str, ty: &str) -> Result<()> {
        self.send(json!({"op": "advertise", "topic": topic, "type": ty}))
            .await
    }

    /// `subscribe` with a queue of one message (the robot wants the newest frame).
    pub async fn subscribe(&mut self, topic: &str, ty: &str) -> Result<()> {
        self.send(json!({
            "op": "subscribe", "topic": topic, "type": ty, "queue_length": 1, "throttle_rate": 0,
        }))
        .await
    }

    /// `publish`.
    pub async fn publish(&mut self, topic: &str, msg: Value) -> Result<()> {
        self.send(json!({"op": "publish", "topic": topic, "msg": msg}))
            .await
    }

    /// The next message published on `topic` (other operations and topics are skipped;
    /// `status` operations with level error are returned as errors).
    pub async fn next_on(&mut self, topic: &str) -> Result<Value> {
        loop {
            let msg = match self.ws.next().await {
                Some(Ok(m)) => m,
                Some(Err(e)) => return Err(self.err(format!("receiving: {e}"))),
                None => return Err(self.err("the connection closed")),
            };
            let text = match msg {
                Message::Text(t) => t.to_string(),
                Message::Binary(b) => String::from_utf8_lossy(&b).into_owned(),
                Message::Close(_) => return Err(self.err("the peer closed the connection")),
                _ => continue,
            };
            let Ok(v) = serde_json::from_str::<Value>(&text) else {
                continue;
            };
            match v.get("op").and_then(Value::as_str) {
                Some("publish") if v.get("topic").and_then(Value::as_str) == Some(topic) => {
                    return Ok(v.get("msg").cloned().unwrap_or(Value::Null));
                }
                Some("status") if v.get("level").and_then(Value::as_str) == Some("error") => {
                    return Err(self.err(format!(
                        "rosbridge reported: {}",
                        v.get("msg").and_then(Value::as_str).unwrap_or("")
                    )));
                }
                _ => continue,
            }
        }
    }

    /// Closes the connection with the close handshake, reading until the peer answers
    /// (at most 1 s): a socket closed with unread data (camera frames keep arriving) is
    /// reset, and a reset peer drops what it has not read yet, such as the final halt.
    pub async fn close(mut self) {
        let _ = self.ws.close(None).await;
        let drain = async { while let Some(Ok(_)) = self.ws.next().await {} };
        let _ = tokio::time::timeout(std::time::Duration::from_secs(1), drain).await;
    }
}
