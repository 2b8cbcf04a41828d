//! The operator console's shell commands: send a target or a stop to the operative layers
//! over iceoryx2 and follow the published state until the target is reached.
//!
//! This is the paper's Human/Robot interface (§6.6) reduced to a command line: the base
//! panel takes Target(X, Y, θ), the arm panel joint targets Q1..Q6, plus stop, emergency
//! stop, reset and the gripper.

use anyhow::{Context, Result, bail};
use rt_core::cycle::now_ns;
use rt_core::frames::{
    AgentStatus, ArmCommand, ArmState, BaseCommand, BaseState, Header, PlantTruth, Report, Request,
    agent, status,
};
use rt_core::odometry::Pose2;
use rt_core::requests::{ArmCmdKind, BaseCmdKind, PlanState};
use rt_core::requests::{
    Detail, Lease, LeasedCommand, Mode, Outcome, REPORT_GRACE_NS, TARGET_RENEW_NS, report_from,
};
use rt_core::services::{
    self, ArmCommandTopic, ArmReportTopic, ArmStateTopic, ArmStatusTopic, BaseCommandTopic,
    BaseReportTopic, BaseStateTopic, BaseStatusTopic, Ipc, PlantTruthTopic, PlaraReportTopic,
    PlaraRequestTopic, PlaraStatusTopic, PlmraReportTopic, PlmraRequestTopic, PlmraStatusTopic,
    Pub, Sub,
};
use std::time::{Duration, Instant};

/// How a request the console followed ended (the whole report is in
/// [`Console::last_report`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Followed {
    /// The layer reports the target reached (outcome DONE).
    Reached,
    /// The layer ended it before the target: refused, stopped, blocked, aborted.
    Stopped,
    /// The deadline passed first (the layer stopped), or no report came at all.
    Timeout,
}

/// The console renews a running target this often.
pub const RENEW_PERIOD: Duration = Duration::from_nanos(TARGET_RENEW_NS);

/// After the deadline, the console waits this long for the layer's TIMEOUT report.
pub const REPORT_GRACE: Duration = Duration::from_nanos(REPORT_GRACE_NS);

/// A piloting agent the console sends requests to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Piloting {
    /// PLARA: gripper, joint and gripper requests.
    Plara,
    /// PLMRA: base placement and base moves.
    Plmra,
}

/// The report and status ports of one piloting agent.
struct PilotingPorts {
    report: Sub<Report>,
    status: Sub<AgentStatus>,
}

/// The ports a commanding console publishes on (one slot of each command and request
/// service's `[services]` capacity); a watching console has none.
struct CommandPorts {
    base: Pub<BaseCommand>,
    arm: Pub<ArmCommand>,
    plara: Pub<Request>,
    plmra: Pub<Request>,
}

/// A console's first sequence number: the time it opened (ns). Every console process
/// sends as `agent::CONSOLE`, and a layer refuses a sequence number equal to the last one
/// it took from that sender, so two tools run one after the other must not both start
/// at 1.
fn first_seq() -> u64 {
    now_ns()
}

/// What a watching console says when asked to command.
const WATCHING: &str = "this console was opened to watch (Console::watch): it sends no commands";

/// Ports of the console on one robot's services.
pub struct Console {
    _node: iceoryx2::node::Node<Ipc>,
    commands: Option<CommandPorts>,
    base_state: Sub<BaseState>,
    arm_state: Sub<ArmState>,
    base_status: Sub<AgentStatus>,
    arm_status: Sub<AgentStatus>,
    truth: Sub<PlantTruth>,
    base_report: Sub<Report>,
    arm_report: Sub<Report>,
    plara: PilotingPorts,
    plmra: PilotingPorts,
    seq: u64,
    /// The report that ended the last followed request.
    pub last_report: Option<Report>,
    /// Newest base state seen.
    pub last_base: Option<BaseState>,
    /// Newest arm state seen.
    pub last_arm: Option<ArmState>,
    /// Newest OLMRA status seen.
    pub last_base_status: Option<AgentStatus>,
    /// Newest OLARA status seen.
    pub last_arm_status: Option<AgentStatus>,
    /// Newest plant ground truth seen (simulation only).
    pub last_truth: Option<PlantTruth>,
}

impl Console {
    /// Opens the console's ports on `robot`'s services, commands included.
    pub fn open(robot: &str) -> Result<Self> {
        Self::open_as(robot, true)
    }

    /// Opens a console that only watches: it takes no publisher slot of any command or
    /// request service (`robot status`, the launcher's status lines).
    pub fn watch(robot: &str) -> Result<Self> {
        Self::open_as(robot, false)
    }

