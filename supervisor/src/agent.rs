//! The Supervisory Agent (paper §4, §6.5): supervision of the other agents, the mission
//! decision, and the running of accepted missions as requests to PLARA and PLMRA.
//!
//! - **Supervision.** The statuses and states of OLMRA, OLARA, PLMRA and PLARA are its
//!   heartbeats: an agent is alive when its status came within [`PEER_TIMEOUT_NS`];
//!   healthy when, besides, no emergency stop is latched, no card is silent or faulted,
//!   the laser is fresh (OLMRA) and, with `require_realtime`, its loop runs realtime.
//! - **The mission decision.** A [`Mission`] on `sa/mission` is checked again
//!   ([`steps_of`]); it is accepted only when the SA's control mode takes missions, no
//!   other one runs and every agent its steps need is healthy; each move-gripper target is
//!   then checked for feasibility with the agents (a CHECK_ONLY request to PLARA, which
//!   asks PLMRA for a base placement when the point is outside the current workspace)
//!   before anything moves. Otherwise the one final progress says "Mission impossible" with
//!   the reason (a [`Detail`] and the agent concerned).
//! - **Fig. 9.** A reach step is decided once its object is located: PLARA's check says
//!   in the workspace (the arm alone) or a New Position (PLMRA drives the base there with
//!   MOVE_BASE, then PLARA moves the gripper); no free base pose: "Mission impossible",
//!   and nothing moves.
//! - **Control modes** (§3): supervisory and traded take missions; direct and shared do
//!   not (the operator drives). In traded mode the operator may take over at any moment
//!   (TAKE_OVER, or simply by commanding: the step's target is superseded): the running
//!   step is cancelled and the mission waits; on HAND_BACK the step starts again from
//!   where the robot is (a reach is decided again from the new pose). A switch commands
//!   nothing by itself, so no command jumps: the operative layers ramp every change.
//! - **Losses.** An agent a running mission needs that stops publishing, or turns
//!   unhealthy, aborts the mission: the running request is cancelled and base and arm get
//!   a STOP. A deadline that passes does the same (FAILED, deadline).

use crate::mission::{Step, steps_of};
use iceoryx2::node::Node;
use nalgebra::Vector3;
use rt_core::config::KnowledgeBase;
use rt_core::cycle::now_ns;
use rt_core::frames::{
    ARM_JOINTS, AgentStatus, ArmCommand, ArmState, BaseCommand, BaseState, Header, Mission,
    MissionProgress, Request, SaCommand, agent, request_option, status,
};
use rt_core::kinematics::{position, robot_dkm};
use rt_core::odometry::{Pose2, wrap_angle};
use rt_core::requests::{
    ArmCmdKind, BaseCmdKind, Client, ControlMode, Detail, FrameRef, IdSource, MissionAction,
    MissionState, Mode, Outcome, PEER_TIMEOUT_NS, RequestKind, SaCmdKind, relayed, secs_to_ns,
};
use rt_core::services::{
    self, ArmCommandTopic, ArmStateTopic, ArmStatusTopic, BaseCommandTopic, BaseStateTopic,
    BaseStatusTopic, Ipc, MissionProgressTopic, MissionTopic, PlaraReportTopic, PlaraRequestTopic,
    PlaraStatusTopic, PlmraReportTopic, PlmraRequestTopic, PlmraStatusTopic, Pub, SaCommandTopic,
    SaStatusTopic, Sub,
};

/// Progress is published at least this often while a mission runs (ns).
pub const PROGRESS_PERIOD_NS: u64 = 200_000_000;

/// The SA's status period (ns).
pub const SA_STATUS_PERIOD_NS: u64 = 200_000_000;

/// How long a feasibility check may take (ns): PLMRA's placement search included.
pub const CHECK_TIMEOUT_NS: u64 = 10_000_000_000;

/// After a mission is accepted, agents' statuses must be newer than this to count (ns):
/// PLMRA and PLARA publish every 200 ms, the operative layers about every second.
const HEALTH_AGE_NS: u64 = PEER_TIMEOUT_NS + 500_000_000;

/// The agents a step needs, as bits of [`agent`] ids.
fn needs(s: &Step) -> u32 {
    let bit = |a: u32| 1u32 << a;
    let arm = bit(agent::PLARA) | bit(agent::OLARA);
    let base = bit(agent::PLMRA) | bit(agent::OLMRA);
    match s.action {
        MissionAction::GoTo => base,
        MissionAction::Reach | MissionAction::MoveGripper if s.no_base_move => {
            arm | bit(agent::OLMRA)
        }
        MissionAction::Reach | MissionAction::MoveGripper => arm | base,
        MissionAction::Locate
        | MissionAction::Capture
        | MissionAction::GripperOpen
        | MissionAction::GripperClose
        | MissionAction::Joints => arm,
        MissionAction::Wait | MissionAction::None => 0,
    }
}

/// Which piloting agent a request goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum To {
    Plara,
    Plmra,
}

/// What the running step waits for.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// The step starts at the next pass.
    Start,
    /// A feasibility check (CHECK_ONLY to PLARA) of `point` (R_A); `then_run` when the
    /// step runs after it (reach), false during the acceptance checks.
    Check { id: u64, point: [f64; 3] },
    /// A request runs; its report ends this phase.
    Request { to: To, id: u64 },
    /// A reach or move-gripper step: PLMRA drives to the New Position (request `id`).
    BaseFirst { id: u64, point: [f64; 3] },
    /// A wait step ends at this time.
    Wait { until_ns: u64 },
    /// Traded mode: the operator is in control.
    Paused,
}

