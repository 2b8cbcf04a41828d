//! The services a gateway can bridge, generic over [`Topic`]: what class each is (command,
//! request, state…), the frame's bytes (a safe byte view of the `#[repr(C)]` frames), the
//! fields that hold a `CLOCK_MONOTONIC` time (re-stamped into the receiver's clock), and the
//! two lanes of one service: iceoryx2 → Zenoh (outbound) and Zenoh → iceoryx2 (inbound).

use crate::clock::to_local;
use crate::envelope::{self, DecodeError, Kind};
use iceoryx2::node::Node;
use rt_core::frames::{
    AgentStatus, ArmCommand, ArmState, BaseCommand, BaseState, CameraFrame, LaserScan, Mission,
    MissionProgress, PlantTruth, Report, Request, SaCommand, SonarRing, TestImage, link_drop,
};
use rt_core::services::{self, Ipc, Pub, ServiceError, Sub, Topic};
use rt_core::services::{
    ArmCommandTopic, ArmReportTopic, ArmStateTopic, ArmStatusTopic, BaseCommandTopic,
    BaseReportTopic, BaseStateTopic, BaseStatusTopic, LaserTopic, PlantTruthTopic,
    PlaraReportTopic, PlaraRequestTopic, PlaraStatusTopic, PlmraReportTopic, PlmraRequestTopic,
    PlmraStatusTopic, SonarTopic, TestImageTopic,
};
use rt_core::services::{
    CameraTopic, MissionProgressTopic, MissionTopic, SaCommandTopic, SaStatusTopic,
};

/// What a topic is to the link: it decides who may send it and what is checked on receipt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicClass {
    /// Commands to the operative layers: age-checked, stopped on link loss.
    Command,
    /// Requests to the piloting agents.
    Request,
    /// Missions and operator commands to the Supervisory Agent.
    Mission,
    /// State and sensor frames of the robot.
    State,
    /// Reports that end requests.
    Report,
    /// Health of the agents.
    Status,
}

impl TopicClass {
    /// True for the classes the off-board site may send (the access rules say the same).
    pub fn offboard_may_send(self) -> bool {
        matches!(
            self,
            TopicClass::Command | TopicClass::Request | TopicClass::Mission
        )
    }

    /// Its name, for messages.
    pub fn name(self) -> &'static str {
        match self {
            TopicClass::Command => "a command",
            TopicClass::Request => "a request",
            TopicClass::Mission => "a mission",
            TopicClass::State => "state",
            TopicClass::Report => "a report",
            TopicClass::Status => "a status",
        }
    }
}

/// A frame the gateway carries: plain bytes and the fields that hold a time.
///
/// # Safety
/// The type is `#[repr(C)]`, has no padding bytes (its reserved fields fill every gap, see
/// `docs/frames.md`), and every bit pattern of its size is a valid value (only integers,
/// floats and arrays of them: no `bool`, enum, reference or pointer).
pub unsafe trait WireFrame: Copy + 'static {
    /// Maps every `CLOCK_MONOTONIC` field (the header's stamp, deadlines) with `f`; a zero
    /// deadline means none and stays zero.
    fn map_times(&mut self, f: &dyn Fn(u64) -> u64);
    /// The header's stamp.
    fn stamp(&self) -> u64;
}

macro_rules! wire {
    ($t:ty $(, $deadline:ident)?) => {
        // SAFETY: the rt-core frames are repr(C) plain data without padding (checked against
        // docs/frames.md by rt-core's frames_layout test); all fields are integers or floats.
        unsafe impl WireFrame for $t {
            fn map_times(&mut self, f: &dyn Fn(u64) -> u64) {
                self.header.stamp_ns = f(self.header.stamp_ns);
                $(if self.$deadline != 0 {
                    self.$deadline = f(self.$deadline).max(1);
                })?
            }
            fn stamp(&self) -> u64 {
                self.header.stamp_ns
            }
        }
    };
}

wire!(BaseState);
wire!(ArmState);
wire!(BaseCommand, deadline_ns);
wire!(ArmCommand, deadline_ns);
wire!(LaserScan);
wire!(SonarRing);
wire!(AgentStatus);
wire!(PlantTruth);
wire!(Request, deadline_ns);
wire!(Report);
wire!(TestImage);
wire!(CameraFrame);
wire!(Mission, deadline_ns);
wire!(MissionProgress);
wire!(SaCommand);