    fn open_as(robot: &str, commanding: bool) -> Result<Self> {
        let node = services::node(&format!("console-{}", std::process::id()))?;
        let commands = if commanding {
            Some(CommandPorts {
                base: services::publisher::<BaseCommandTopic>(&node, robot)?,
                arm: services::publisher::<ArmCommandTopic>(&node, robot)?,
                plara: services::publisher::<PlaraRequestTopic>(&node, robot)?,
                plmra: services::publisher::<PlmraRequestTopic>(&node, robot)?,
            })
        } else {
            None
        };
        Ok(Self {
            commands,
            base_state: services::subscriber::<BaseStateTopic>(&node, robot)?,
            arm_state: services::subscriber::<ArmStateTopic>(&node, robot)?,
            base_status: services::subscriber::<BaseStatusTopic>(&node, robot)?,
            arm_status: services::subscriber::<ArmStatusTopic>(&node, robot)?,
            truth: services::subscriber::<PlantTruthTopic>(&node, robot)?,
            base_report: services::subscriber::<BaseReportTopic>(&node, robot)?,
            arm_report: services::subscriber::<ArmReportTopic>(&node, robot)?,
            plara: PilotingPorts {
                report: services::subscriber::<PlaraReportTopic>(&node, robot)?,
                status: services::subscriber::<PlaraStatusTopic>(&node, robot)?,
            },
            plmra: PilotingPorts {
                report: services::subscriber::<PlmraReportTopic>(&node, robot)?,
                status: services::subscriber::<PlmraStatusTopic>(&node, robot)?,
            },
            _node: node,
            seq: first_seq(),
            last_report: None,
            last_base: None,
            last_arm: None,
            last_base_status: None,
            last_arm_status: None,
            last_truth: None,
        })
    }

    /// Takes the newest of every subscribed frame.
    pub fn poll(&mut self) {
        if let Some(s) = services::take_newest(&self.base_state) {
            self.last_base = Some(s);
        }
        if let Some(s) = services::take_newest(&self.arm_state) {
            self.last_arm = Some(s);
        }
        if let Some(s) = services::take_newest(&self.base_status) {
            self.last_base_status = Some(s);
        }
        if let Some(s) = services::take_newest(&self.arm_status) {
            self.last_arm_status = Some(s);
        }
        if let Some(s) = services::take_newest(&self.truth) {
            self.last_truth = Some(s);
        }
    }

    fn cmd(&self) -> Result<&CommandPorts> {
        self.commands.as_ref().context(WATCHING)
    }

    fn header(&mut self) -> Header {
        self.seq += 1;
        Header::new(agent::CONSOLE, self.seq, now_ns())
    }

    /// A request id unique enough for one robot: process id and time.
    fn request_id(&self) -> u64 {
        (u64::from(std::process::id()) << 40) ^ (now_ns() & ((1 << 40) - 1)) ^ self.seq
    }

    /// Sends one base command of `kind` (other fields zero).
    pub fn send_base(&mut self, kind: u32) -> Result<()> {
        let cmd = BaseCommand {
            header: self.header(),
            kind,
            ..Default::default()
        };
        services::publish(&self.cmd()?.base, cmd).context("publishing a base command")
    }

    /// Sends one arm command of `kind` (other fields zero).
    pub fn send_arm(&mut self, kind: u32) -> Result<()> {
        let cmd = ArmCommand {
            header: self.header(),
            kind,
            ..Default::default()
        };
        services::publish(&self.cmd()?.arm, cmd).context("publishing an arm command")
    }

    /// Sends a base velocity command (direct mode).
    pub fn send_base_velocity(&mut self, v: f64, omega: f64) -> Result<()> {
        let cmd = BaseCommand {
            header: self.header(),
            kind: BaseCmdKind::Velocity.code(),
            v,
            omega,
            ..Default::default()
        };
        services::publish(&self.cmd()?.base, cmd).context("publishing a base command")
    }

    /// Sends a body velocity in shared mode: OLMRA's obstacle avoidance slows and steers
    /// it and never drives into an obstacle.
    pub fn send_base_shared(&mut self, v: f64, omega: f64) -> Result<()> {
        let cmd = BaseCommand {
            header: self.header(),
            kind: BaseCmdKind::Shared.code(),
            v,
            omega,
            ..Default::default()
        };
        services::publish(&self.cmd()?.base, cmd).context("publishing a base command")
    }

    /// Sends joint velocities (direct mode).
    pub fn send_arm_velocity(&mut self, qd: [f64; 6]) -> Result<()> {
        let cmd = ArmCommand {
            header: self.header(),
            kind: ArmCmdKind::Velocity.code(),
            qd,
            ..Default::default()
        };
        services::publish(&self.cmd()?.arm, cmd).context("publishing an arm command")
    }

    /// A joint target (rad) at velocities `v_max` (0 = configured) with a fresh request id
    /// and a deadline `timeout` from now, held as a [`Lease`] that the caller renews with
    /// [`Console::renew_arm`] (the web console's sliders: it never blocks).
    pub fn arm_target(
        &mut self,
        q: [f64; 6],
        v_max: [f64; 6],
        timeout: Duration,
    ) -> Lease<ArmCommand> {
        Lease::new(ArmCommand {
            kind: ArmCmdKind::Target.code(),
            q,
            v_max,
            request_id: self.request_id(),
            deadline_ns: now_ns().saturating_add(timeout.as_nanos() as u64),
            ..Default::default()
        })
    }

    /// Sends a held arm target when it is due (first send, then every [`RENEW_PERIOD`]).
    pub fn renew_arm(&mut self, lease: &mut Lease<ArmCommand>) {
        let mut seq = self.seq;
        if let Some(c) = &self.commands {
            lease.renew(now_ns(), agent::CONSOLE, &mut seq, &c.arm);
        }
        self.seq = seq;
    }