/// The mission being checked or run.
struct Run {
    frame: Mission,
    steps: Vec<Step>,
    accepted_ns: u64,
    /// Acceptance: index of the next step to check for feasibility (`steps.len()` when the
    /// checks are done and the mission runs).
    checking: usize,
    index: usize,
    phase: Phase,
    step_started_ns: u64,
    /// Points located by LOCATE, by object k (R_A).
    located: [Option<[f64; 3]>; rt_core::frames::VISION_MAX_OBJECTS + 1],
    point: Option<[f64; 3]>,
    new_position: Option<Pose2>,
    outcome: Outcome,
    detail: Detail,
    agent: u32,
}

/// A sensor flag (card silent or faulted, laser stale) counts against an operative layer
/// once it has stood this long (ns): one late CAN frame on a loaded PC is not a fault.
pub const SENSOR_FLAG_HOLD_NS: u64 = 500_000_000;

/// The state flags that say an operative layer's sensors are not to be trusted.
const SENSOR_FLAGS: u32 = status::CARD_SILENT | status::CARD_FAULT | status::LASER_STALE;

/// What the SA knows of one agent.
#[derive(Debug, Default, Clone, Copy)]
struct Seen {
    status: Option<(AgentStatus, u64)>,
    /// Since when the state shows a sensor flag without a break.
    flagged_since: Option<u64>,
}

/// The Supervisory Agent with its ports.
pub struct Supervisor {
    kb: KnowledgeBase,
    require_realtime: bool,
    plara: Client,
    plmra: Client,
    missions: Sub<Mission>,
    commands: Sub<SaCommand>,
    progress: Pub<MissionProgress>,
    status: Pub<AgentStatus>,
    base_cmd: Pub<BaseCommand>,
    arm_cmd: Pub<ArmCommand>,
    base_state: Sub<BaseState>,
    arm_state: Sub<ArmState>,
    base_status: Sub<AgentStatus>,
    arm_status: Sub<AgentStatus>,
    plara_status: Sub<AgentStatus>,
    plmra_status: Sub<AgentStatus>,
    base: Option<(BaseState, u64)>,
    arm: Option<(ArmState, u64)>,
    olmra: Seen,
    olara: Seen,
    plara_seen: Seen,
    plmra_seen: Seen,
    mode: ControlMode,
    run: Option<Run>,
    /// A mission received before the agents' first statuses could arrive: decided once
    /// they did, or [`HEALTH_AGE_NS`] after the SA started.
    pending: Option<Mission>,
    started_ns: u64,
    /// The last mission's final progress, republished at the status period so a console
    /// that connects late still learns how it ended.
    last_final: Option<MissionProgress>,
    ids: IdSource,
    seq: u64,
    progress_seq: u64,
    status_seq: u64,
    last_progress_ns: u64,
    last_status_ns: u64,
    steps: u64,
    /// Missions received since start.
    pub received: u64,
    /// Missions refused (impossible) since start.
    pub refused: u64,
}

impl Supervisor {
    /// Opens the SA's ports on `node` for `kb.robot_id`; `require_realtime` makes a
    /// non-realtime operative layer unhealthy.
    pub fn open(
        node: &Node<Ipc>,
        kb: &KnowledgeBase,
        require_realtime: bool,
    ) -> Result<Self, anyhow::Error> {
        let robot = kb.robot_id.as_str();
        Ok(Self {
            kb: kb.clone(),
            require_realtime,
            plara: Client::open::<PlaraRequestTopic, PlaraReportTopic, PlaraStatusTopic>(
                node, robot,
            )?,
            plmra: Client::open::<PlmraRequestTopic, PlmraReportTopic, PlmraStatusTopic>(
                node, robot,
            )?,
            missions: services::subscriber::<MissionTopic>(node, robot)?,
            commands: services::subscriber::<SaCommandTopic>(node, robot)?,
            progress: services::publisher::<MissionProgressTopic>(node, robot)?,
            status: services::publisher::<SaStatusTopic>(node, robot)?,
            base_cmd: services::publisher::<BaseCommandTopic>(node, robot)?,
            arm_cmd: services::publisher::<ArmCommandTopic>(node, robot)?,
            base_state: services::subscriber::<BaseStateTopic>(node, robot)?,
            arm_state: services::subscriber::<ArmStateTopic>(node, robot)?,
            base_status: services::subscriber::<BaseStatusTopic>(node, robot)?,
            arm_status: services::subscriber::<ArmStatusTopic>(node, robot)?,
            plara_status: services::subscriber::<PlaraStatusTopic>(node, robot)?,
            plmra_status: services::subscriber::<PlmraStatusTopic>(node, robot)?,
            base: None,
            arm: None,
            olmra: Seen::default(),
            olara: Seen::default(),
            plara_seen: Seen::default(),
            plmra_seen: Seen::default(),
            mode: ControlMode::Supervisory,
            run: None,
            pending: None,
            started_ns: now_ns(),
            last_final: None,
            ids: IdSource::new(),
            seq: 0,
            progress_seq: 0,
            status_seq: 0,
            last_progress_ns: 0,
            last_status_ns: 0,
            steps: 0,
            received: 0,
            refused: 0,
        })
    }

