//! Every iceoryx2 service of the controller, named in one place, and typed ports on them.
//!
//! Names follow `robuter/<robot>/<part>/<topic>`; the robot id (from the knowledge base)
//! keeps several robots, and parallel tests, apart. Each topic fixes its frame type and its
//! queue settings, so every process opens the service with the same parameters.
//!
//! Port capacities are a promise about every process that will ever open a service
//! ([`Ports`]): the command and request services allow as many publishers as the knowledge
//! base's `[services]` says command sources may exist at once, and the others as many
//! subscribers; a process sets them from its knowledge base with [`use_limits`] before it
//! opens anything (the compiled-in knowledge base's values otherwise).

use crate::config::{KnowledgeBase, ServiceLimits};
use crate::frames::{
    AgentStatus, ArmCommand, ArmState, BaseCommand, BaseState, LaserScan, LinkStatus, PlantTruth,
    Report, Request, SimCanFrame, SonarRing, TestImage,
};
use crate::frames::{CameraFrame, LocatedObjects, Mission, MissionProgress, PlanRound, SaCommand};
use core::fmt::Debug;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use thiserror::Error;

/// The iceoryx2 service flavour every process uses (inter-process, shared memory).
pub type Ipc = ipc::Service;
/// A publisher of frames of type `T`, with the notifier that wakes the topic's waiting
/// readers after each [`publish`] (topics with [`Topic::NOTIFY`]; none otherwise). It
/// derefs to iceoryx2's publisher.
pub struct Pub<T: Debug + ZeroCopySend + 'static> {
    port: Publisher<Ipc, T, ()>,
    notifier: Option<Notifier<Ipc>>,
}

impl<T: Debug + ZeroCopySend + 'static> core::ops::Deref for Pub<T> {
    type Target = Publisher<Ipc, T, ()>;

    fn deref(&self) -> &Self::Target {
        &self.port
    }
}

impl<T: Debug + ZeroCopySend + 'static> Pub<T> {
    /// Wraps a bare iceoryx2 publisher (no notifier): for tools that open services
    /// themselves.
    pub fn bare(port: Publisher<Ipc, T, ()>) -> Self {
        Self {
            port,
            notifier: None,
        }
    }

    /// Opens the notifier of topic `U` (this publisher's topic) if it notifies and has
    /// none yet; a notifier that cannot be opened is left out (readers then see the
    /// sample at their next poll).
    pub fn open_notifier<U: Topic<Frame = T>>(&mut self, node: &Node<Ipc>, robot: &str) {
        if U::NOTIFY && self.notifier.is_none() {
            self.notifier = open_event::<U>(node, robot)
                .ok()
                .and_then(|e| e.notifier_builder().create().ok());
        }
    }

    /// Wakes the topic's waiting readers, if this publisher has a notifier (a
    /// non-blocking send to each; a reader that is gone is skipped).
    pub fn notify(&self) {
        if let Some(n) = &self.notifier {
            let _ = n.notify();
        }
    }
}
/// A subscriber to frames of type `T`.
pub type Sub<T> = Subscriber<Ipc, T, ()>;

/// Why a node or a port could not be opened.
#[derive(Debug, Error)]
#[error("{what} `{service}`: {reason}")]
pub struct ServiceError {
    /// What was being opened (node, service, publisher, subscriber).
    pub what: &'static str,
    /// The service or node name.
    pub service: String,
    /// iceoryx2's explanation.
    pub reason: String,
}

fn err(what: &'static str, service: &str, reason: impl Debug) -> ServiceError {
    ServiceError {
        what,
        service: service.to_owned(),
        reason: format!("{reason:?}"),
    }
}

/// A [`ServiceError`] with our own explanation.
fn err_text(what: &'static str, service: &str, reason: String) -> ServiceError {
    ServiceError {
        what,
        service: service.to_owned(),
        reason,
    }
}

