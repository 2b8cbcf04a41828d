//! One page's WebSocket connection: snapshots and session info out, the operator's
//! commands in, each checked ([`protocol`](super::protocol)), allowed (the control lease)
//! and logged before it becomes an [`Order`] for the bridge.

use super::auth::Counters;
use super::bridge::{self, Order};
use super::protocol::{self, ClientMsg, Part, Refusal};
use super::{App, SESSION_PERIOD};
use crate::mission::{EMBEDDED_MISSIONS, MissionFile};
use anyhow::{Result, bail};
use axum::extract::ws::{Message, WebSocket};
use rt_core::odometry::Pose2;
use rt_core::requests::SaCmdKind;
use serde_json::json;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::TrySendError;
use std::time::Instant;

/// One page's connection: snapshots out, commands in.
pub(super) async fn connection(app: Arc<App>, name: String, mut socket: WebSocket) {
    let id = app.conns.fetch_add(1, Ordering::Relaxed) + 1;
    let mut snap = app.snapshot.clone();
    let mut tick = tokio::time::interval(SESSION_PERIOD);
    let mut conn = Conn {
        id,
        name,
        moving: false,
        last_logged: String::new(),
    };
    if app.access.take(id, &conn.name, Instant::now()) {
        app.access.log(&conn.name, "connected; holds control");
    } else {
        app.access.log(&conn.name, "connected; watching");
    }
    loop {
        tokio::select! {
            m = socket.recv() => {
                let reply = match m {
                    Some(Ok(Message::Text(t))) => conn.handle(&app, t.as_str()),
                    Some(Ok(Message::Binary(b))) => {
                        let over = b.len() > protocol::MAX_MESSAGE;
                        Some(conn.refused(&app, if over { Refusal::Oversized } else { Refusal::Malformed }))
                    }
                    Some(Ok(Message::Close(_))) | None => break,
                    Some(Err(e)) => {
                        // A message past WS_LIMIT ends here: the socket closes unread.
                        // (tungstenite's capacity error says "Message too long".)
                        let e = e.to_string();
                        if e.contains("too long") {
                            Counters::bump(&app.access.counters.oversized);
                        }
                        app.access.log(&conn.name, &format!("WebSocket closed: {e}"));
                        break;
                    }
                    Some(Ok(_)) => None,
                };
                if let Some(r) = reply
                    && socket.send(Message::Text(r.to_string().into())).await.is_err()
                {
                    break;
                }
            }
            r = snap.changed() => {
                if r.is_err() {
                    break;
                }
                let s = Arc::clone(&snap.borrow_and_update());
                if socket.send(Message::Text((&*s).into())).await.is_err() {
                    break;
                }
            }
            _ = tick.tick() => {
                let now = Instant::now();
                let holder = app.access.holder(now);
                let s = json!({
                    "t": "session", "you": conn.name, "conn": id,
                    "control": app.access.holds(id, now),
                    "holder": holder,
                    "counters": app.access.counters.json(),
                    "log": app.access.log_tail(12),
                });
                if socket.send(Message::Text(s.to_string().into())).await.is_err() {
                    break;
                }
            }
        }
    }
    if app.access.release(id) {
        app.access.log(&conn.name, "disconnected; control released");
        if conn.moving {
            let _ = app.orders.try_send(Order::Stop {
                base: true,
                arm: true,
            });
        }
    } else {
        app.access.log(&conn.name, "disconnected");
    }
}

/// One connection's own state.
struct Conn {
    id: u64,
    name: String,
    moving: bool,
    last_logged: String,
}

impl Conn {
    fn refused(&self, app: &App, why: Refusal) -> serde_json::Value {
        let c = &app.access.counters;
        Counters::bump(match why {
            Refusal::Oversized => &c.oversized,
            Refusal::Malformed | Refusal::OutOfRange => &c.malformed,
        });
        app.access
            .log(&self.name, &format!("message refused: {why}"));
        json!({ "t": "reply", "ok": false, "text": format!("refused: {why}") })
    }

    fn reply(ok: bool, text: impl Into<String>) -> Option<serde_json::Value> {
        Some(json!({ "t": "reply", "ok": ok, "text": text.into() }))
    }

