//! OLARA, the operative layer of the manipulator (paper §6.2): one fixed-period cycle that
//! reads the position sensors, the effort sensor and the gripper state from CAN, gates the
//! newest commands, runs the movement (target profile or direct velocities), applies the
//! safety rules and sends the joint setpoints and the gripper command to the two arm cards.
//!
//! [`Olara::step`] does, in order: drain CAN receive → gate the waiting commands →
//! supervision (watchdog, cards) → movement → safety (limits) → send `ARM_A_CMD` and
//! `ARM_B_CMD` (every `loop_divider` cycles) → publish the [`ArmState`]. It never
//! allocates, locks or blocks; everything is allocated in [`Olara::new`].
//!
//! Choices made here:
//! - Requests (see [`crate::requests`]): a TARGET is leased and may carry a deadline; it
//!   ends with one report on `arm/report` (DONE when reached, TIMEOUT, REJECTED, ABORTED).
//!   The same TARGET sent again renews the lease without planning again. A lost lease
//!   holds the arm and sets [`status::LEASE_EXPIRED`] until the next motion command.
//! - Target velocities V1..V6: 0 means the joint's configured maximum; a value above the
//!   maximum is clamped to it (not rejected); a negative value is rejected.
//! - Until both arm cards have reported a position, the setpoint is unknown: the layer sends
//!   its commands with the motors disabled, and refuses motion commands. The first
//!   positions become the setpoint, at rest. A RESET after an emergency stop does the same
//!   from the positions measured then (the arm may have moved while disabled).
//! - When the profile has ended on the target and every measured joint is within 0.1° of
//!   it, [`status::TARGET_REACHED`] is set; the mode stays TARGET, holding the target, until
//!   the next command.
//! - While a card reports a fault or a tripped watchdog, the setpoint follows the measured
//!   positions at rest, so that re-enabling the motors holds the arm where it stopped.
//! - Gripper commands are motion commands (refused in ESTOP); the open or close request is
//!   sent in every `ARM_B_CMD` until STOP, ESTOP or the opposite request.

use crate::counters::{CounterValues, LayerCounters};
use crate::io::ArmIo;
use crate::movement::{JointLimits, Joints, Movement, Progress};
use crate::requests::{Arrival, RequestTracker};
use crate::supervision::{COMMANDS_PER_CYCLE, CardMonitor, Rejection, Supervisor, all_finite};
use rt_core::can::map::{self, ArmCard, ArmCmd, Message, gripper_cmd, msg};
use rt_core::can::{CanBus, CanFrame, load::loop_divider};
use rt_core::config::KnowledgeBase;
use rt_core::frames::{
    ARM_JOINTS, ArmCommand, ArmState, Header, arm_cmd, detail, gripper, mode, outcome, status,
};
use std::sync::Arc;

/// TARGET_REACHED tolerance on every joint: 0.1° (rad).
pub const REACHED_TOLERANCE: f64 = 0.1 * std::f64::consts::PI / 180.0;

/// Time constant of the low-pass filter on the differenced joint velocity (s).
pub const VELOCITY_FILTER_TAU: f64 = 0.01;

/// At most this many CAN frames are drained per cycle (the rest wait for the next one).
pub const MAX_RX_PER_CYCLE: usize = 128;

/// The operative layer of the manipulator.
pub struct Olara {
    sender: u32,
    period_ns: u64,
    divider: u64,
    supervisor: Supervisor,
    requests: RequestTracker,
    lease_expired: bool,
    movement: Movement,
    limits: JointLimits,
    cards: [CardMonitor; 2],
    q_meas: Joints,
    q_prev: Joints,
    qd_est: Joints,
    last_rx_ns: [Option<u64>; 2],
    hard_stop: u8,
    gripper_state: u32,
    gripper_cmd: u8,
    wrench: [f64; 6],
    qd_ref: Joints,
    request_id: u64,
    reached: bool,
    initialized: bool,
    at_limit: u8,
    stop_now: bool,
    /// A target is paused because a card is silent or faulted: the joints hold until both
    /// cards answer again, then the profile is planned anew from where they are.
    card_hold: bool,
    /// V1..V6 of the current target (to plan it again after a hold).
    target_v: Joints,
    cycle: u64,
    can_counter: [u8; 2],
    values: CounterValues,
    shared: Arc<LayerCounters>,
    state: ArmState,
}