    fn sender(&self) -> u32 {
        self.kb.agents.sa.id
    }

    /// The SA's control mode.
    pub fn mode(&self) -> ControlMode {
        self.mode
    }

    /// One step: what the agents publish, operator commands, missions, the running one.
    pub fn step(&mut self) {
        let now = now_ns();
        self.steps += 1;
        self.sense(now);
        while let Ok(Some(s)) = self.commands.receive() {
            let c = *s.payload();
            drop(s);
            self.command(now, &c);
        }
        if let Some(m) = self.pending.take() {
            self.accept(now, m);
        }
        while let Ok(Some(s)) = self.missions.receive() {
            let m = *s.payload();
            drop(s);
            if self.pending.is_some_and(|p| p.id == m.id) {
                continue;
            }
            self.received += 1;
            self.accept(now, m);
        }
        self.follow(now);
        if self.run.is_some() && now.saturating_sub(self.last_progress_ns) >= PROGRESS_PERIOD_NS {
            self.publish_progress(now, MissionState::Running);
        }
        self.publish_status(now);
    }

    /// Ends a running mission (end of the process): ABORTED, base and arm stop.
    pub fn shutdown(&mut self) {
        if self.run.is_some() {
            let now = now_ns();
            self.abort(
                now,
                MissionState::Aborted,
                Outcome::Aborted,
                Detail::Stopped,
                0,
            );
        }
    }

    fn sense(&mut self, now: u64) {
        if let Some(s) = services::take_newest(&self.base_state) {
            self.base = Some((s, now));
            note_flags(&mut self.olmra, s.flags, now);
        }
        if let Some(s) = services::take_newest(&self.arm_state) {
            self.arm = Some((s, now));
            note_flags(&mut self.olara, s.flags, now);
        }
        for (sub, seen) in [
            (&self.base_status, &mut self.olmra),
            (&self.arm_status, &mut self.olara),
            (&self.plara_status, &mut self.plara_seen),
            (&self.plmra_status, &mut self.plmra_seen),
        ] {
            if let Some(s) = services::take_newest(sub) {
                seen.status = Some((s, now));
            }
        }
        self.plara.poll(now);
        self.plmra.poll(now);
    }

    /// The base pose from odometry, if OLMRA publishes.
    fn pose(&self) -> Option<Pose2> {
        self.base.map(|(s, _)| Pose2 {
            x: s.x,
            y: s.y,
            theta: s.theta,
        })
    }

    /// O_E in R_A from the measured joints and the odometry (eq. 8).
    fn gripper(&self) -> Option<Vector3<f64>> {
        let (a, _) = self.arm?;
        let pose = self.pose().unwrap_or_default();
        Some(position(&robot_dkm(
            &self.kb.base,
            &self.kb.arm,
            pose,
            &a.q,
        )))
    }

    /// Whether agent `id` is alive and healthy now; the reason otherwise.
    fn health(&self, now: u64, id: u32) -> Result<(), Detail> {
        let fresh = |t: u64| now.saturating_sub(t) <= HEALTH_AGE_NS;
        match id {
            agent::OLMRA | agent::OLARA => {
                let (seen, state_flags, state_at) = if id == agent::OLMRA {
                    (
                        self.olmra,
                        self.base.map(|(s, _)| s.flags),
                        self.base.map(|(_, t)| t),
                    )
                } else {
                    (
                        self.olara,
                        self.arm.map(|(s, _)| s.flags),
                        self.arm.map(|(_, t)| t),
                    )
                };
                let Some((st, t)) = seen.status else {
                    return Err(Detail::PeerMissing);
                };
                if !fresh(t) || !state_at.is_some_and(fresh) {
                    return Err(Detail::PeerMissing);
                }
                let flags = state_flags.unwrap_or(0);
                if flags & status::ESTOP_LATCHED != 0 || st.mode == Mode::Estop {
                    return Err(Detail::EstopLatched);
                }
                let held = seen
                    .flagged_since
                    .is_some_and(|t| now.saturating_sub(t) >= SENSOR_FLAG_HOLD_NS);
                if held && flags & (status::CARD_SILENT | status::CARD_FAULT) != 0 {
                    return Err(Detail::CardNotReady);
                }
                if held && id == agent::OLMRA && flags & status::LASER_STALE != 0 {
                    return Err(Detail::SensorsStale);
                }
                if self.require_realtime && st.realtime == 0 {
                    return Err(Detail::NotRealtime);
                }
                Ok(())
            }
            agent::PLARA | agent::PLMRA => {
                let seen = if id == agent::PLARA {
                    self.plara_seen
                } else {
                    self.plmra_seen
                };
                match seen.status {
                    Some((_, t)) if fresh(t) => Ok(()),
                    _ => Err(Detail::PeerMissing),
                }
            }
            _ => Ok(()),
        }
    }

    /// The first agent of `mask` that is not healthy, with why.
    fn unhealthy(&self, now: u64, mask: u32) -> Option<(u32, Detail)> {
        [agent::OLMRA, agent::OLARA, agent::PLMRA, agent::PLARA]
            .into_iter()
            .filter(|a| mask & (1 << a) != 0)
            .find_map(|a| self.health(now, a).err().map(|d| (a, d)))
    }