    /// A base target in R_A with a fresh request id and a deadline `timeout` from now,
    /// held as a [`Lease`] the caller renews with [`Console::renew_base`].
    pub fn base_target(&mut self, target: Pose2, timeout: Duration) -> Lease<BaseCommand> {
        Lease::new(BaseCommand {
            kind: BaseCmdKind::Target.code(),
            target: [target.x, target.y, target.theta],
            request_id: self.request_id(),
            deadline_ns: now_ns().saturating_add(timeout.as_nanos() as u64),
            ..Default::default()
        })
    }

    /// Sends a held base target when it is due.
    pub fn renew_base(&mut self, lease: &mut Lease<BaseCommand>) {
        let mut seq = self.seq;
        if let Some(c) = &self.commands {
            lease.renew(now_ns(), agent::CONSOLE, &mut seq, &c.base);
        }
        self.seq = seq;
    }

    /// The report of the console's request `id` from OLMRA (`base`) or OLARA, if it
    /// came (other reports waiting are dropped).
    pub fn report_for(&mut self, base: bool, id: u64) -> Option<Report> {
        let reports = if base {
            &self.base_report
        } else {
            &self.arm_report
        };
        report_from(reports, agent::CONSOLE, id)
    }

    /// Waits until OLMRA (`base`) or OLARA publishes a state that shows it ready (20
    /// cycles run, no card silent), or the timeout passes.
    pub fn wait_for_state(&mut self, base: bool, timeout: Duration) -> Result<()> {
        let start = Instant::now();
        loop {
            self.poll();
            // Ready to move: running for a few cycles, every card heard (a target sent
            // before is refused, and a refused request id stays refused).
            let ready = |seq: u64, flags: u32| seq >= 20 && flags & status::CARD_SILENT == 0;
            let seen = if base {
                self.last_base.is_some_and(|s| ready(s.header.seq, s.flags))
            } else {
                self.last_arm.is_some_and(|s| ready(s.header.seq, s.flags))
            };
            if seen {
                return Ok(());
            }
            if start.elapsed() > timeout {
                bail!(
                    "no {} state within {:?}: is `{}` running for this robot?",
                    if base { "base" } else { "arm" },
                    timeout,
                    if base {
                        "operative base"
                    } else {
                        "operative arm"
                    }
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Drives the base to `target` and follows it; `progress` is called about every 0.5 s.
    pub fn drive(
        &mut self,
        target: Pose2,
        timeout: Duration,
        progress: impl FnMut(&BaseState),
    ) -> Result<Followed> {
        self.wait_for_state(true, Duration::from_secs(5))?;
        self.follow(
            timeout,
            |c| c.last_base,
            |c| &c.base_report,
            |request_id, deadline_ns| BaseCommand {
                kind: BaseCmdKind::Target.code(),
                target: [target.x, target.y, target.theta],
                request_id,
                deadline_ns,
                ..Default::default()
            },
            |c| c.cmd().map(|p| &p.base),
            progress,
        )
    }

    /// Moves the arm to joint target `q` (rad) with velocities `v_max` (0 = configured).
    pub fn arm(
        &mut self,
        q: [f64; 6],
        v_max: [f64; 6],
        timeout: Duration,
        progress: impl FnMut(&ArmState),
    ) -> Result<Followed> {
        self.wait_for_state(false, Duration::from_secs(5))?;
        self.follow(
            timeout,
            |c| c.last_arm,
            |c| &c.arm_report,
            |request_id, deadline_ns| ArmCommand {
                kind: ArmCmdKind::Target.code(),
                q,
                v_max,
                request_id,
                deadline_ns,
                ..Default::default()
            },
            |c| c.cmd().map(|p| &p.arm),
            progress,
        )
    }

    /// Sends a request to a piloting agent and waits for its one report. `req` gives the
    /// kind, frame, target, options and speed; the console sets the header, a fresh id and
    /// the deadline, `timeout` from now. The agent must publish its status within 10 s; it is
    /// sent again (same id) every 200 ms until the report arrives (the agent takes each id
    /// once). `progress` is called about every 0.5 s.
    pub fn request(
        &mut self,
        to: Piloting,
        req: Request,
        timeout: Duration,
        mut progress: impl FnMut(&mut Self),
    ) -> Result<Report> {
        let name = match to {
            Piloting::Plara => "PLARA",
            Piloting::Plmra => "PLMRA",
        };
        let start = Instant::now();
        loop {
            let ports = self.piloting(to);
            if services::take_newest(&ports.status).is_some() {
                break;
            }
            if start.elapsed() > Duration::from_secs(10) {
                bail!("{name} publishes no status: is `piloting` running for this robot?");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let id = self.request_id();
        let deadline_ns = now_ns().saturating_add(timeout.as_nanos() as u64);
        let mut req = Request {
            header: self.header(),
            id,
            deadline_ns,
            ..req
        };
        let start = Instant::now();
        let mut last_send: Option<Instant> = None;
        let mut last_print = Instant::now();
        self.last_report = None;
        loop {
            self.poll();
            if last_send.is_none_or(|t| t.elapsed() >= Duration::from_millis(200)) {
                req.header = self.header();
                services::publish(self.request_port(to)?, req)
                    .with_context(|| format!("publishing a request to {name}"))?;
                last_send = Some(Instant::now());
            }
            if let Some(r) = report_from(&self.piloting(to).report, agent::CONSOLE, id) {
                self.poll();
                self.last_report = Some(r);
                return Ok(r);
            }
            if last_print.elapsed() > Duration::from_millis(500) {
                progress(self);
                last_print = Instant::now();
            }
            if start.elapsed() > timeout + 2 * REPORT_GRACE {
                bail!("{name} sent no report for request {id:#x} by its deadline");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// A request to a piloting agent with a fresh id and a deadline `timeout` from now,
    /// not sent: the web console sends it with [`Console::send_request`] until
    /// [`Console::piloting_report`] has its report (it never blocks).
    pub fn new_request(&mut self, req: Request, timeout: Duration) -> Request {
        Request {
            id: self.request_id(),
            deadline_ns: now_ns().saturating_add(timeout.as_nanos() as u64),
            ..req
        }
    }

    /// Sends a request (again) to a piloting agent, stamped now; the agent takes each id
    /// once.
    pub fn send_request(&mut self, to: Piloting, req: &mut Request) -> Result<()> {
        req.header = self.header();
        services::publish(self.request_port(to)?, *req).context("publishing a request")
    }

    /// The report of the console's request `id` from a piloting agent, if it came.
    pub fn piloting_report(&mut self, to: Piloting, id: u64) -> Option<Report> {
        report_from(&self.piloting(to).report, agent::CONSOLE, id)
    }

    fn request_port(&self, to: Piloting) -> Result<&Pub<Request>> {
        let c = self.cmd()?;
        Ok(match to {
            Piloting::Plara => &c.plara,
            Piloting::Plmra => &c.plmra,
        })
    }

    fn piloting(&self, to: Piloting) -> &PilotingPorts {
        match to {
            Piloting::Plara => &self.plara,
            Piloting::Plmra => &self.plmra,
        }
    }

    /// Sends a target with a fresh request id and `timeout` as its deadline, held as a
    /// [`Lease`] (renewed every [`RENEW_PERIOD`]), and follows the layer's state until the
    /// layer's report with that id ends it.
    #[allow(clippy::too_many_arguments)]
    fn follow<S: Copy, C>(
        &mut self,
        timeout: Duration,
        state: impl Fn(&Self) -> Option<S>,
        reports: impl Fn(&Self) -> &Sub<Report>,
        command: impl FnOnce(u64, u64) -> C,
        publisher: impl Fn(&Self) -> Result<&Pub<C>>,
        mut progress: impl FnMut(&S),
    ) -> Result<Followed>
    where
        C: LeasedCommand + core::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static,
    {
        let request_id = self.request_id();
        let deadline_ns = now_ns().saturating_add(timeout.as_nanos() as u64);
        let mut lease = Lease::new(command(request_id, deadline_ns));
        let start = Instant::now();
        let mut last_print = Instant::now();
        self.last_report = None;
        loop {
            self.poll();
            let st = state(self).context("no state received")?;
            if let Some(r) = report_from(reports(self), agent::CONSOLE, request_id) {
                self.poll();
                progress(&state(self).unwrap_or(st));
                self.last_report = Some(r);
                return Ok(match Outcome::try_from(r.outcome) {
                    Ok(Outcome::Done) => Followed::Reached,
                    Ok(Outcome::Timeout) => Followed::Timeout,
                    _ => Followed::Stopped,
                });
            }
            let mut seq = self.seq;
            lease.renew(now_ns(), agent::CONSOLE, &mut seq, publisher(self)?);
            self.seq = seq;
            if last_print.elapsed() > Duration::from_millis(500) {
                progress(&st);
                last_print = Instant::now();
            }
            if start.elapsed() > timeout + REPORT_GRACE {
                return Ok(Followed::Timeout);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// What `robot estop|stop|reset` asks of both operative layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopKind {
    /// ESTOP: latched until RESET.
    Estop,
    /// STOP (not latched).
    Stop,
    /// RESET: releases a latched emergency stop.
    Reset,
}

impl StopKind {
    fn codes(self) -> (u32, u32) {
        match self {
            Self::Estop => (BaseCmdKind::Estop.code(), ArmCmdKind::Estop.code()),
            Self::Stop => (BaseCmdKind::Stop.code(), ArmCmdKind::Stop.code()),
            Self::Reset => (BaseCmdKind::Reset.code(), ArmCmdKind::Reset.code()),
        }
    }

    /// Whether a layer's state (`mode`, `flags`) shows the command taken.
    pub fn seen_in(self, mode: u32, flags: u32) -> bool {
        let latched = flags & status::ESTOP_LATCHED != 0;
        match self {
            Self::Estop => latched,
            Self::Reset => !latched,
            Self::Stop => latched || mode == Mode::Stopped.code() || mode == Mode::Estop.code(),
        }
    }
}

/// The command is sent again this often until both layers show it.
pub const STOP_RESEND: Duration = Duration::from_millis(2);

/// When each layer showed a stop command taken: ns from the caller's start to the
/// stamp of the first state frame that shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StopSeen {
    /// OLMRA.
    pub base_ns: Option<u64>,
    /// OLARA.
    pub arm_ns: Option<u64>,
    /// The first send (ports open, from the caller's start).
    pub first_send_ns: u64,
}

/// The few ports `robot estop|stop|reset` needs (two command publishers, then two state
/// subscribers), opened fast: the stop tool's whole start-up. The publishers open first
/// and the command goes out before the subscribers and the publishers' notifiers (which
/// only wake a gateway's waiting lanes; the layers read their queues every cycle) open.
pub struct StopSender {
    node: iceoryx2::node::Node<Ipc>,
    robot: String,
    base_cmd: Pub<BaseCommand>,
    arm_cmd: Pub<ArmCommand>,
    /// The state subscribers, held open by a long-lived sender (the stop relay); a stop
    /// tool opens them after its first send.
    states: Option<(Sub<BaseState>, Sub<ArmState>)>,
    seq: u64,
}

impl StopSender {
    /// Opens the command ports on `robot`'s services.
    pub fn open(robot: &str) -> Result<Self> {
        // No sweep of dead nodes first: the layers' own processes do that.
        let node = services::node_without_cleanup(&format!("stop-{}", std::process::id()))?;
        Ok(Self {
            base_cmd: services::publisher_first::<BaseCommandTopic>(&node, robot)?,
            arm_cmd: services::publisher_first::<ArmCommandTopic>(&node, robot)?,
            node,
            robot: robot.to_owned(),
            states: None,
            seq: first_seq(),
        })
    }

    /// Opens the command ports and the state subscribers, held for the sender's life (a
    /// long-lived sender such as the stop relay then opens nothing when a stop comes).
    pub fn open_watching(robot: &str) -> Result<Self> {
        let mut s = Self::open(robot)?;
        s.open_notifiers();
        s.states = Some(s.open_states()?);
        Ok(s)
    }

    /// Opens the command publishers' notifiers (a long-lived sender does it at start; a
    /// stop tool after its first send).
    pub fn open_notifiers(&mut self) {
        self.base_cmd
            .open_notifier::<BaseCommandTopic>(&self.node, &self.robot);
        self.arm_cmd
            .open_notifier::<ArmCommandTopic>(&self.node, &self.robot);
    }

    fn open_states(&self) -> Result<(Sub<BaseState>, Sub<ArmState>)> {
        Ok((
            services::subscriber::<BaseStateTopic>(&self.node, &self.robot)?,
            services::subscriber::<ArmStateTopic>(&self.node, &self.robot)?,
        ))
    }

    fn send(&mut self, base: Option<u32>, arm: Option<u32>) -> Result<()> {
        self.seq += 1;
        let header = Header::new(agent::CONSOLE, self.seq, now_ns());
        if let Some(kind) = base {
            let cmd = BaseCommand {
                header,
                kind,
                ..Default::default()
            };
            services::publish(&self.base_cmd, cmd).context("publishing a base command")?;
        }
        if let Some(kind) = arm {
            let cmd = ArmCommand {
                header,
                kind,
                ..Default::default()
            };
            services::publish(&self.arm_cmd, cmd).context("publishing an arm command")?;
        }
        Ok(())
    }

    /// Sends one ESTOP to both layers (the launcher's liveness watch repeats it itself).
    pub fn send_estop(&mut self) -> Result<()> {
        self.send(
            Some(BaseCmdKind::Estop.code()),
            Some(ArmCmdKind::Estop.code()),
        )
    }

    /// Sends `kind` to both layers every [`STOP_RESEND`] (a new publisher's first samples
    /// can go before the layers connect to it) until each layer publishes a state stamped
    /// after the first send that shows it taken, or `timeout` passes; `start_ns` is the
    /// caller's start (CLOCK_MONOTONIC), from which the returned times count.
    pub fn send_until_seen(
        &mut self,
        kind: StopKind,
        start_ns: u64,
        timeout: Duration,
    ) -> Result<StopSeen> {
        self.send_until_seen_then(kind, start_ns, timeout, |_| {})
    }

    /// [`Self::send_until_seen`], calling `sent` with the first send's time (ns from
    /// `start_ns`) right after it went out.
    pub fn send_until_seen_then(
        &mut self,
        kind: StopKind,
        start_ns: u64,
        timeout: Duration,
        sent: impl FnOnce(u64),
    ) -> Result<StopSeen> {
        let (base, arm) = kind.codes();
        let first = now_ns();
        let begun = Instant::now();
        self.send(Some(base), Some(arm))?;
        let seen = StopSeen {
            first_send_ns: first.saturating_sub(start_ns),
            ..StopSeen::default()
        };
        sent(seen.first_send_ns);
        // The resends from here on wake a gateway's lanes too.
        self.open_notifiers();
        let held = self.states.take();
        let keep = held.is_some();
        let states = match held {
            Some(h) => h,
            None => self.open_states()?,
        };
        let r = self.follow_stop(kind, start_ns, timeout, (first, begun), seen, &states);
        if keep {
            self.states = Some(states);
        }
        r
    }

    /// Reads both states (and resends) until each shows `kind` or `timeout` passes.
    fn follow_stop(
        &mut self,
        kind: StopKind,
        start_ns: u64,
        timeout: Duration,
        (first, begun): (u64, Instant),
        mut seen: StopSeen,
        (base_state, arm_state): &(Sub<BaseState>, Sub<ArmState>),
    ) -> Result<StopSeen> {
        let (base, arm) = kind.codes();
        let after = |stamp: u64| stamp >= first;
        loop {
            while let Ok(Some(s)) = base_state.receive() {
                let s = *s.payload();
                if seen.base_ns.is_none()
                    && after(s.header.stamp_ns)
                    && kind.seen_in(s.mode, s.flags)
                {
                    seen.base_ns = Some(s.header.stamp_ns.saturating_sub(start_ns));
                }
            }
            while let Ok(Some(s)) = arm_state.receive() {
                let s = *s.payload();
                if seen.arm_ns.is_none()
                    && after(s.header.stamp_ns)
                    && kind.seen_in(s.mode, s.flags)
                {
                    seen.arm_ns = Some(s.header.stamp_ns.saturating_sub(start_ns));
                }
            }
            if (seen.base_ns.is_some() && seen.arm_ns.is_some()) || begun.elapsed() > timeout {
                return Ok(seen);
            }
            std::thread::sleep(STOP_RESEND);
            self.send(
                seen.base_ns.is_none().then_some(base),
                seen.arm_ns.is_none().then_some(arm),
            )?;
        }
    }
}

/// The name of an outcome code of a report, as the console prints it.
pub fn outcome_name(o: u32) -> &'static str {
    Outcome::try_from(o).map_or("?", Outcome::name)
}

/// The name of a detail code of a report.
pub fn detail_name(d: u32) -> &'static str {
    Detail::try_from(d).map_or("?", Detail::name)
}

/// One line about a report.
pub fn report_line(r: &Report) -> String {
    format!(
        "report {:#x}: {} ({}) after {:.2} s, result [{:+.4} {:+.4} {:+.4}], error {:.2} mm",
        r.request_id,
        outcome_name(r.outcome),
        detail_name(r.detail),
        r.elapsed,
        r.result[0],
        r.result[1],
        r.result[2],
        r.error * 1e3
    )
}

/// Names of the modes, as the console prints them.
pub fn mode_name(m: u32) -> &'static str {
    Mode::try_from(m).map_or("?", Mode::name)
}

/// Names of the set status bits, comma-separated.
pub fn flag_names(flags: u32) -> String {
    const NAMES: [(u32, &str); 10] = [
        (status::ESTOP_LATCHED, "estop"),
        (status::WATCHDOG, "watchdog"),
        (status::PROXIMITY_STOP, "proximity"),
        (status::CARD_FAULT, "card-fault"),
        (status::CARD_SILENT, "card-silent"),
        (status::TARGET_REACHED, "reached"),
        (status::BLOCKED, "blocked"),
        (status::AT_LIMIT, "at-limit"),
        (status::LASER_STALE, "laser-stale"),
        (status::LEASE_EXPIRED, "lease-expired"),
    ];
    let v: Vec<&str> = NAMES
        .iter()
        .filter(|(b, _)| flags & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if v.is_empty() {
        "-".into()
    } else {
        v.join(",")
    }
}

/// One line about the base.
pub fn base_line(s: &BaseState) -> String {
    format!(
        "base  x {:+.3} m  y {:+.3} m  θ {:+7.2}°  v {:+.2} m/s  ω {:+6.1}°/s  obstacle {:.2} m  {} [{}] rejected {}",
        s.x,
        s.y,
        s.theta.to_degrees(),
        s.v,
        s.omega.to_degrees(),
        s.nearest_obstacle.min(99.0),
        mode_name(s.mode),
        flag_names(s.flags),
        s.rejected
    ) + &match PlanState::try_from(s.plan_state) {
        Ok(PlanState::None) => String::new(),
        Ok(p) => format!("  {p}"),
        Err(e) => format!("  {e}"),
    }
}

/// One line about the arm (joint angles in degrees).
pub fn arm_line(s: &ArmState) -> String {
    let q: Vec<String> =
        s.q.iter()
            .map(|q| format!("{:+7.2}", q.to_degrees()))
            .collect();
    format!(
        "arm   q [{}]°  gripper {}  {} [{}] rejected {}",
        q.join(" "),
        match s.gripper {
            1 => "open",
            2 => "closed",
            3 => "moving",
            _ => "?",
        },
        mode_name(s.mode),
        flag_names(s.flags),
        s.rejected
    )
}

/// One line of loop statistics of an operative layer (µs).
pub fn status_line(name: &str, s: &AgentStatus) -> String {
    let us = |ns: u64| ns as f64 / 1000.0;
    let budget = if s.budget_ns > 0 {
        format!("  over {:.0} µs budget {}", us(s.budget_ns), s.over_budget)
    } else {
        String::new()
    };
    let rejection = if s.last_rejection != 0 {
        format!("  last refusal: {}", detail_name(s.last_rejection))
    } else {
        String::new()
    };
    let rt = match (s.realtime != 0, s.priority) {
        (true, p) if p > 0 => format!("RT FIFO {p}"),
        (true, _) => "RT".to_owned(),
        (false, _) => "not RT".to_owned(),
    };
    format!(
        "{name:5} {:.0} Hz  cycles {}  overruns {}{budget}  wake p50 {:.1} p99 {:.1} max {:.1} µs  compute p50 {:.1} p99 {:.1} max {:.1} µs  CAN rx {} tx {} err {}  bus {:.1}%  {rt}{rejection}",
        if s.period_ns > 0 {
            1e9 / s.period_ns as f64
        } else {
            0.0
        },
        s.cycles,
        s.overruns,
        us(s.wakeup_ns[1]),
        us(s.wakeup_ns[2]),
        us(s.wakeup_ns[4]),
        us(s.compute_ns[0]),
        us(s.compute_ns[1]),
        us(s.compute_ns[2]),
        s.can_rx,
        s.can_tx,
        s.can_errors,
        s.bus_load * 100.0,
    )
}

/// The operator's ports on the Supervisory Agent: missions out, progress in, mode
/// switches, take-over, hand-back and abort out.
pub struct SaConsole {
    _node: iceoryx2::node::Node<Ipc>,
    missions: Pub<rt_core::frames::Mission>,
    progress: Sub<rt_core::frames::MissionProgress>,
    commands: Pub<rt_core::frames::SaCommand>,
    status: Sub<AgentStatus>,
    seq: u64,
    ids: rt_core::requests::IdSource,
    /// Newest progress seen (any mission).
    pub last: Option<rt_core::frames::MissionProgress>,
}

impl SaConsole {
    /// Opens the ports on `robot`'s SA services.
    pub fn open(robot: &str) -> Result<Self> {
        use rt_core::services::{
            MissionProgressTopic, MissionTopic, SaCommandTopic, SaStatusTopic,
        };
        let node = services::node(&format!("sa-console-{}", std::process::id()))?;
        Ok(Self {
            missions: services::publisher::<MissionTopic>(&node, robot)?,
            progress: services::subscriber::<MissionProgressTopic>(&node, robot)?,
            commands: services::publisher::<SaCommandTopic>(&node, robot)?,
            status: services::subscriber::<SaStatusTopic>(&node, robot)?,
            _node: node,
            seq: 0,
            ids: rt_core::requests::IdSource::new(),
            last: None,
        })
    }

    /// Waits up to `timeout` for the SA's status: an error naming the command that starts
    /// it otherwise.
    pub fn wait_for_sa(&mut self, timeout: Duration) -> Result<()> {
        let start = Instant::now();
        loop {
            if services::take_newest(&self.status).is_some() {
                return Ok(());
            }
            if start.elapsed() > timeout {
                bail!(
                    "the Supervisory Agent publishes no status within {:.0} s: is `supervisor run` (or `robot sim`) running for this robot?",
                    timeout.as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The newest progress waiting (older ones dropped).
    pub fn poll(&mut self) -> Option<rt_core::frames::MissionProgress> {
        if let Some(p) = services::take_newest(&self.progress) {
            self.last = Some(p);
        }
        self.last
    }

    /// Sends an SA command (`kind`, with `mode` for SET_MODE).
    pub fn command(
        &mut self,
        kind: rt_core::requests::SaCmdKind,
        mode: rt_core::requests::ControlMode,
    ) -> Result<()> {
        self.seq += 1;
        let c = rt_core::frames::SaCommand {
            header: Header::new(agent::CONSOLE, self.seq, now_ns()),
            kind: kind.code(),
            mode: mode.code(),
            mission_id: 0,
        };
        services::publish(&self.commands, c).context("publishing an SA command")?;
        Ok(())
    }

    /// The frame of `mission` with a fresh id (not sent).
    pub fn mission_frame(
        &mut self,
        mission: &crate::mission::MissionFile,
    ) -> rt_core::frames::Mission {
        mission.to_frame(self.ids.next_id(), now_ns(), agent::CONSOLE)
    }

    /// Sends a mission frame, stamped now (again until the SA's progress names its id: a
    /// sample sent while the SA's subscriber connects can be lost; the SA takes each id
    /// once).
    pub fn send_mission(&mut self, frame: &mut rt_core::frames::Mission) -> Result<()> {
        self.seq += 1;
        frame.header = Header::new(agent::CONSOLE, self.seq, now_ns());
        services::publish(&self.missions, *frame).context("publishing the mission")
    }

    /// Whether the SA's status came since the last call (it is alive).
    pub fn sa_alive(&mut self) -> bool {
        services::take_newest(&self.status).is_some()
    }

    /// Sends `mission` (a fresh id, stamped now) and follows its progress until its final
    /// state; `progress` gets every change of step or state and about one update a second.
    pub fn run(
        &mut self,
        mission: &crate::mission::MissionFile,
        progress: impl FnMut(&rt_core::frames::MissionProgress),
    ) -> Result<rt_core::frames::MissionProgress> {
        self.run_until(
            mission,
            progress,
            &std::sync::atomic::AtomicBool::new(false),
        )
    }

    /// [`run`](Self::run), until `stop` is set (Ctrl-C): then the mission is aborted in
    /// the SA (ABORT with its id, sent again until the SA's final progress says so, for at
    /// most [`ABORT_WAIT`]), and the final progress is returned (ABORTED, or whatever
    /// state ended it first).
    pub fn run_until(
        &mut self,
        mission: &crate::mission::MissionFile,
        mut progress: impl FnMut(&rt_core::frames::MissionProgress),
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<rt_core::frames::MissionProgress> {
        use rt_core::requests::MissionState;
        self.wait_for_sa(Duration::from_secs(10))?;
        let id = self.ids.next_id();
        let mut frame = mission.to_frame(id, now_ns(), agent::CONSOLE);
        let limit = Duration::from_secs_f64(mission.timeout_s) + Duration::from_secs(10);
        let start = Instant::now();
        let mut sent: Option<Instant> = None;
        let mut shown: Option<(u32, u32, Instant)> = None;
        loop {
            let seen = self.poll().filter(|p| p.mission_id == id);
            if seen.is_none() && sent.is_none_or(|t| t.elapsed() > Duration::from_millis(300)) {
                // Sent again until the SA answers: a sample sent while its subscriber
                // connects can be lost; the SA takes each id once.
                self.seq += 1;
                frame.header = Header::new(agent::CONSOLE, self.seq, now_ns());
                services::publish(&self.missions, frame).context("publishing the mission")?;
                sent = Some(Instant::now());
            }
            if let Some(p) = seen {
                let changed = shown.is_none_or(|(step, state, at)| {
                    step != p.step || state != p.state || at.elapsed() > Duration::from_secs(1)
                });
                if changed {
                    progress(&p);
                    shown = Some((p.step, p.state, Instant::now()));
                }
                if MissionState::try_from(p.state).is_ok_and(MissionState::is_final) {
                    return Ok(p);
                }
            }
            if stop.load(std::sync::atomic::Ordering::Acquire) {
                return self.abort_mission(id);
            }
            if start.elapsed() > limit {
                bail!(
                    "no final report from the Supervisory Agent within {:.0} s",
                    limit.as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Aborts mission `id` in the SA: ABORT sent every 100 ms until its final progress
    /// comes (returned), for at most [`ABORT_WAIT`].
    pub fn abort_mission(&mut self, id: u64) -> Result<rt_core::frames::MissionProgress> {
        use rt_core::requests::{ControlMode, MissionState, SaCmdKind};
        let start = Instant::now();
        let mut sent: Option<Instant> = None;
        loop {
            if let Some(p) = self.poll().filter(|p| p.mission_id == id)
                && MissionState::try_from(p.state).is_ok_and(MissionState::is_final)
            {
                return Ok(p);
            }
            if sent.is_none_or(|t| t.elapsed() > Duration::from_millis(100)) {
                self.seq += 1;
                let c = rt_core::frames::SaCommand {
                    header: Header::new(agent::CONSOLE, self.seq, now_ns()),
                    kind: SaCmdKind::Abort.code(),
                    mode: ControlMode::None.code(),
                    mission_id: id,
                };
                services::publish(&self.commands, c).context("publishing the abort")?;
                sent = Some(Instant::now());
            }
            if start.elapsed() > ABORT_WAIT {
                bail!(
                    "the Supervisory Agent did not confirm the abort of the mission within {:.0} s",
                    ABORT_WAIT.as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// How long [`SaConsole::abort_mission`] waits for the SA to confirm an abort.
pub const ABORT_WAIT: Duration = Duration::from_secs(3);

/// One line for a mission's progress, in the operator's words.
pub fn progress_line(
    p: &rt_core::frames::MissionProgress,
    steps: &[crate::mission::Step],
) -> String {
    use rt_core::requests::{ControlMode, MissionState};
    let state = MissionState::try_from(p.state).map_or("?", MissionState::name);
    let step = steps.get(p.step as usize).map_or_else(String::new, |s| {
        format!(" step {}/{} ({})", p.step + 1, p.count, s.describe())
    });
    let mut line = format!(
        "mission{step}: {state}  [{} mode]",
        ControlMode::try_from(p.control).map_or("?", ControlMode::name)
    );
    if p.base_pose[0].is_finite() {
        line += &format!(
            "  base ({:+.3}, {:+.3}, {:+.1}°)",
            p.base_pose[0],
            p.base_pose[1],
            p.base_pose[2].to_degrees()
        );
    }
    if p.point[0].is_finite() {
        line += &format!(
            "  target ({:.3}, {:.3}, {:.3})",
            p.point[0], p.point[1], p.point[2]
        );
    }
    if p.distance.is_finite() {
        line += &format!("  distance {:.1} mm", p.distance * 1e3);
    }
    if p.new_position[0].is_finite() {
        line += &format!(
            "  New Position ({:.3}, {:.3}, {:.1}°)",
            p.new_position[0],
            p.new_position[1],
            p.new_position[2].to_degrees()
        );
    }
    line
}

/// The end of a mission, in the operator's words: "done", or "Mission impossible: why".
pub fn final_line(p: &rt_core::frames::MissionProgress, steps: &[crate::mission::Step]) -> String {
    use rt_core::requests::MissionState;
    let state = MissionState::try_from(p.state).unwrap_or(MissionState::None);
    let at = steps.get(p.step as usize).map_or_else(String::new, |s| {
        format!(" at step {} ({})", p.step + 1, s.describe())
    });
    let who = if p.agent != 0 {
        format!(" [{}]", crate::agent::agent_name(p.agent))
    } else {
        String::new()
    };
    match state {
        MissionState::Done => format!("mission done in {:.1} s", p.elapsed),
        MissionState::Impossible => format!(
            "Mission impossible{at}: {} ({}){who}",
            detail_name(p.detail),
            outcome_name(p.outcome)
        ),
        _ => format!(
            "mission {}{at} after {:.1} s: {} ({}){who}",
            state.name(),
            p.elapsed,
            outcome_name(p.outcome),
            detail_name(p.detail)
        ),
    }
}