impl Olara {
    /// Builds the layer from the knowledge base (rate `agents.olara.rate_hz`, limits of
    /// `arm`, safety limits); all memory it uses is allocated here.
    pub fn new(kb: &KnowledgeBase) -> Self {
        let rate_hz = kb.arm_rate_hz();
        let period_ns = (1e9 / rate_hz).round() as u64;
        let dt = period_ns as f64 * 1e-9;
        let divider = u64::from(
            loop_divider(&msg::ARM_A_CMD, rate_hz).max(loop_divider(&msg::ARM_B_CMD, rate_hz)),
        );
        let limits = JointLimits::from_config(&kb.arm);
        let card_period = divider * period_ns;
        let mut q0 = [0.0; ARM_JOINTS];
        for (k, q) in q0.iter_mut().enumerate() {
            *q = 0.0f64.clamp(limits.q_min[k], limits.q_max[k]);
        }
        Self {
            sender: kb.agents.olara.id,
            period_ns,
            divider,
            supervisor: Supervisor::new(kb.safety.command_watchdog, kb.safety.command_max_age),
            requests: RequestTracker::new(kb.agents.olara.id, kb.safety.target_lease),
            lease_expired: false,
            movement: Movement::new(limits, dt, q0),
            limits,
            cards: [CardMonitor::new(card_period), CardMonitor::new(card_period)],
            q_meas: [0.0; ARM_JOINTS],
            q_prev: [0.0; ARM_JOINTS],
            qd_est: [0.0; ARM_JOINTS],
            last_rx_ns: [None; 2],
            hard_stop: 0,
            gripper_state: gripper::UNKNOWN,
            gripper_cmd: gripper_cmd::HOLD,
            wrench: [0.0; 6],
            qd_ref: [0.0; ARM_JOINTS],
            request_id: 0,
            reached: false,
            initialized: false,
            at_limit: 0,
            stop_now: false,
            card_hold: false,
            target_v: [0.0; ARM_JOINTS],
            cycle: 0,
            can_counter: [0; 2],
            values: CounterValues::default(),
            shared: Arc::new(LayerCounters::default()),
            state: ArmState::default(),
        }
    }

    /// The counters shared with the status publisher.
    pub fn counters(&self) -> Arc<LayerCounters> {
        Arc::clone(&self.shared)
    }

    /// The cycle period (ns).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Send `ARM_x_CMD` every this many cycles (`can::load::loop_divider`).
    pub fn divider(&self) -> u64 {
        self.divider
    }

    /// The state published by the last step.
    pub fn state(&self) -> &ArmState {
        &self.state
    }

    /// The counters as the last step left them.
    pub fn counter_values(&self) -> CounterValues {
        self.values
    }

    /// Why the last rejected command was rejected.
    pub fn last_rejection(&self) -> Option<Rejection> {
        self.supervisor.last_rejection()
    }

    /// One cycle at time `now_ns` (see the module documentation for the order).
    pub fn step(&mut self, now_ns: u64, bus: &mut impl CanBus, io: &mut impl ArmIo) {
        self.receive(now_ns, bus);
        let cards_ok = self.cards_ok(now_ns);
        for _ in 0..COMMANDS_PER_CYCLE {
            match io.next_command() {
                Some(cmd) => self.command(now_ns, &cmd, cards_ok),
                None => break,
            }
        }
        self.supervise(now_ns, cards_ok);
        self.move_joints(now_ns);
        if self.stop_now || self.cycle.is_multiple_of(self.divider) {
            self.send(bus, self.initialized && !self.supervisor.estop_latched());
        }
        self.stop_now = false;
        self.publish(now_ns, io);
        self.cycle += 1;
    }

    /// Sends the final commands with the motors disabled (end of the loop).
    pub fn shutdown(&mut self, bus: &mut impl CanBus) {
        self.gripper_cmd = gripper_cmd::HOLD;
        self.movement.hold();
        self.send(bus, false);
        self.shared.store(&self.values);
    }