    fn command(&mut self, now: u64, c: &SaCommand) {
        let Ok(kind) = SaCmdKind::try_from(c.kind) else {
            tracing::warn!("SA: command of unknown kind {} ignored", c.kind);
            return;
        };
        match kind {
            SaCmdKind::None => {}
            SaCmdKind::SetMode => {
                let Ok(mode) = ControlMode::try_from(c.mode) else {
                    tracing::warn!("SA: unknown control mode {} refused", c.mode);
                    return;
                };
                if mode == ControlMode::None {
                    return;
                }
                let running = self.run.is_some();
                let missions = matches!(mode, ControlMode::Supervisory | ControlMode::Traded);
                if running && !missions {
                    tracing::warn!(
                        "SA: {mode} mode refused while a mission runs: take over (traded mode) or abort it first"
                    );
                    return;
                }
                if mode != self.mode {
                    tracing::info!("SA: control mode {} -> {mode}", self.mode);
                    self.mode = mode;
                }
                let state = if self.run.is_some() {
                    self.current_state()
                } else {
                    MissionState::None
                };
                self.publish_progress(now, state);
            }
            SaCmdKind::TakeOver => self.take_over(now, "the operator's TAKE_OVER"),
            SaCmdKind::HandBack => {
                if let Some(run) = &mut self.run
                    && run.phase == Phase::Paused
                {
                    tracing::info!(
                        "SA: handed back; step {} ({}) starts again from where the robot is",
                        run.index + 1,
                        run.steps[run.index].describe()
                    );
                    run.phase = Phase::Start;
                    self.publish_progress(now, MissionState::Running);
                }
            }
            SaCmdKind::Abort => {
                let matches = self
                    .run
                    .as_ref()
                    .is_some_and(|r| c.mission_id == 0 || r.frame.id == c.mission_id);
                if matches {
                    self.abort(
                        now,
                        MissionState::Aborted,
                        Outcome::Aborted,
                        Detail::Cancelled,
                        0,
                    );
                }
            }
        }
    }

    fn current_state(&self) -> MissionState {
        match &self.run {
            Some(r) if r.phase == Phase::Paused => MissionState::Paused,
            Some(r) if r.checking < r.steps.len() => MissionState::Checking,
            Some(_) => MissionState::Running,
            None => MissionState::None,
        }
    }

    /// Traded mode: the running step is cancelled, the mission waits for the hand-back.
    fn take_over(&mut self, now: u64, why: &str) {
        if self.mode != ControlMode::Traded {
            tracing::warn!(
                "SA: take-over refused: the control mode is {}, not traded",
                self.mode
            );
            return;
        }
        let Some(run) = self.run.as_ref() else { return };
        if run.phase == Phase::Paused || run.checking < run.steps.len() {
            return;
        }
        let phase = run.phase;
        self.cancel_phase(now, phase);
        // What the step moved stops now, whether or not its agent takes the CANCEL.
        self.stop_robot(now);
        if let Some(run) = &mut self.run {
            tracing::info!(
                "SA: {why}: the operator has control; step {} ({}) waits for the hand-back",
                run.index + 1,
                run.steps[run.index].describe()
            );
            run.phase = Phase::Paused;
            run.detail = Detail::OperatorTookOver;
        }
        self.publish_progress(now, MissionState::Paused);
    }

    fn accept(&mut self, now: u64, m: Mission) {
        if let Some(r) = &self.run {
            if r.frame.id != m.id {
                self.refuse(now, &m, Detail::Busy, 0);
            }
            return;
        }
        if self.last_final.is_some_and(|p| p.mission_id == m.id) {
            return; // a resend of a mission that already ended
        }
        if !matches!(self.mode, ControlMode::Supervisory | ControlMode::Traded) {
            return self.refuse(now, &m, Detail::ModeRefuses, 0);
        }
        let steps = match steps_of(&m, now) {
            Ok(s) => s,
            Err((i, why)) => {
                tracing::warn!("SA: mission `{}` step {}: {why}", m.name(), i + 1);
                return self.refuse(now, &m, why, 0);
            }
        };
        let mask = steps.iter().fold(0, |a, s| a | needs(s));
        if let Some((who, why)) = self.unhealthy(now, mask) {
            if why == Detail::PeerMissing && now.saturating_sub(self.started_ns) < HEALTH_AGE_NS {
                // Just started: the agents' first statuses may not have come yet.
                self.pending = Some(m);
                return;
            }
            return self.refuse(now, &m, why, who);
        }
        tracing::info!(
            "SA: mission `{}` ({} steps) accepted; checking its targets",
            m.name(),
            steps.len()
        );
        self.run = Some(Run {
            frame: m,
            steps,
            accepted_ns: now,
            checking: 0,
            index: 0,
            phase: Phase::Start,
            step_started_ns: now,
            located: [None; rt_core::frames::VISION_MAX_OBJECTS + 1],
            point: None,
            new_position: None,
            outcome: Outcome::None,
            detail: Detail::None,
            agent: 0,
        });
        self.publish_progress(now, MissionState::Checking);
    }