/// How many ports of one kind a service allows at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ports {
    /// A number fixed by the topic (large frames, the CAN bus, state with one producer).
    Fixed(usize),
    /// Every command source at once: [`ServiceLimits::command_publishers`].
    CommandSources,
    /// Every reader at once: [`ServiceLimits::subscribers`].
    Readers,
    /// Every reader of camera images: [`ServiceLimits::image_subscribers`].
    ImageReaders,
}

impl Ports {
    /// The number under `limits`.
    pub fn count(self, limits: &ServiceLimits) -> usize {
        match self {
            Self::Fixed(n) => n,
            Self::CommandSources => limits.command_publishers,
            Self::Readers => limits.subscribers,
            Self::ImageReaders => limits.image_subscribers,
        }
    }
}

static LIMITS: std::sync::OnceLock<ServiceLimits> = std::sync::OnceLock::new();

/// Sets this process's service capacities from its knowledge base, before the first port
/// opens. A second call with other values fails (a process must not open services with
/// two different capacities).
pub fn use_limits(limits: ServiceLimits) -> Result<(), ServiceError> {
    let set = *LIMITS.get_or_init(|| limits);
    if set == limits {
        Ok(())
    } else {
        Err(err_text(
            "service limits",
            "[services]",
            format!("already {set:?} in this process, not {limits:?}"),
        ))
    }
}

/// This process's service capacities: [`use_limits`]'s, else the compiled-in knowledge
/// base's.
pub fn limits() -> ServiceLimits {
    *LIMITS.get_or_init(|| KnowledgeBase::embedded().services)
}

/// A pub-sub topic: its path under the robot, frame type and queue settings.
pub trait Topic {
    /// The frame carried.
    type Frame: Debug + ZeroCopySend + Copy + 'static;
    /// Path below `robuter/<robot>/`.
    const PATH: &'static str;
    /// Samples a late subscriber receives on connect.
    const HISTORY: usize = 1;
    /// Samples a subscriber buffers before the oldest is overwritten.
    const BUFFER: usize = 4;
    /// Samples a reader that keeps every frame (the recorder) buffers. [`Topic::BUFFER`]
    /// for most topics (at their rates, tens of milliseconds or more); the loops' states and
    /// the plant's truth buffer [`DEEP_BUFFER`] (320 ms of the 200 Hz base, 128 ms of the
    /// 500 Hz arm): the recorder runs below the piloting agents, whose planning and vision
    /// steps can hold a core for longer than a 4-sample queue of OLARA's state lasts
    /// (8 ms). Each buffered sample costs shared memory on every publisher, per subscriber
    /// the service allows, and a loop maps a new publisher's memory in its cycle: commands,
    /// whose publishers come and go, keep their small queues.
    const DEEP_BUFFER: usize = Self::BUFFER;
    /// Publishers allowed at once (state: its layer, a gateway, a test or a replay).
    const PUBLISHERS: Ports = Ports::Fixed(4);
    /// Subscribers allowed at once.
    const SUBSCRIBERS: Ports = Ports::Readers;
    /// Publishers wake waiting readers after each send, through an iceoryx2 event service
    /// of the same name ([`listener`]): the topics the command sources publish (commands,
    /// requests, missions, the SA's commands), rare and urgent, which the gateway waits on
    /// rather than polls. The loops' cyclic topics never notify (no syscall in a cycle).
    const NOTIFY: bool = matches!(Self::PUBLISHERS, Ports::CommandSources);
}

/// Listeners allowed at once on a topic's event service (the gateways of the robot's sites
/// and a spare: nothing else waits on commands).
pub const EVENT_LISTENERS: usize = 4;

/// [`Topic::DEEP_BUFFER`] of the topics sent every cycle of a loop.
pub const DEEP_BUFFER: usize = 64;