    fn receive(&mut self, now_ns: u64, bus: &mut impl CanBus) {
        for _ in 0..MAX_RX_PER_CYCLE {
            let frame = match bus.try_recv() {
                Ok(Some(f)) => f,
                Ok(None) => break,
                Err(_) => {
                    self.values.can_errors += 1;
                    break;
                }
            };
            self.values.can_rx += 1;
            match map::decode(&frame) {
                Ok(Message::ArmState(s)) => self.card_state(now_ns, &s),
                Ok(Message::EffortForce(f)) => self.wrench[..3].copy_from_slice(&f.f),
                Ok(Message::EffortTorque(t)) => self.wrench[3..].copy_from_slice(&t.t),
                Ok(_) => {} // Another loop's traffic on the shared bus.
                Err(_) => self.values.can_errors += 1,
            }
        }
    }

    fn card_state(&mut self, now_ns: u64, s: &map::ArmStateMsg) {
        let c = match s.card {
            ArmCard::A => 0,
            ArmCard::B => 1,
        };
        if !s.q.iter().all(|q| q.is_finite()) {
            self.values.can_errors += 1;
            return;
        }
        self.cards[c].seen(now_ns, s.fault || s.watchdog_tripped);
        let first = s.card.first_joint();
        let k = first..first + 3;
        self.q_prev[k.clone()].copy_from_slice(&self.q_meas[k.clone()]);
        self.q_meas[k.clone()].copy_from_slice(&s.q);
        if let Some(t0) = self.last_rx_ns[c] {
            let dt = now_ns.saturating_sub(t0) as f64 * 1e-9;
            if dt > 0.0 {
                let beta = dt / (VELOCITY_FILTER_TAU + dt);
                for j in k {
                    let raw = (self.q_meas[j] - self.q_prev[j]) / dt;
                    self.qd_est[j] += beta * (raw - self.qd_est[j]);
                }
            }
        }
        self.last_rx_ns[c] = Some(now_ns);
        let bits = (s.hard_stop & 0x7) << first;
        let mask = 0x7 << first;
        self.hard_stop = (self.hard_stop & !mask) | bits;
        if s.card == ArmCard::B {
            self.gripper_state = u32::from(s.gripper_state);
        }
    }

    fn cards_ok(&mut self, now_ns: u64) -> bool {
        let mut ok = true;
        for c in &mut self.cards {
            if c.silent(now_ns) || c.fault() {
                ok = false;
            }
        }
        ok
    }

    /// Ends the running request with its report: the measured joints and their largest
    /// distance from the target.
    fn finish(&mut self, now_ns: u64, outcome: u32, why: u32) {
        if !self.requests.is_active() {
            return; // every direct-mode command passes here: nothing to end
        }
        let t = self.movement.target();
        let error = (0..ARM_JOINTS)
            .map(|k| (self.q_meas[k] - t[k]).abs())
            .fold(0.0, f64::max);
        self.requests.end(now_ns, outcome, why, self.q_meas, error);
    }