    /// "Mission impossible" for a mission that was never accepted.
    fn refuse(&mut self, now: u64, m: &Mission, why: Detail, who: u32) {
        self.refused += 1;
        tracing::warn!(
            "SA: Mission impossible: `{}`: {why}{}",
            m.name(),
            agent_suffix(who)
        );
        let p = MissionProgress {
            header: Header::default(),
            mission_id: m.id,
            state: MissionState::Impossible.code(),
            // Refused as a whole, at no step.
            step: u32::MAX,
            count: m.count,
            outcome: Outcome::Rejected.code(),
            detail: why.code(),
            agent: who,
            ..self.progress_base()
        };
        self.send_progress(now, p);
    }

    fn progress_base(&self) -> MissionProgress {
        let nan3 = [f64::NAN; 3];
        MissionProgress {
            control: self.mode.code(),
            base_pose: self.pose().map_or(nan3, |p| [p.x, p.y, p.theta]),
            distance: f64::NAN,
            point: nan3,
            new_position: nan3,
            ..MissionProgress::default()
        }
    }

    fn send_progress(&mut self, now: u64, mut p: MissionProgress) {
        self.progress_seq += 1;
        p.header = Header::new(self.sender(), self.progress_seq, now);
        self.last_progress_ns = now;
        if MissionState::try_from(p.state).is_ok_and(MissionState::is_final) {
            self.last_final = Some(p);
        }
        let _ = services::publish(&self.progress, p);
    }

    fn publish_progress(&mut self, now: u64, state: MissionState) {
        let mut p = self.progress_base();
        p.state = state.code();
        if let Some(r) = &self.run {
            p.mission_id = r.frame.id;
            p.step = r.index as u32;
            p.count = r.steps.len() as u32;
            p.action = r.steps.get(r.index).map_or(0, |s| s.action.code());
            p.outcome = r.outcome.code();
            p.detail = r.detail.code();
            p.agent = r.agent;
            p.elapsed = now.saturating_sub(r.accepted_ns) as f64 * 1e-9;
            if let Some(pt) = r.point {
                p.point = pt;
            }
            if let Some(np) = r.new_position {
                p.new_position = [np.x, np.y, np.theta];
            }
            p.distance = self.distance(r);
        }
        self.send_progress(now, p);
    }

    /// Distance from the current step's target: O_E from its point, the base from its pose.
    fn distance(&self, r: &Run) -> f64 {
        // Once done, the distance left by the last step.
        let Some(s) = r.steps.get(r.index.min(r.steps.len().saturating_sub(1))) else {
            return f64::NAN;
        };
        match (s.action, r.phase) {
            (_, Phase::BaseFirst { .. }) | (MissionAction::GoTo, _) => {
                let goal = match r.phase {
                    Phase::BaseFirst { .. } => r.new_position,
                    _ => Some(s.pose()),
                };
                match (goal, self.pose()) {
                    (Some(g), Some(p)) => (g.x - p.x).hypot(g.y - p.y),
                    _ => f64::NAN,
                }
            }
            (MissionAction::Reach | MissionAction::MoveGripper, _) => {
                match (r.point, self.gripper()) {
                    (Some(pt), Some(o)) => (o - Vector3::from(pt)).norm(),
                    _ => f64::NAN,
                }
            }
            _ => f64::NAN,
        }
    }

    fn publish_status(&mut self, now: u64) {
        if now.saturating_sub(self.last_status_ns) < SA_STATUS_PERIOD_NS {
            return;
        }
        self.last_status_ns = now;
        self.status_seq += 1;
        let s = AgentStatus {
            header: Header::new(self.sender(), self.status_seq, now),
            cycles: self.steps,
            rejected: self.refused,
            mode: if self.run.is_some() {
                Mode::Target
            } else {
                Mode::Idle
            }
            .code(),
            ..AgentStatus::default()
        };
        let _ = services::publish(&self.status, s);
        if self.run.is_none() {
            // The mode (and how the last mission ended) for consoles that connect late.
            match self.last_final {
                Some(mut p) => {
                    p.control = self.mode.code();
                    self.progress_seq += 1;
                    p.header = Header::new(self.sender(), self.progress_seq, now);
                    let _ = services::publish(&self.progress, p);
                }
                None => self.publish_progress(now, MissionState::None),
            }
        }
    }

    fn request(
        &mut self,
        now: u64,
        to: To,
        kind: RequestKind,
        target: &[f64],
        options: u32,
        deadline_ns: u64,
    ) -> u64 {
        let id = self.ids.next_id();
        self.seq += 1;
        let mut t = [0.0; 16];
        t[..target.len()].copy_from_slice(target);
        let req = Request {
            header: Header::new(self.sender(), self.seq, now),
            id,
            deadline_ns,
            kind: kind.code(),
            frame: FrameRef::Absolute.code(),
            options,
            target: t,
            ..Request::default()
        };
        match to {
            To::Plara => self.plara.send(req),
            To::Plmra => self.plmra.send(req),
        }
        id
    }

    /// Asks PLARA whether and how the gripper would reach `point` (R_A): a CHECK_ONLY Move
    /// Gripper, with a base placement allowed unless `no_base_move`.
    fn check(&mut self, now: u64, point: [f64; 3], no_base_move: bool) -> u64 {
        let base = if no_base_move {
            0
        } else {
            request_option::ALLOW_BASE_MOVE
        };
        self.request(
            now,
            To::Plara,
            RequestKind::MoveGripperPoint,
            &point,
            request_option::CHECK_ONLY | base,
            now + CHECK_TIMEOUT_NS,
        )
    }