/// The frame's bytes.
pub fn as_bytes<T: WireFrame>(v: &T) -> &[u8] {
    // SAFETY: T has no padding (WireFrame's contract), so all its size_of bytes are
    // initialised; the slice borrows v.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) }
}

/// A frame from bytes; the length must be exactly `size_of::<T>()`.
pub fn from_bytes<T: WireFrame>(b: &[u8]) -> Result<T, DecodeError> {
    if b.len() != size_of::<T>() {
        return Err(DecodeError::FrameSize {
            expected: size_of::<T>(),
            actual: b.len(),
        });
    }
    // SAFETY: the length is checked; every bit pattern is a valid T (WireFrame's contract);
    // read_unaligned copes with the Zenoh buffer's alignment.
    Ok(unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<T>()) })
}

/// Every bridgeable topic path, with its class.
pub const TOPIC_CLASSES: &[(&str, TopicClass)] = &[
    ("base/command", TopicClass::Command),
    ("arm/command", TopicClass::Command),
    ("plara/request", TopicClass::Request),
    ("plmra/request", TopicClass::Request),
    ("base/state", TopicClass::State),
    ("arm/state", TopicClass::State),
    ("base/laser", TopicClass::State),
    ("base/sonar", TopicClass::State),
    ("plant/truth", TopicClass::State),
    ("base/report", TopicClass::Report),
    ("arm/report", TopicClass::Report),
    ("plara/report", TopicClass::Report),
    ("plmra/report", TopicClass::Report),
    ("base/status", TopicClass::Status),
    ("arm/status", TopicClass::Status),
    ("plara/status", TopicClass::Status),
    ("plmra/status", TopicClass::Status),
    ("test/image", TopicClass::State),
    ("camera/image", TopicClass::State),
    ("sa/mission", TopicClass::Mission),
    ("sa/command", TopicClass::Mission),
    ("sa/progress", TopicClass::Report),
    ("sa/status", TopicClass::Status),
];

/// Every bridgeable topic path.
pub const TOPICS: &[&str] = &[
    "base/command",
    "arm/command",
    "plara/request",
    "plmra/request",
    "base/state",
    "arm/state",
    "base/laser",
    "base/sonar",
    "plant/truth",
    "base/report",
    "arm/report",
    "plara/report",
    "plmra/report",
    "base/status",
    "arm/status",
    "plara/status",
    "plmra/status",
    "test/image",
    "camera/image",
    "sa/mission",
    "sa/command",
    "sa/progress",
    "sa/status",
];

/// The class of a topic path, if it is bridgeable.
pub fn class_of(path: &str) -> Option<TopicClass> {
    TOPIC_CLASSES
        .iter()
        .find(|(p, _)| *p == path)
        .map(|(_, c)| *c)
}

/// The Zenoh key of a topic: `robuter/<robot>/<path>` (the iceoryx2 service name).
pub fn key(robot: &str, path: &str) -> String {
    format!("robuter/{robot}/{path}")
}

/// The Zenoh key a site's heartbeats go on: `robuter/<robot>/link/heartbeat/<side>`.
pub fn heartbeat_key(robot: &str, side: crate::config::Side) -> String {
    format!("robuter/{robot}/link/heartbeat/{}", side.name())
}

/// Counters one lane updates.
#[derive(Debug, Default, Clone, Copy)]
pub struct Counters {
    /// Frames sent to the peer.
    pub out: u64,
    /// Frames delivered into this site.
    pub delivered: u64,
    /// Drops by reason ([`link_drop`] indices).
    pub dropped: [u64; link_drop::COUNT],
}

/// What the sending side of a lane needs from the gateway each poll.
pub struct OutCtx<'a> {
    /// The gateway's clock now (ns, skewed by the test knob).
    pub now_ns: u64,
    /// The test knob's clock skew (ns), added to every time this site sends.
    pub skew_ns: i64,
    /// Scratch buffer for the envelope.
    pub buf: &'a mut Vec<u8>,
    /// Counters.
    pub counters: &'a mut Counters,
}

/// Sends an envelope on Zenoh: the put of the gateway (a closure so the lanes do not know
/// Zenoh's types and tests can stand in for it). Returns false when the put failed.
pub type PutFn<'a> = dyn FnMut(&[u8]) -> bool + 'a;

/// The sending half of a bridged service: iceoryx2 subscriber → Zenoh.
pub trait Outbound {
    /// The topic path.
    fn path(&self) -> &'static str;
    /// Takes what arrived on iceoryx2 and sends it (rate-capped topics: the newest frame,
    /// at most at the rate). Returns the frames sent.
    fn poll(&mut self, ctx: &mut OutCtx<'_>, put: &mut PutFn<'_>) -> usize;
}