    /// The layer's check of a command's fields, then the supervisor's gate.
    fn command(&mut self, now_ns: u64, cmd: &ArmCommand, cards_ok: bool) {
        let arrival = if cmd.kind == arm_cmd::TARGET {
            self.requests.classify(&cmd.header, cmd.request_id)
        } else {
            Arrival::New
        };
        if arrival == Arrival::Ended {
            return;
        }
        let renewal = arrival == Arrival::Renewal
            && self.supervisor.mode() == mode::TARGET
            && cmd.q == *self.movement.target();
        let ready = cards_ok && self.initialized;
        let (motion, validity) = match cmd.kind {
            arm_cmd::NONE => return,
            arm_cmd::VELOCITY => (true, self.check_velocity(&cmd.qd)),
            arm_cmd::TARGET => (true, self.check_target(&cmd.q, &cmd.v_max)),
            arm_cmd::STOP | arm_cmd::ESTOP | arm_cmd::RESET => (false, Ok(())),
            arm_cmd::GRIPPER_OPEN | arm_cmd::GRIPPER_CLOSE => (true, Ok(())),
            k => (false, Err(Rejection::UnknownKind(k))),
        };
        let mut verdict =
            validity.and_then(|()| self.supervisor.check(now_ns, &cmd.header, motion, ready));
        if verdict.is_ok() && cmd.kind == arm_cmd::TARGET && !renewal {
            let v = self.target_velocities(&cmd.v_max);
            self.target_v = v;
            verdict = self
                .movement
                .start_target(&cmd.q, &v)
                .map_err(|_| Rejection::NoProfile);
        }
        if let Err(r) = verdict {
            self.supervisor.reject(r);
            if cmd.kind == arm_cmd::TARGET {
                self.requests
                    .rejected(&cmd.header, cmd.request_id, cmd.kind, r);
            }
            return;
        }
        self.supervisor.accept(&cmd.header);
        if motion {
            self.lease_expired = false;
        }
        match cmd.kind {
            arm_cmd::TARGET if arrival == Arrival::Renewal => {
                // Same request: renew its lease; a changed target was planned above.
                self.requests.renew(now_ns, &cmd.header);
                if !renewal {
                    self.supervisor.target();
                    self.reached = false;
                }
            }
            arm_cmd::VELOCITY => {
                self.finish(now_ns, outcome::ABORTED, detail::SUPERSEDED);
                self.supervisor.direct(now_ns, cmd.header.stamp_ns);
                self.qd_ref = cmd.qd;
                self.request_id = cmd.request_id;
                self.reached = false;
            }
            arm_cmd::TARGET => {
                self.requests.start(
                    now_ns,
                    &cmd.header,
                    cmd.request_id,
                    cmd.kind,
                    cmd.deadline_ns,
                );
                self.supervisor.target();
                self.request_id = cmd.request_id;
                self.reached = false;
            }
            arm_cmd::STOP => {
                self.finish(now_ns, outcome::ABORTED, detail::STOPPED);
                self.supervisor.stop();
                self.movement.hold();
                self.gripper_cmd = gripper_cmd::HOLD;
                self.stop_now = true;
            }
            arm_cmd::ESTOP => {
                self.finish(now_ns, outcome::ABORTED, detail::STOPPED);
                self.supervisor.estop();
                self.movement.hold();
                self.gripper_cmd = gripper_cmd::HOLD;
                self.stop_now = true;
            }
            arm_cmd::RESET => {
                let was_latched = self.supervisor.estop_latched();
                self.supervisor.reset();
                if was_latched && self.initialized {
                    self.movement.reset_to(self.q_meas);
                }
            }
            arm_cmd::GRIPPER_OPEN => self.gripper_cmd = gripper_cmd::OPEN,
            arm_cmd::GRIPPER_CLOSE => self.gripper_cmd = gripper_cmd::CLOSE,
            _ => {}
        }
    }

    fn check_velocity(&self, qd: &Joints) -> Result<(), Rejection> {
        all_finite(qd)?;
        for (k, v) in qd.iter().enumerate() {
            if v.abs() > self.limits.v_max[k] {
                return Err(Rejection::OutOfRange);
            }
        }
        Ok(())
    }

    fn check_target(&self, q: &Joints, v_max: &Joints) -> Result<(), Rejection> {
        all_finite(q)?;
        all_finite(v_max)?;
        if !self.limits.contains(q) || v_max.iter().any(|v| *v < 0.0) {
            return Err(Rejection::OutOfRange);
        }
        Ok(())
    }

    /// V1..V6 of a target: 0 → the configured maximum, above it → clamped to it.
    fn target_velocities(&self, v: &Joints) -> Joints {
        let mut out = self.limits.v_max;
        for (k, o) in out.iter_mut().enumerate() {
            if v[k] > 0.0 {
                *o = v[k].min(self.limits.v_max[k]);
            }
        }
        out
    }

    fn supervise(&mut self, now_ns: u64, cards_ok: bool) {
        if self.supervisor.tick(now_ns) {
            self.movement.hold();
            self.stop_now = true;
        }
        if let Some((outcome, why)) = self.requests.expired(now_ns) {
            self.finish(now_ns, outcome, why);
            self.supervisor.force_stop();
            self.movement.hold();
            self.lease_expired = why == detail::LEASE_EXPIRED;
            self.stop_now = true;
        }
        if !self.initialized && self.cards[0].heard() && self.cards[1].heard() {
            self.movement.reset_to(self.q_meas);
            self.initialized = true;
        }
        let hold = !cards_ok && self.supervisor.mode() == mode::TARGET;
        if hold && !self.card_hold {
            self.movement.hold();
            self.stop_now = true;
        }
        if !hold && self.card_hold && self.supervisor.mode() == mode::TARGET {
            // The cards answer again: plan the target anew from the measured joints.
            let (target, v) = (*self.movement.target(), self.target_v);
            self.movement.reset_to(self.q_meas);
            if self.movement.start_target(&target, &v).is_err() {
                self.finish(now_ns, outcome::ABORTED, detail::NO_PROFILE);
                self.supervisor.force_stop();
                self.stop_now = true;
            }
        }
        self.card_hold = hold;
        if !cards_ok && self.supervisor.mode() == mode::DIRECT {
            self.supervisor.force_stop();
            self.movement.hold();
            self.stop_now = true;
        }
        if self.initialized && self.cards.iter().any(CardMonitor::fault) {
            // A faulted or tripped card holds its joints where they are: follow them, so
            // that re-enabling does not pull the arm back to an old setpoint.
            self.movement.reset_to(self.q_meas);
        }
    }