    fn cancel(&mut self, now: u64, to: To, id: u64) {
        self.seq += 1;
        let mut target = [0.0; 16];
        target[0] = id as f64;
        let req = Request {
            header: Header::new(self.sender(), self.seq, now),
            id: self.ids.next_id(),
            deadline_ns: now + 1_000_000_000,
            kind: RequestKind::Cancel.code(),
            target,
            ..Request::default()
        };
        let client = match to {
            To::Plara => &mut self.plara,
            To::Plmra => &mut self.plmra,
        };
        client.forget();
        client.send_once(req);
    }

    /// Stops what a phase moves: its request is cancelled.
    fn cancel_phase(&mut self, now: u64, phase: Phase) {
        match phase {
            Phase::Request { to, id } => self.cancel(now, to, id),
            Phase::BaseFirst { id, .. } => self.cancel(now, To::Plmra, id),
            Phase::Check { id, .. } => self.cancel(now, To::Plara, id),
            Phase::Start | Phase::Wait { .. } | Phase::Paused => {}
        }
    }

    fn stop_robot(&mut self, now: u64) {
        self.seq += 1;
        let h = Header::new(self.sender(), self.seq, now);
        let _ = services::publish(
            &self.base_cmd,
            BaseCommand {
                header: h,
                kind: BaseCmdKind::Stop.code(),
                ..BaseCommand::default()
            },
        );
        let _ = services::publish(
            &self.arm_cmd,
            ArmCommand {
                header: h,
                kind: ArmCmdKind::Stop.code(),
                ..ArmCommand::default()
            },
        );
    }

    /// Ends the mission with a final state; a mission that moved gets its request
    /// cancelled and base and arm a STOP.
    fn abort(&mut self, now: u64, state: MissionState, o: Outcome, why: Detail, who: u32) {
        let Some(run) = self.run.as_ref() else { return };
        let phase = run.phase;
        self.cancel_phase(now, phase);
        if state != MissionState::Impossible {
            self.stop_robot(now);
        }
        self.finish(now, state, o, why, who);
    }

    fn finish(&mut self, now: u64, state: MissionState, o: Outcome, why: Detail, who: u32) {
        if let Some(r) = &mut self.run {
            r.outcome = o;
            r.detail = why;
            r.agent = who;
            if state == MissionState::Done {
                r.index = r.steps.len();
            }
            let name = r.frame.name().to_owned();
            let elapsed = now.saturating_sub(r.accepted_ns) as f64 * 1e-9;
            match state {
                MissionState::Done => {
                    tracing::info!("SA: mission `{name}` done in {elapsed:.1} s")
                }
                MissionState::Impossible => tracing::warn!(
                    "SA: Mission impossible: `{name}` step {}: {why}{}",
                    r.index + 1,
                    agent_suffix(who)
                ),
                _ => tracing::warn!(
                    "SA: mission `{name}` {state} at step {} after {elapsed:.1} s: {o} ({why}){}",
                    r.index + 1,
                    agent_suffix(who)
                ),
            }
        }
        if state == MissionState::Impossible {
            self.refused += 1;
        }
        self.publish_progress(now, state);
        self.run = None;
    }

    fn follow(&mut self, now: u64) {
        let Some(run) = self.run.as_ref() else { return };
        if now > run.frame.deadline_ns {
            return self.abort(
                now,
                MissionState::Failed,
                Outcome::Timeout,
                Detail::Deadline,
                0,
            );
        }
        if run.checking < run.steps.len() {
            return self.follow_checks(now);
        }
        let step = run.steps[run.index];
        let phase = run.phase;
        if phase != Phase::Paused
            && let Some((who, why)) = self.unhealthy(now, needs(&step))
        {
            let state = if why == Detail::PeerMissing {
                MissionState::Aborted
            } else {
                MissionState::Failed
            };
            return self.abort(now, state, Outcome::Aborted, why, who);
        }
        let step_deadline = self.step_deadline(now);
        match phase {
            Phase::Paused => {}
            Phase::Start => self.start_step(now, step, step_deadline),
            Phase::Wait { until_ns } => {
                if now >= until_ns {
                    self.next_step(now);
                }
            }
            Phase::Check { id, point } => {
                let me = self.sender();
                let Some(r) = self.plara.report_for(me, id) else {
                    return self.check_overdue(now, To::Plara, id);
                };
                self.decided(now, step, &r, point, step_deadline);
            }
            Phase::BaseFirst { id, point } => {
                let me = self.sender();
                let Some(r) = self.plmra.report_for(me, id) else {
                    return;
                };
                if r.outcome == Outcome::Done {
                    tracing::info!(
                        "SA: base at the New Position ({:.3}, {:.3}, {:.1}°); the arm reaches ({:.3}, {:.3}, {:.3})",
                        r.result[0],
                        r.result[1],
                        r.result[2].to_degrees(),
                        point[0],
                        point[1],
                        point[2]
                    );
                    let id = self.request(
                        now,
                        To::Plara,
                        RequestKind::MoveGripperPoint,
                        &point,
                        request_option::ALLOW_BASE_MOVE,
                        step_deadline,
                    );
                    self.set_phase(Phase::Request { to: To::Plara, id });
                } else {
                    self.step_failed(now, &r);
                }
            }
            Phase::Request { to, id } => {
                let client = match to {
                    To::Plara => &mut self.plara,
                    To::Plmra => &mut self.plmra,
                };
                let Some(r) = client.report_for(self.kb.agents.sa.id, id) else {
                    return;
                };
                if r.outcome != Outcome::Done {
                    return self.step_failed(now, &r);
                }
                if step.action == MissionAction::Locate {
                    let k = step.object as usize;
                    let p = [r.result[0], r.result[1], r.result[2]];
                    tracing::info!(
                        "SA: object {k} located at ({:.4}, {:.4}, {:.4}) m in R_A, ±{:.1} mm",
                        p[0],
                        p[1],
                        p[2],
                        r.result[3] * 1e3
                    );
                    if let Some(run) = &mut self.run {
                        run.located[k] = Some(p);
                        run.point = Some(p);
                    }
                }
                self.next_step(now);
            }
        }
    }