/// Why an inbound frame was not delivered (its [`link_drop`] index).
pub type DropReason = usize;

/// What the receiving side of a lane needs from the gateway for one frame.
#[derive(Debug, Clone, Copy)]
pub struct InCtx {
    /// Local `CLOCK_MONOTONIC` now (ns, without any skew).
    pub now_ns: u64,
    /// Peer clock minus local clock (ns), if estimated.
    pub offset_ns: Option<i64>,
    /// `safety.command_max_age` (ns).
    pub max_age_ns: u64,
    /// Commands are forwarded only when stamped (local clock) after this time: the link is
    /// up since then; `None` while the link is lost.
    pub commands_since_ns: Option<u64>,
}

/// The receiving half of a bridged service: Zenoh → iceoryx2 publisher.
pub trait Inbound {
    /// The topic path.
    fn path(&self) -> &'static str;
    /// Checks one received payload, re-stamps it into the local clock and publishes it.
    fn deliver(&mut self, payload: &[u8], ctx: &InCtx) -> Result<(), DropReason>;
}

struct OutLane<T: Topic> {
    sub: Sub<T::Frame>,
    period_ns: Option<u64>,
    next_due_ns: Option<u64>,
    pending: Option<T::Frame>,
    seq: u64,
}

impl<T: Topic> Outbound for OutLane<T>
where
    T::Frame: WireFrame,
{
    fn path(&self) -> &'static str {
        T::PATH
    }

    fn poll(&mut self, ctx: &mut OutCtx<'_>, put: &mut PutFn<'_>) -> usize {
        let mut sent = 0;
        match self.period_ns {
            None => {
                while let Ok(Some(s)) = self.sub.receive() {
                    let f = *s.payload();
                    drop(s);
                    sent += usize::from(self.send(f, ctx, put));
                }
            }
            Some(period) => {
                while let Ok(Some(s)) = self.sub.receive() {
                    if self.pending.replace(*s.payload()).is_some() {
                        ctx.counters.dropped[link_drop::RATE] += 1;
                    }
                }
                // The schedule advances by whole periods from its own last slot, not from
                // the send time: a source at the capped rate with jitter is not delayed a
                // little more at every frame (it was: the lag grew to a whole period).
                // After a pause the schedule restarts at now (at most two frames close).
                let due = self.next_due_ns.is_none_or(|t| ctx.now_ns >= t);
                if due && let Some(f) = self.pending.take() {
                    let slot = self.next_due_ns.unwrap_or(ctx.now_ns);
                    self.next_due_ns = Some((slot + period).max(ctx.now_ns));
                    sent += usize::from(self.send(f, ctx, put));
                }
            }
        }
        sent
    }
}

impl<T: Topic> OutLane<T>
where
    T::Frame: WireFrame,
{
    fn send(&mut self, mut f: T::Frame, ctx: &mut OutCtx<'_>, put: &mut PutFn<'_>) -> bool {
        if ctx.skew_ns != 0 {
            let skew = ctx.skew_ns;
            f.map_times(&|t| to_local(t, -skew));
        }
        self.seq += 1;
        envelope::encode(Kind::Frame, self.seq, ctx.now_ns, as_bytes(&f), ctx.buf);
        if put(ctx.buf) {
            ctx.counters.out += 1;
            true
        } else {
            ctx.counters.dropped[link_drop::SEND] += 1;
            false
        }
    }
}

struct InLane<T: Topic> {
    publisher: Pub<T::Frame>,
    class: TopicClass,
}

impl<T: Topic> Inbound for InLane<T>
where
    T::Frame: WireFrame,
{
    fn path(&self) -> &'static str {
        T::PATH
    }

    fn deliver(&mut self, payload: &[u8], ctx: &InCtx) -> Result<(), DropReason> {
        let mut f: T::Frame = from_bytes(payload).map_err(|_| link_drop::MALFORMED)?;
        let is_command = matches!(self.class, TopicClass::Command);
        let Some(offset) = ctx.offset_ns else {
            if is_command || self.class == TopicClass::Request {
                return Err(link_drop::NO_CLOCK);
            }
            // State before the first estimate: delivered with the receipt time as stamp.
            f.map_times(&|_| ctx.now_ns);
            return self.publish(f);
        };
        f.map_times(&|t| to_local(t, offset));
        if is_command {
            check_command_age(f.stamp(), ctx)?;
        }
        self.publish(f)
    }
}