    /// Handles one text message; the reply to send, if any.
    fn handle(&mut self, app: &App, text: &str) -> Option<serde_json::Value> {
        let m = match ClientMsg::parse(text) {
            Ok(m) => m,
            Err(why) => return Some(self.refused(app, why)),
        };
        let now = Instant::now();
        let holds = app.access.renew(self.id, now);
        let what = format!("{m:?}");
        match m {
            ClientMsg::Ping => return None,
            ClientMsg::Take => {
                return if app.access.take(self.id, &self.name, now) {
                    app.access.log(&self.name, "took control");
                    Self::reply(true, "you hold control")
                } else {
                    let h = app.access.holder(now).unwrap_or_default();
                    app.access
                        .log(&self.name, &format!("asked for control: {h} holds it"));
                    Self::reply(false, format!("{h} holds control"))
                };
            }
            ClientMsg::Release => {
                if app.access.release(self.id) {
                    app.access.log(&self.name, "released control");
                }
                return Self::reply(true, "you watch");
            }
            ClientMsg::Check { name, toml } => {
                return Some(match load_mission(app, name, toml) {
                    Ok(m) => {
                        json!({ "t": "reply", "ok": true, "mission": true, "text": format!("mission `{}` is valid: {} ({} steps)", m.name, m.description, m.steps.len()),
                                "steps": m.steps.iter().map(|s| s.describe()).collect::<Vec<_>>() })
                    }
                    Err(e) => mission_reply(false, format!("{e:#}")),
                });
            }
            _ => {}
        }
        if m.commands() && !holds {
            Counters::bump(&app.access.counters.not_holder);
            let h = app.access.holder(now).unwrap_or_else(|| "nobody".into());
            app.access.log(
                &self.name,
                &format!("refused (not in control, {h} is): {what}"),
            );
            return Self::reply(false, format!("refused: {h} holds control"));
        }
        let order = match m {
            ClientMsg::Base { v, w } => {
                self.moving = v != 0.0 || w != 0.0;
                Order::Base { v, w }
            }
            ClientMsg::Stop { part } => {
                self.moving = false;
                Order::Stop {
                    base: part != Some(Part::Arm),
                    arm: part != Some(Part::Base),
                }
            }
            ClientMsg::Estop => Order::Estop,
            ClientMsg::Reset => Order::Reset,
            ClientMsg::Mode { mode } => match crate::cli::mode_named(&mode) {
                Some(m) => Order::Mode(m),
                None => return Some(self.refused(app, Refusal::OutOfRange)),
            },
            ClientMsg::Jog { qd } => {
                self.moving = qd.iter().any(|x| *x != 0.0);
                Order::Jog(qd)
            }
            ClientMsg::Joints { q } => Order::Joints(q),
            ClientMsg::Gripper { close } => Order::Gripper(close),
            ClientMsg::Target { x, y, th } => Order::Target(Pose2 { x, y, theta: th }),
            ClientMsg::MoveGripper {
                x,
                y,
                z,
                frame,
                base_move,
            } => match bridge::frame_named(&frame) {
                Some(frame) => Order::MoveGripper {
                    p: [x, y, z],
                    frame,
                    base_move,
                },
                None => return Some(self.refused(app, Refusal::OutOfRange)),
            },
            ClientMsg::Run { name, toml } => match load_mission(app, name, toml) {
                Ok(m) => Order::Run(Box::new(m)),
                Err(e) => {
                    app.access
                        .log(&self.name, &format!("mission refused: {e:#}"));
                    return Some(mission_reply(false, format!("{e:#}")));
                }
            },
            ClientMsg::Abort => Order::Sa(SaCmdKind::Abort),
            ClientMsg::TakeOver => Order::Sa(SaCmdKind::TakeOver),
            ClientMsg::HandBack => Order::Sa(SaCmdKind::HandBack),
            ClientMsg::Ping | ClientMsg::Take | ClientMsg::Release | ClientMsg::Check { .. } => {
                return None;
            }
        };
        let repeated = matches!(order, Order::Base { .. } | Order::Jog(_));
        match app.orders.try_send(order) {
            Ok(()) => {
                Counters::bump(&app.access.counters.commands);
                if !repeated || what != self.last_logged {
                    app.access.log(&self.name, &what);
                    self.last_logged = what;
                }
                (!repeated).then(|| json!({ "t": "reply", "ok": true, "text": "sent" }))
            }
            Err(TrySendError::Full(_)) => Self::reply(false, "the console is busy: sent again?"),
            Err(TrySendError::Disconnected(_)) => {
                Self::reply(false, "the console's bridge stopped")
            }
        }
    }
}

/// A reply about a mission file (the page shows it in the missions panel).
fn mission_reply(ok: bool, text: String) -> serde_json::Value {
    json!({ "t": "reply", "ok": ok, "mission": true, "text": text })
}

/// A shipped mission by name (never a path from the page), or an uploaded file's text;
/// checked against the knowledge base and the world.
fn load_mission(app: &App, name: Option<String>, toml: Option<String>) -> Result<MissionFile> {
    let m = match (name, toml) {
        (Some(n), None) => {
            if !EMBEDDED_MISSIONS.iter().any(|(s, _)| *s == n) {
                bail!("no shipped mission `{n}`");
            }
            MissionFile::resolve(&n)?
        }
        (None, Some(t)) => MissionFile::parse(&t, std::path::Path::new("<uploaded>"))?,
        _ => bail!("a mission name or a file, not both"),
    };
    m.check(&app.kb, app.world.as_ref())?;
    Ok(m)
}