macro_rules! topic {
    ($(#[$doc:meta])* $name:ident, $frame:ty, $path:literal
     $(, $k:ident = $v:expr)* $(; $pk:ident = $pv:expr)*) => {
        $(#[$doc])*
        pub struct $name;
        impl Topic for $name {
            type Frame = $frame;
            const PATH: &'static str = $path;
            $(const $k: usize = $v;)*
            $(const $pk: Ports = $pv;)*
        }
    };
}

topic!(/// OLMRA → all: base state, every cycle.
    BaseStateTopic, BaseState, "base/state", DEEP_BUFFER = DEEP_BUFFER);
topic!(/// Piloting, console → OLMRA: base commands (newest wins).
    BaseCommandTopic, BaseCommand, "base/command", HISTORY = 0, BUFFER = 8; PUBLISHERS = Ports::CommandSources);
topic!(/// OLARA → all: arm state, every cycle.
    ArmStateTopic, ArmState, "arm/state", DEEP_BUFFER = DEEP_BUFFER);
topic!(/// Piloting, console → OLARA: arm commands (newest wins).
    ArmCommandTopic, ArmCommand, "arm/command", HISTORY = 0, BUFFER = 8; PUBLISHERS = Ports::CommandSources);
topic!(/// Laser (sim plant or LMS driver) → OLMRA and piloting: front laser scans.
    LaserTopic, LaserScan, "base/laser");
topic!(/// OLMRA → piloting: sonar ring decoded from CAN.
    SonarTopic, SonarRing, "base/sonar");
topic!(/// OLMRA → all: health and loop statistics, about 1 Hz.
    BaseStatusTopic, AgentStatus, "base/status");
topic!(/// OLMRA's planner → recorder, tools: one frame per planning round (see
    /// [`PlanRound`]); a replay of a recorded navigation plans when these say.
    BasePlanTopic, PlanRound, "base/plan", HISTORY = 0, BUFFER = 16);
topic!(/// OLARA → all: health and loop statistics, about 1 Hz.
    ArmStatusTopic, AgentStatus, "arm/status");
topic!(/// OLMRA → piloting: the report that ends each base target (by `request_id`).
    BaseReportTopic, Report, "base/report", HISTORY = 0, BUFFER = 16);
topic!(/// OLARA → piloting: the report that ends each arm target (by `request_id`).
    ArmReportTopic, Report, "arm/report", HISTORY = 0, BUFFER = 16);
topic!(/// SA, console → PLARA: Move Gripper, joints, gripper requests.
    PlaraRequestTopic, Request, "plara/request", HISTORY = 0, BUFFER = 16; PUBLISHERS = Ports::CommandSources);
topic!(/// PLARA → requesters: one report per request (by `request_id`).
    PlaraReportTopic, Report, "plara/report", HISTORY = 0, BUFFER = 16);
topic!(/// PLARA, SA, console → PLMRA: base placement and base moves.
    PlmraRequestTopic, Request, "plmra/request", HISTORY = 0, BUFFER = 16; PUBLISHERS = Ports::CommandSources);
topic!(/// PLMRA → requesters: one report per request (by `request_id`).
    PlmraReportTopic, Report, "plmra/report", HISTORY = 0, BUFFER = 16);
topic!(/// PLARA → all: health, about 1 Hz (its presence tells requesters it runs).
    PlaraStatusTopic, AgentStatus, "plara/status");
topic!(/// PLMRA → all: health, about 1 Hz (its presence tells requesters it runs).
    PlmraStatusTopic, AgentStatus, "plmra/status");
topic!(/// Sim plant → tests and console: ground truth.
    PlantTruthTopic, PlantTruth, "plant/truth", DEEP_BUFFER = DEEP_BUFFER);
topic!(/// Gateway → its own site: the off-board link's state, clock offset, delay, drops.
    LinkStatusTopic, LinkStatus, "link/status");
topic!(/// Tests and benches: camera-sized frames (the camera service is issue 11). A small
    /// queue and few ports: each sample is 300 KB of shared memory.
    TestImageTopic, TestImage, "test/image", HISTORY = 0, BUFFER = 2; PUBLISHERS = Ports::Fixed(2); SUBSCRIBERS = Ports::Fixed(4));
topic!(/// The simulated CAN bus `can0`: every node publishes and subscribes (a broadcast bus).
    SimCanTopic, SimCanFrame, "can/can0", HISTORY = 0, BUFFER = 512; PUBLISHERS = Ports::Fixed(8); SUBSCRIBERS = Ports::Fixed(8));

topic!(/// Camera (sim plant or acquisition card) → PLARA, console: eye-in-hand images, the
    /// newest wins. 307 kB samples: few publishers and buffered samples, and the
    /// subscribers `services.image_subscribers` allows.
    CameraTopic, CameraFrame, "camera/image", HISTORY = 1, BUFFER = 2; PUBLISHERS = Ports::Fixed(2); SUBSCRIBERS = Ports::ImageReaders);

topic!(/// PLARA → requesters: the objects of each LOCATE request (by `request_id`).
    LocatedObjectsTopic, LocatedObjects, "plara/objects", HISTORY = 1, BUFFER = 8);

topic!(/// Console → SA: missions (one final progress per mission id).
    MissionTopic, Mission, "sa/mission", HISTORY = 0, BUFFER = 4; PUBLISHERS = Ports::CommandSources);

topic!(/// SA → consoles: mission progress and the SA's control mode (the newest wins).
    MissionProgressTopic, MissionProgress, "sa/progress", HISTORY = 1, BUFFER = 16);

topic!(/// Console → SA: mode switches, take-over and hand-back, abort.
    SaCommandTopic, SaCommand, "sa/command", HISTORY = 0, BUFFER = 8; PUBLISHERS = Ports::CommandSources);

topic!(/// SA → all: its health, about 10 Hz (its presence tells consoles it runs).
    SaStatusTopic, AgentStatus, "sa/status");

topic!(/// Web console's bridge → launcher: its heartbeat, about 10 Hz.
    WebStatusTopic, AgentStatus, "web/status");

/// The full service name of a topic for a robot: `robuter/<robot>/<path>`.
pub fn service_name<T: Topic>(robot: &str) -> String {
    format!("robuter/{robot}/{}", T::PATH)
}

/// Sets iceoryx2's own logging to errors only, unless `IOX2_LOG_LEVEL` says otherwise (it
/// warns at every start that no config file was loaded, which is how we run it).
pub fn quiet_iceoryx2() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// The environment variable naming the iceoryx2 domain (site) a process runs in. Unset or
/// empty: the default domain. Two sites on one machine (`onboard`, `offboard`) set it to
/// different names, so their processes cannot see each other's services and the gateway
/// pair is their only link (DESIGN "Two sites").
pub const SITE_ENV: &str = "ROBUTER_SITE";

/// The domain named by [`SITE_ENV`], if set and not empty.
pub fn site_from_env() -> Option<String> {
    std::env::var(SITE_ENV).ok().filter(|s| !s.is_empty())
}

/// The iceoryx2 config of a domain: the default config with the file prefix
/// `iox2_<domain>_` (iceoryx2's `domains` example). Domain names are `[A-Za-z0-9_-]`, at
/// most 32 characters.
pub fn domain_config(domain: &str) -> Result<iceoryx2::config::Config, ServiceError> {
    let ok = !domain.is_empty()
        && domain.len() <= 32
        && domain
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if !ok {
        return Err(err(
            "domain",
            domain,
            "a domain name is 1 to 32 characters of A-Z, a-z, 0-9, `_` and `-`",
        ));
    }
    let mut config = iceoryx2::config::Config::global_config().clone();
    config.global.prefix = FileName::new(format!("iox2_{domain}_").as_bytes())
        .map_err(|e| err("domain", domain, e))?;
    Ok(config)
}

/// Creates an iceoryx2 node in the domain named by [`SITE_ENV`] (the default domain when
/// unset); dead nodes of earlier runs are cleaned up on the way.
pub fn node(name: &str) -> Result<Node<Ipc>, ServiceError> {
    node_in(name, site_from_env().as_deref())
}

/// Creates an iceoryx2 node in the domain named by [`SITE_ENV`] without sweeping dead
/// nodes first: for a tool whose start-up is on a deadline (`robot estop`).
pub fn node_without_cleanup(name: &str) -> Result<Node<Ipc>, ServiceError> {
    build_node(name, site_from_env().as_deref())
}

/// Creates an iceoryx2 node in the given domain (`None`: the default domain).
pub fn node_in(name: &str, domain: Option<&str>) -> Result<Node<Ipc>, ServiceError> {
    let node = build_node(name, domain)?;
    let _ = node.try_cleanup_dead_nodes();
    Ok(node)
}

fn build_node(name: &str, domain: Option<&str>) -> Result<Node<Ipc>, ServiceError> {
    static QUIET: std::sync::Once = std::sync::Once::new();
    QUIET.call_once(quiet_iceoryx2);
    let node_name: NodeName = name.try_into().map_err(|e| err("node", name, e))?;
    let mut builder = NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled);
    if let Some(d) = domain {
        builder = builder.config(&domain_config(d)?);
    }
    builder.create::<Ipc>().map_err(|e| err("node", name, e))
}

fn open_service<T: Topic>(
    node: &Node<Ipc>,
    robot: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T::Frame, ()>,
    ServiceError,
> {
    let (name, sname) = names::<T>(robot, "service")?;
    node.service_builder(&sname)
        .publish_subscribe::<T::Frame>()
        .history_size(T::HISTORY)
        .subscriber_max_buffer_size(T::DEEP_BUFFER.max(T::BUFFER).max(T::HISTORY))
        .max_publishers(T::PUBLISHERS.count(&limits()))
        .max_subscribers(T::SUBSCRIBERS.count(&limits()))
        .open_or_create()
        .map_err(|e| err("service", &name, e))
}

/// The topic's service name for `robot`, as text and as iceoryx2's name (`what` names the
/// service in the error).
fn names<T: Topic>(robot: &str, what: &'static str) -> Result<(String, ServiceName), ServiceError> {
    let name = service_name::<T>(robot);
    let sname = name.as_str().try_into().map_err(|e| err(what, &name, e))?;
    Ok((name, sname))
}

fn open_event<T: Topic>(
    node: &Node<Ipc>,
    robot: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, ServiceError> {
    let (name, sname) = names::<T>(robot, "event service")?;
    node.service_builder(&sname)
        .event()
        .max_notifiers(T::PUBLISHERS.count(&limits()))
        .max_listeners(EVENT_LISTENERS)
        .open_or_create()
        .map_err(|e| err("event service", &name, e))
}

/// Opens (or creates) the topic's service and a publisher on it; on a [`Topic::NOTIFY`]
/// topic also a notifier on its event service. A notifier that cannot be had (the event
/// service full, or opened with other settings by an older build) leaves the publisher
/// without one: its frames still flow, and a waiting reader finds them at its next look.
pub fn publisher<T: Topic>(node: &Node<Ipc>, robot: &str) -> Result<Pub<T::Frame>, ServiceError> {
    let mut p = publisher_first::<T>(node, robot)?;
    p.open_notifier::<T>(node, robot);
    Ok(p)
}

/// [`publisher`] without its notifier yet, for a sender whose first sample must go out
/// before anything else opens (the stop tools); [`Pub::open_notifier`] adds it after.
pub fn publisher_first<T: Topic>(
    node: &Node<Ipc>,
    robot: &str,
) -> Result<Pub<T::Frame>, ServiceError> {
    let svc = open_service::<T>(node, robot)?;
    let port = svc.publisher_builder().create().map_err(|e| {
        let name = service_name::<T>(robot);
        let n = svc.static_config().max_publishers();
        err_text(
            "publisher",
            &name,
            format!("{e:?} (the service allows {n} publishers at once: knowledge base [services])"),
        )
    })?;
    Ok(Pub::bare(port))
}

/// A listener on the topic's event service: woken by every [`publish`] on a
/// [`Topic::NOTIFY`] topic (attach it to a `WaitSet`, then read the subscriber).
pub fn listener<T: Topic>(node: &Node<Ipc>, robot: &str) -> Result<Listener<Ipc>, ServiceError> {
    open_event::<T>(node, robot)?
        .listener_builder()
        .create()
        .map_err(|e| {
            err_text(
                "listener",
                &service_name::<T>(robot),
                format!("{e:?} (the event service allows {EVENT_LISTENERS} listeners at once)"),
            )
        })
}

/// [`listener`] for a topic, as a plain function a thread can be handed.
pub type ListenerFn = fn(&Node<Ipc>, &str) -> Result<Listener<Ipc>, ServiceError>;

/// Opens (or creates) the topic's service and a subscriber on it that buffers
/// [`Topic::BUFFER`] samples (the newest-wins readers: a deeper queue only serves them old
/// frames).
pub fn subscriber<T: Topic>(node: &Node<Ipc>, robot: &str) -> Result<Sub<T::Frame>, ServiceError> {
    subscriber_buffered::<T>(node, robot, T::BUFFER.max(T::HISTORY))
}

/// Opens (or creates) the topic's service and a subscriber that buffers
/// [`Topic::DEEP_BUFFER`] samples: for readers that keep every frame (the recorder).
pub fn deep_subscriber<T: Topic>(
    node: &Node<Ipc>,
    robot: &str,
) -> Result<Sub<T::Frame>, ServiceError> {
    subscriber_buffered::<T>(node, robot, T::DEEP_BUFFER.max(T::BUFFER).max(T::HISTORY))
}

fn subscriber_buffered<T: Topic>(
    node: &Node<Ipc>,
    robot: &str,
    buffer: usize,
) -> Result<Sub<T::Frame>, ServiceError> {
    let svc = open_service::<T>(node, robot)?;
    svc.subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(|e| {
            let name = service_name::<T>(robot);
            let n = svc.static_config().max_subscribers();
            err_text(
                "subscriber",
                &name,
                format!(
                    "{e:?} (the service allows {n} subscribers at once: knowledge base [services])"
                ),
            )
        })
}

/// Publishes one frame by copying it into a loaned sample; failures are returned, not logged.
pub fn publish<T: Debug + ZeroCopySend + Copy + 'static>(
    publisher: &Pub<T>,
    frame: T,
) -> Result<(), iceoryx2::port::LoanError> {
    let sample = publisher.loan_uninit()?;
    let sample = sample.write_payload(frame);
    // A send error only means no subscriber took it; the RT loop never waits for one.
    let _ = sample.send();
    publisher.notify();
    Ok(())
}

/// Takes the newest frame waiting on a subscriber (older ones are dropped), if any.
pub fn take_newest<T: Debug + ZeroCopySend + Copy + 'static>(subscriber: &Sub<T>) -> Option<T> {
    let mut newest = None;
    while let Ok(Some(sample)) = subscriber.receive() {
        newest = Some(*sample.payload());
    }
    newest
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_domains_do_not_see_each_other() {
        let robot = format!("dom{}", std::process::id());
        let a = node_in("dom-a", Some("testsite_a")).unwrap();
        let a2 = node_in("dom-a2", Some("testsite_a")).unwrap();
        let b = node_in("dom-b", Some("testsite_b")).unwrap();
        let p = publisher::<BaseStateTopic>(&a, &robot).unwrap();
        let same = subscriber::<BaseStateTopic>(&a2, &robot).unwrap();
        let other = subscriber::<BaseStateTopic>(&b, &robot).unwrap();
        let mut f = BaseState::default();
        f.header.seq = 42;
        publish(&p, f).unwrap();
        assert_eq!(take_newest(&same).map(|f| f.header.seq), Some(42));
        assert_eq!(take_newest(&other), None, "domain b saw domain a's frame");
    }

    #[test]
    fn bad_domain_names_are_refused() {
        assert!(domain_config("a/b").is_err());
        assert!(domain_config("").is_err());
        assert!(domain_config(&"x".repeat(33)).is_err());
        assert!(domain_config("onboard-1").is_ok());
    }
}