impl<T: Topic> InLane<T>
where
    T::Frame: WireFrame,
{
    fn publish(&mut self, f: T::Frame) -> Result<(), DropReason> {
        services::publish(&self.publisher, f).map_err(|_| link_drop::SEND)
    }
}

/// The checks of a command's stamp (already in the local clock) on receipt: link up, sent
/// after the link came back, not older than the age limit nor in the future by more.
pub fn check_command_age(stamp_ns: u64, ctx: &InCtx) -> Result<(), DropReason> {
    let Some(since) = ctx.commands_since_ns else {
        return Err(link_drop::LINK_LOST);
    };
    if ctx.now_ns > stamp_ns && ctx.now_ns - stamp_ns > ctx.max_age_ns {
        return Err(link_drop::STALE);
    }
    if stamp_ns > ctx.now_ns && stamp_ns - ctx.now_ns > ctx.max_age_ns {
        return Err(link_drop::FUTURE);
    }
    if stamp_ns < since {
        return Err(link_drop::LINK_LOST);
    }
    Ok(())
}

fn out_lane<T: Topic + 'static>(
    node: &Node<Ipc>,
    robot: &str,
    rate_hz: Option<f64>,
) -> Result<Box<dyn Outbound>, ServiceError>
where
    T::Frame: WireFrame,
{
    Ok(Box::new(OutLane::<T> {
        sub: services::subscriber::<T>(node, robot)?,
        period_ns: rate_hz.map(|r| (1e9 / r).round() as u64),
        next_due_ns: None,
        pending: None,
        seq: 0,
    }))
}

fn in_lane<T: Topic + 'static>(
    node: &Node<Ipc>,
    robot: &str,
) -> Result<Box<dyn Inbound>, ServiceError>
where
    T::Frame: WireFrame,
{
    Ok(Box::new(InLane::<T> {
        publisher: services::publisher::<T>(node, robot)?,
        class: class_of(T::PATH).unwrap_or(TopicClass::State),
    }))
}

macro_rules! by_path {
    ($path:expr, $f:ident, $($args:expr),*) => {
        match $path {
            "base/command" => Some($f::<BaseCommandTopic>($($args),*)),
            "arm/command" => Some($f::<ArmCommandTopic>($($args),*)),
            "plara/request" => Some($f::<PlaraRequestTopic>($($args),*)),
            "plmra/request" => Some($f::<PlmraRequestTopic>($($args),*)),
            "base/state" => Some($f::<BaseStateTopic>($($args),*)),
            "arm/state" => Some($f::<ArmStateTopic>($($args),*)),
            "base/laser" => Some($f::<LaserTopic>($($args),*)),
            "base/sonar" => Some($f::<SonarTopic>($($args),*)),
            "plant/truth" => Some($f::<PlantTruthTopic>($($args),*)),
            "base/report" => Some($f::<BaseReportTopic>($($args),*)),
            "arm/report" => Some($f::<ArmReportTopic>($($args),*)),
            "plara/report" => Some($f::<PlaraReportTopic>($($args),*)),
            "plmra/report" => Some($f::<PlmraReportTopic>($($args),*)),
            "base/status" => Some($f::<BaseStatusTopic>($($args),*)),
            "arm/status" => Some($f::<ArmStatusTopic>($($args),*)),
            "plara/status" => Some($f::<PlaraStatusTopic>($($args),*)),
            "plmra/status" => Some($f::<PlmraStatusTopic>($($args),*)),
            "test/image" => Some($f::<TestImageTopic>($($args),*)),
            "camera/image" => Some($f::<CameraTopic>($($args),*)),
            "sa/mission" => Some($f::<MissionTopic>($($args),*)),
            "sa/command" => Some($f::<SaCommandTopic>($($args),*)),
            "sa/progress" => Some($f::<MissionProgressTopic>($($args),*)),
            "sa/status" => Some($f::<SaStatusTopic>($($args),*)),
            _ => None,
        }
    };
}

/// The outbound lane of a topic path; `None` for a path that is not bridgeable.
pub fn outbound(
    path: &str,
    node: &Node<Ipc>,
    robot: &str,
    rate_hz: Option<f64>,
) -> Option<Result<Box<dyn Outbound>, ServiceError>> {
    by_path!(path, out_lane, node, robot, rate_hz)
}