    fn check_overdue(&mut self, now: u64, to: To, id: u64) {
        let started = self.run.as_ref().map_or(now, |r| r.step_started_ns);
        if now.saturating_sub(started) > CHECK_TIMEOUT_NS {
            self.cancel(now, to, id);
            self.abort(
                now,
                MissionState::Failed,
                Outcome::Timeout,
                Detail::Deadline,
                agent::PLARA,
            );
        }
    }

    fn step_deadline(&self, now: u64) -> u64 {
        let Some(r) = &self.run else { return now };
        let s = &r.steps[r.index.min(r.steps.len() - 1)];
        (r.step_started_ns + secs_to_ns(s.timeout_s)).min(r.frame.deadline_ns)
    }

    fn set_phase(&mut self, phase: Phase) {
        if let Some(r) = &mut self.run {
            r.phase = phase;
        }
    }

    /// The acceptance checks: each move-gripper target, in order, for feasibility.
    fn follow_checks(&mut self, now: u64) {
        let Some(run) = self.run.as_ref() else { return };
        let i = run.checking;
        let step = run.steps[i];
        match run.phase {
            Phase::Check { id, .. } => {
                let me = self.sender();
                let Some(r) = self.plara.report_for(me, id) else {
                    return self.check_overdue(now, To::Plara, id);
                };
                if r.outcome != Outcome::Done {
                    let (o, why) = relayed(&r);
                    if let Some(run) = &mut self.run {
                        run.index = i;
                    }
                    return self.abort(now, MissionState::Impossible, o, why, agent::PLARA);
                }
                self.next_check(now);
            }
            _ if step.action == MissionAction::MoveGripper && step.frame == FrameRef::Absolute => {
                let p = step.point();
                let id = self.check(now, p, step.no_base_move);
                if let Some(run) = &mut self.run {
                    run.phase = Phase::Check { id, point: p };
                    run.step_started_ns = now;
                }
            }
            _ => self.next_check(now),
        }
    }

    fn next_check(&mut self, now: u64) {
        let Some(run) = &mut self.run else { return };
        run.checking += 1;
        run.phase = Phase::Start;
        run.step_started_ns = now;
        if run.checking == run.steps.len() {
            tracing::info!(
                "SA: mission `{}` feasible so far: running",
                run.frame.name()
            );
            self.publish_progress(now, MissionState::Running);
        }
    }

    fn next_step(&mut self, now: u64) {
        let Some(run) = &mut self.run else { return };
        run.index += 1;
        run.phase = Phase::Start;
        run.step_started_ns = now;
        if run.index >= run.steps.len() {
            return self.finish(now, MissionState::Done, Outcome::Done, Detail::None, 0);
        }
        self.publish_progress(now, MissionState::Running);
    }

    fn start_step(&mut self, now: u64, s: Step, deadline: u64) {
        let (run_index, total) = self
            .run
            .as_ref()
            .map_or((0, 0), |r| (r.index, r.steps.len()));
        tracing::info!("SA: step {}/{total}: {}", run_index + 1, s.describe());
        if let Some(r) = &mut self.run {
            r.step_started_ns = now;
            // The progress keeps the last target and New Position until the next step.
            r.new_position = None;
            r.point = None;
        }
        let deadline = self.step_deadline(now).min(deadline);
        let phase = match s.action {
            MissionAction::Locate => {
                let id = self.request(
                    now,
                    To::Plara,
                    RequestKind::Locate,
                    &[f64::from(s.object)],
                    0,
                    deadline,
                );
                Phase::Request { to: To::Plara, id }
            }
            MissionAction::Reach | MissionAction::MoveGripper => {
                let point = if s.action == MissionAction::Reach {
                    let Some(p) = self.run.as_ref().and_then(|r| r.located[s.object as usize])
                    else {
                        return self.abort(
                            now,
                            MissionState::Failed,
                            Outcome::Rejected,
                            Detail::NotLocated,
                            0,
                        );
                    };
                    let o = s.point();
                    [p[0] + o[0], p[1] + o[1], p[2] + o[2]]
                } else {
                    self.absolute_point(&s)
                };
                if let Some(r) = &mut self.run {
                    r.point = Some(point);
                }
                let id = self.check(now, point, s.no_base_move);
                Phase::Check { id, point }
            }
            MissionAction::GoTo => {
                let p = s.pose();
                let id = self.request(
                    now,
                    To::Plmra,
                    RequestKind::MoveBase,
                    &[p.x, p.y, p.theta],
                    0,
                    deadline,
                );
                Phase::Request { to: To::Plmra, id }
            }
            MissionAction::GripperOpen | MissionAction::GripperClose => {
                let kind = if s.action == MissionAction::GripperOpen {
                    RequestKind::GripperOpen
                } else {
                    RequestKind::GripperClose
                };
                let id = self.request(now, To::Plara, kind, &[], 0, deadline);
                Phase::Request { to: To::Plara, id }
            }
            MissionAction::Capture => {
                let id = self.request(
                    now,
                    To::Plara,
                    RequestKind::Capture,
                    &[s.values[0]],
                    0,
                    deadline,
                );
                Phase::Request { to: To::Plara, id }
            }
            MissionAction::Joints => {
                let q: [f64; ARM_JOINTS] = [
                    s.values[0],
                    s.values[1],
                    s.values[2],
                    s.values[3],
                    s.values[4],
                    s.values[5],
                ];
                let id = self.request(now, To::Plara, RequestKind::MoveJoints, &q, 0, deadline);
                Phase::Request { to: To::Plara, id }
            }
            MissionAction::Wait => Phase::Wait {
                until_ns: now + secs_to_ns(s.values[0]),
            },
            MissionAction::None => return self.next_step(now),
        };
        self.set_phase(phase);
        self.publish_progress(now, MissionState::Running);
    }