    fn move_joints(&mut self, now_ns: u64) {
        self.at_limit = 0;
        match self.supervisor.mode() {
            mode::DIRECT => self.at_limit = self.movement.step_direct(&self.qd_ref),
            mode::TARGET if self.card_hold => self.movement.hold(),
            mode::TARGET => {
                let progress = match self.movement.step_target() {
                    Ok(p) => p,
                    Err(_) => {
                        self.finish(now_ns, outcome::ABORTED, detail::NO_PROFILE);
                        self.supervisor.force_stop();
                        self.stop_now = true;
                        return;
                    }
                };
                if progress == Progress::Finished && !self.reached {
                    let t = self.movement.target();
                    self.reached =
                        (0..ARM_JOINTS).all(|k| (self.q_meas[k] - t[k]).abs() < REACHED_TOLERANCE);
                    if self.reached {
                        self.finish(now_ns, outcome::DONE, detail::NONE);
                    }
                }
            }
            _ => self.movement.hold(),
        }
    }

    fn send(&mut self, bus: &mut impl CanBus, enable: bool) {
        let sp = *self.movement.setpoint();
        let q = if self.initialized { sp.q } else { self.q_meas };
        for (c, card) in ArmCard::ALL.into_iter().enumerate() {
            let first = card.first_joint();
            let mut jq = [0.0; 3];
            jq.copy_from_slice(&q[first..first + 3]);
            let m = ArmCmd {
                card,
                q: jq,
                enable,
                gripper_cmd: if card == ArmCard::B && enable {
                    self.gripper_cmd
                } else {
                    gripper_cmd::HOLD
                },
                counter: self.can_counter[c],
            };
            self.can_counter[c] = map::next_counter(self.can_counter[c]);
            self.transmit(bus, m.encode());
        }
    }

    fn transmit(&mut self, bus: &mut impl CanBus, frame: Result<CanFrame, map::CanMapError>) {
        match frame {
            Ok(f) if bus.send(&f).is_ok() => self.values.can_tx += 1,
            _ => self.values.can_errors += 1,
        }
    }

    fn publish(&mut self, now_ns: u64, io: &mut impl ArmIo) {
        let sp = *self.movement.setpoint();
        let mode = self.supervisor.mode();
        let mut flags = self.supervisor.flags();
        if self.cards.iter_mut().any(|c| c.silent(now_ns)) {
            flags |= status::CARD_SILENT;
        }
        if self.cards.iter().any(|c| c.fault()) {
            flags |= status::CARD_FAULT;
        }
        if self.reached && mode == mode::TARGET {
            flags |= status::TARGET_REACHED;
        }
        if self.at_limit != 0 || self.hard_stop != 0 {
            flags |= status::AT_LIMIT;
        }
        if self.lease_expired {
            flags |= status::LEASE_EXPIRED;
        }
        let seq = self.state.header.seq + 1;
        self.state = ArmState {
            header: Header::new(self.sender, seq, now_ns),
            q: self.q_meas,
            qd: self.qd_est,
            q_cmd: sp.q,
            qd_cmd: sp.qd,
            q_target: *self.movement.target(),
            wrench: self.wrench,
            gripper: self.gripper_state,
            mode,
            flags,
            _reserved: 0,
            rejected: self.supervisor.rejected(),
            last_cmd_seq: self.supervisor.last_cmd_seq(),
            request_id: self.request_id,
        };
        io.publish_state(&self.state);
        self.requests.drain(now_ns, |r| io.publish_report(r));
        self.values.rejected = self.supervisor.rejected();
        self.values.steps += 1;
        self.values.mode = mode;
        self.values.flags = flags;
        self.shared.store(&self.values);
    }
}