/// The inbound lane of a topic path; `None` for a path that is not bridgeable.
pub fn inbound(
    path: &str,
    node: &Node<Ipc>,
    robot: &str,
) -> Option<Result<Box<dyn Inbound>, ServiceError>> {
    by_path!(path, in_lane, node, robot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::frames::Header;

    const MS: u64 = 1_000_000;

    #[test]
    fn every_topic_has_a_class_and_both_lanes() {
        assert_eq!(TOPICS.len(), TOPIC_CLASSES.len());
        for (t, (p, _)) in TOPICS.iter().zip(TOPIC_CLASSES) {
            assert_eq!(t, p);
        }
        let node = services::node_in("gw-bridge-test", Some("gwtest")).unwrap();
        let robot = format!("gwb{}", std::process::id());
        for t in TOPICS {
            assert!(class_of(t).is_some(), "{t}");
            assert_eq!(
                outbound(t, &node, &robot, None).unwrap().unwrap().path(),
                *t
            );
            assert_eq!(inbound(t, &node, &robot).unwrap().unwrap().path(), *t);
        }
        assert!(outbound("base/lazer", &node, &robot, None).is_none());
    }

    #[test]
    fn bytes_round_trip_and_wrong_sizes_are_refused() {
        let c = BaseCommand {
            header: Header::new(8, 3, 1234),
            kind: 2,
            v: 0.5,
            target: [1.0, f64::NAN, -3.0],
            deadline_ns: 99,
            ..BaseCommand::default()
        };
        let b = as_bytes(&c).to_vec();
        assert_eq!(b.len(), size_of::<BaseCommand>());
        let back: BaseCommand = from_bytes(&b).unwrap();
        assert_eq!(as_bytes(&back), &b[..], "bytes unchanged");
        assert!(from_bytes::<BaseCommand>(&b[1..]).is_err());
        assert!(from_bytes::<ArmCommand>(&b).is_err());
        // An odd offset (Zenoh's buffers are not aligned for the frame).
        let mut shifted = vec![0u8];
        shifted.extend_from_slice(&b);
        let back: BaseCommand = from_bytes(&shifted[1..]).unwrap();
        assert_eq!(back.header, c.header);
    }

    #[test]
    fn times_are_mapped_and_zero_deadlines_stay_zero() {
        let mut c = ArmCommand {
            header: Header::new(8, 1, 10 * MS),
            deadline_ns: 50 * MS,
            ..ArmCommand::default()
        };
        c.map_times(&|t| to_local(t, 4 * MS as i64));
        assert_eq!((c.header.stamp_ns, c.deadline_ns), (6 * MS, 46 * MS));
        let mut r = Request::default();
        r.map_times(&|t| t + 1);
        assert_eq!(r.deadline_ns, 0);
        assert_eq!(r.header.stamp_ns, 1);
    }

    #[test]
    fn command_age_checks() {
        let ctx = InCtx {
            now_ns: 1_000 * MS,
            offset_ns: Some(0),
            max_age_ns: 100 * MS,
            commands_since_ns: Some(500 * MS),
        };
        assert_eq!(check_command_age(950 * MS, &ctx), Ok(()));
        assert_eq!(check_command_age(899 * MS, &ctx), Err(link_drop::STALE));
        assert_eq!(check_command_age(1_101 * MS, &ctx), Err(link_drop::FUTURE));
        let back = InCtx {
            commands_since_ns: Some(960 * MS),
            ..ctx
        };
        assert_eq!(
            check_command_age(950 * MS, &back),
            Err(link_drop::LINK_LOST)
        );
        let lost = InCtx {
            commands_since_ns: None,
            ..ctx
        };
        assert_eq!(
            check_command_age(999 * MS, &lost),
            Err(link_drop::LINK_LOST)
        );
    }

    #[test]
    fn an_inbound_command_is_restamped_or_dropped() {
        let node = services::node_in("gw-inbound-test", Some("gwtest")).unwrap();
        let robot = format!("gwi{}", std::process::id());
        let sub = services::subscriber::<BaseCommandTopic>(&node, &robot).unwrap();
        let mut lane = inbound("base/command", &node, &robot).unwrap().unwrap();
        // The peer's clock is 5 s ahead: a command it stamped 10 ms ago at its 5_990 ms.
        let offset = 5_000 * MS as i64;
        let ctx = InCtx {
            now_ns: 1_000 * MS,
            offset_ns: Some(offset),
            max_age_ns: 100 * MS,
            commands_since_ns: Some(0),
        };
        let c = BaseCommand {
            header: Header::new(8, 1, 5_990 * MS),
            deadline_ns: 7_000 * MS,
            ..BaseCommand::default()
        };
        lane.deliver(as_bytes(&c), &ctx).unwrap();
        let got = services::take_newest(&sub).unwrap();
        assert_eq!(got.header.stamp_ns, 990 * MS);
        assert_eq!(got.deadline_ns, 2_000 * MS);
        let old = BaseCommand {
            header: Header::new(8, 2, 5_800 * MS),
            ..c
        };
        assert_eq!(lane.deliver(as_bytes(&old), &ctx), Err(link_drop::STALE));
        assert_eq!(lane.deliver(&[0u8; 3], &ctx), Err(link_drop::MALFORMED));
        let no_clock = InCtx {
            offset_ns: None,
            ..ctx
        };
        assert_eq!(
            lane.deliver(as_bytes(&c), &no_clock),
            Err(link_drop::NO_CLOCK)
        );
        assert!(services::take_newest(&sub).is_none());
    }

    #[test]
    fn a_source_at_the_capped_rate_is_not_delayed_more_and_more() {
        let node = services::node_in("gw-rate-lag", Some("gwtest")).unwrap();
        let robot = format!("gwl{}", std::process::id());
        let p = services::publisher::<SonarTopic>(&node, &robot).unwrap();
        let mut lane = outbound("base/sonar", &node, &robot, Some(15.0))
            .unwrap()
            .unwrap();
        let (mut buf, mut counters) = (Vec::new(), Counters::default());
        let period = 1_000_000_000 / 15;
        let mut sent_at = Vec::new();
        for k in 0..30u64 {
            // A 15 Hz source, each frame 0.3 ms early or late; polled every 0.1 ms.
            let at = k * period + if k % 2 == 0 { 300_000 } else { 0 };
            services::publish(&p, SonarRing::default()).unwrap();
            let mut now = at;
            loop {
                let mut ctx = OutCtx {
                    now_ns: now,
                    skew_ns: 0,
                    buf: &mut buf,
                    counters: &mut counters,
                };
                let mut put = |_: &[u8]| true;
                if lane.poll(&mut ctx, &mut put) == 1 {
                    break;
                }
                now += 100_000;
                assert!(now - at < period, "frame {k} waited a whole period");
            }
            sent_at.push(now - at);
        }
        // Each waits at most the jitter (0.3 ms) and one poll step, never a lag that grows
        // frame by frame.
        assert!(sent_at.iter().all(|w| *w <= 400_000), "{sent_at:?}");
    }

    #[test]
    fn a_rate_capped_lane_sends_the_newest_frame_only() {
        let node = services::node_in("gw-rate-test", Some("gwtest")).unwrap();
        let robot = format!("gwr{}", std::process::id());
        let p = services::publisher::<SonarTopic>(&node, &robot).unwrap();
        let mut lane = outbound("base/sonar", &node, &robot, Some(10.0))
            .unwrap()
            .unwrap();
        let mut buf = Vec::new();
        let mut counters = Counters::default();
        let mut sent: Vec<u64> = Vec::new();
        let mut put = |b: &[u8]| {
            let e = envelope::decode(b).unwrap();
            let f: SonarRing = from_bytes(e.payload).unwrap();
            sent.push(f.header.seq);
            true
        };
        let mut seq = 0;
        for step in 0..20u64 {
            // Frames at 40 Hz (two every 50 ms step), polled every 50 ms: 10 Hz out.
            for _ in 0..2 {
                seq += 1;
                let f = SonarRing {
                    header: Header::new(4, seq, step),
                    ..SonarRing::default()
                };
                services::publish(&p, f).unwrap();
            }
            let mut ctx = OutCtx {
                now_ns: step * 50 * MS,
                skew_ns: 0,
                buf: &mut buf,
                counters: &mut counters,
            };
            lane.poll(&mut ctx, &mut put);
        }
        // 1 s at 10 Hz: 10 frames, each the newest one when it went.
        assert_eq!(sent.len(), 10, "{sent:?}");
        assert_eq!(sent[0], 2);
        assert!(sent.windows(2).all(|w| w[1] == w[0] + 4), "{sent:?}");
        // 40 frames: 10 sent, the newest one still waiting, 29 replaced by newer ones.
        assert_eq!(counters.dropped[link_drop::RATE], 29);
        assert_eq!(counters.out, 10);
    }
}