    /// A move-gripper point in R_A (points in R_B and R_M at the base pose of now).
    fn absolute_point(&self, s: &Step) -> [f64; 3] {
        let pose = self.pose().unwrap_or_default();
        let t = rt_core::kinematics::frame_in_absolute(&self.kb.base, &self.kb.arm, s.frame, pose);
        let p = t * nalgebra::Vector4::new(s.values[0], s.values[1], s.values[2], 1.0);
        [p.x, p.y, p.z]
    }

    /// The feasibility decision of a reach or move-gripper step (paper Fig. 9).
    fn decided(
        &mut self,
        now: u64,
        s: Step,
        r: &rt_core::frames::Report,
        point: [f64; 3],
        deadline: u64,
    ) {
        let (o, why) = relayed(r);
        if o != Outcome::Done {
            // Nothing moved for this step: the SA decides "Mission impossible".
            return self.abort(now, MissionState::Impossible, o, why, agent::PLARA);
        }
        if why == Detail::NeedsBaseMove && !s.no_base_move {
            let np = Pose2 {
                x: r.result[0],
                y: r.result[1],
                theta: wrap_angle(r.result[2]),
            };
            tracing::info!(
                "SA: feasible after a base move: New Position ({:.3}, {:.3}, {:.1}°)",
                np.x,
                np.y,
                np.theta.to_degrees()
            );
            let id = self.request(
                now,
                To::Plmra,
                RequestKind::MoveBase,
                &[np.x, np.y, np.theta],
                0,
                deadline,
            );
            if let Some(run) = &mut self.run {
                run.new_position = Some(np);
                run.phase = Phase::BaseFirst { id, point };
            }
        } else {
            tracing::info!(
                "SA: feasible from where the base stands: the arm alone reaches ({:.3}, {:.3}, {:.3})",
                point[0],
                point[1],
                point[2]
            );
            let id = self.request(
                now,
                To::Plara,
                RequestKind::MoveGripperPoint,
                &point,
                0,
                deadline,
            );
            self.set_phase(Phase::Request { to: To::Plara, id });
        }
        self.publish_progress(now, MissionState::Running);
    }

    /// A step's request ended without DONE: in traded mode an operator's command that
    /// superseded or stopped it is a take-over; otherwise the mission fails.
    fn step_failed(&mut self, now: u64, r: &rt_core::frames::Report) {
        let (o, why) = relayed(r);
        let operator = matches!(why, Detail::Superseded | Detail::Stopped);
        if self.mode == ControlMode::Traded && operator {
            if let Some(run) = &mut self.run {
                run.phase = Phase::Paused;
                run.detail = Detail::OperatorTookOver;
                tracing::info!(
                    "SA: step {} ended by an operator's command ({why}): the operator has control; the mission waits for the hand-back",
                    run.index + 1
                );
            }
            return self.publish_progress(now, MissionState::Paused);
        }
        let state = if why == Detail::PeerMissing {
            MissionState::Aborted
        } else if o == Outcome::Rejected {
            // Refused without motion (a silent camera, a target out of range): the step
            // cannot be done from here, which is "Mission impossible".
            MissionState::Impossible
        } else {
            MissionState::Failed
        };
        let who = r.header.sender;
        self.abort(now, state, o, why, who);
    }
}

fn note_flags(seen: &mut Seen, flags: u32, now: u64) {
    if flags & SENSOR_FLAGS == 0 {
        seen.flagged_since = None;
    } else if seen.flagged_since.is_none() {
        seen.flagged_since = Some(now);
    }
}

fn agent_suffix(who: u32) -> String {
    if who == 0 {
        String::new()
    } else {
        format!(" ({})", agent_name(who))
    }
}

/// The paper's name of an agent id.
pub fn agent_name(id: u32) -> &'static str {
    match id {
        agent::SA => "SA",
        agent::PLMRA => "PLMRA",
        agent::PLARA => "PLARA",
        agent::OLMRA => "OLMRA",
        agent::OLARA => "OLARA",
        agent::SIM_PLANT => "sim plant",
        agent::GATEWAY => "gateway",
        agent::CONSOLE => "console",
        _ => "agent",
    }
}
