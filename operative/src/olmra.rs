//! OLMRA, the operative layer of the mobile base (paper §6.1): one fixed-period cycle that
//! reads the wheel encoders and the sonar belt from CAN and the laser from its service,
//! computes the odometry (eq. 3-7), gates the newest commands, drives directly or
//! navigates to a target avoiding obstacles, applies the safety filter and sends the wheel
//! speeds to the base card.
//!
//! [`Olmra::step`] does, in order: drain CAN receive → laser → gate the waiting commands →
//! supervision (watchdog, card) → direct velocity or navigation → safety filter
//! (proximity, immediate stops) → wheel speeds (curvature-keeping clamp, rate limit) →
//! send `BASE_CMD` (every `loop_divider` cycles, and at once on an immediate stop) →
//! publish the [`BaseState`] (and the sonar belt when complete). It never allocates,
//! locks or blocks; everything is allocated in [`Olmra::new`].
//!
//! Choices made here:
//! - Requests (see [`crate::requests`]): a TARGET is leased and may carry a deadline; it
//!   ends with one report on `base/report` (DONE, TIMEOUT, OBSTACLE after
//!   [`BLOCKED_GIVE_UP`] s without a free direction, REJECTED, ABORTED). A lost lease
//!   stops the base and sets [`status::LEASE_EXPIRED`] until the next motion command.
//! - TARGET: when the navigation reports the target reached, [`status::TARGET_REACHED`] is
//!   set and the mode stays TARGET at zero velocity, holding the target and its request id,
//!   until the next command. The speed limit of a target command: 0 means
//!   `navigation.v_max`, a larger value is clamped to it, a negative one is rejected.
//! - Immediate stops (the wheel commands go to zero in the same cycle, without the rate
//!   limit): watchdog, STOP, ESTOP, a silent or faulted card, an obstacle within
//!   `proximity_stop` in the direction of motion, the target reached. The base card and the
//!   wheels then decelerate physically.
//! - The navigator keeps its own velocity reference for its acceleration limits; it is set
//!   from the wheel commands only when navigation takes over (a new target) and after the
//!   wheels were stopped under it (an immediate stop, a card hold). Syncing it every cycle
//!   would feed the proximity scaling back into it: scaled by s < 1 each cycle, the ramp
//!   collapses to v ≈ s·a·dt/(1 − s) (about 1 cm/s) beside a wall instead of s·v.
//! - The card's `WatchdogTripped` bit counts as a card fault, but the layer keeps sending
//!   `Enable = 1` (with zero speed) outside ESTOP: that is what re-arms a tripped card.

use crate::counters::{CounterValues, LayerCounters};
use crate::io::BaseIo;
use crate::navigation::{NavState, Navigator, ObstacleSet};
use crate::requests::{Arrival, RequestTracker};
use crate::sensing::{LaserMemory, SonarBelt, proximity, sonar_points};
use crate::supervision::{COMMANDS_PER_CYCLE, CardMonitor, Rejection, Supervisor, all_finite};
use rt_core::can::map::{self, BaseCmd, Message, msg};
use rt_core::can::{CanBus, load::loop_divider};
use rt_core::config::{BaseGeometry, KnowledgeBase, LaserConfig, SafetyLimits, SonarConfig};
use rt_core::frames::{
    BaseCommand, BaseState, Header, SonarRing, base_cmd, detail, mode, outcome, status,
};
use rt_core::odometry::{Odometry, Pose2, wrap_angle};
use std::f64::consts::TAU;
use std::sync::Arc;

/// At most this many CAN frames are drained per cycle (the rest wait for the next one).
pub const MAX_RX_PER_CYCLE: usize = 128;

/// An encoder increment implying a wheel speed above this multiple of the wheel speed
/// limit is taken as a counter reset, not as motion.
pub const ENCODER_JUMP_FACTOR: f64 = 3.0;

/// The shortest interval the jump check assumes between two encoder frames (s). Frames are
/// stamped on receipt, and after a stall of the host or the bus two frames that the card
/// sent far apart arrive back to back: the check must not mistake that motion for a
/// counter reset (this VM stalls for up to ~100 ms).
pub const ENCODER_STALL_TOLERANCE: f64 = 0.25;

/// A target whose way stays blocked (no free direction) for this long ends with outcome
/// OBSTACLE and the base stops (s).
pub const BLOCKED_GIVE_UP: f64 = 10.0;

/// The operative layer of the mobile base.
pub struct Olmra {
    sender: u32,
    period_ns: u64,
    dt: f64,
    divider: u64,
    geometry: BaseGeometry,
    sonar_cfg: SonarConfig,
    laser_cfg: LaserConfig,
    safety: SafetyLimits,
    v_max: f64,
    omega_max: f64,
    rad_per_tick: f64,
    supervisor: Supervisor,
    requests: RequestTracker,
    lease_expired: bool,
    blocked_since_ns: Option<u64>,
    card: CardMonitor,
    status_fault: bool,
    odometry: Odometry,
    last_enc: Option<(u64, i32, i32)>,
    wheel_meas: (f64, f64),
    belt: SonarBelt,
    ring_ready: bool,
    laser: LaserMemory,
    obstacles: ObstacleSet,
    navigator: Navigator,
    cmd_v: f64,
    cmd_omega: f64,
    target: Pose2,
    target_speed: f64,
    request_id: u64,
    reached: bool,
    blocked: bool,
    proximity_stop: bool,
    nearest: f64,
    wheel_cmd: (f64, f64),
    /// The navigator's velocity reference must be set from the wheel commands before its
    /// next step: it takes over (a new target) or the wheels were stopped under it.
    nav_resync: bool,
    stop_now: bool,
    /// A target is paused because a card is silent or faulted: zero speed until it answers
    /// again, then navigation resumes (a transient stall must not abandon the target).
    card_hold: bool,
    cycle: u64,
    can_counter: u8,
    values: CounterValues,
    shared: Arc<LayerCounters>,
    state: BaseState,
    ring: SonarRing,
}

impl Olmra {
    /// Builds the layer from the knowledge base (rate `agents.olmra.rate_hz`, geometry,
    /// sensors, safety and navigation parameters), starting at `initial` in R_A; all memory
    /// it uses is allocated here.
    pub fn new(kb: &KnowledgeBase, initial: Pose2) -> Self {
        let rate_hz = kb.base_rate_hz();
        let period_ns = (1e9 / rate_hz).round() as u64;
        let divider = u64::from(loop_divider(&msg::BASE_CMD, rate_hz));
        let initial = Pose2 {
            theta: wrap_angle(initial.theta),
            ..initial
        };
        Self {
            sender: kb.agents.olmra.id,
            period_ns,
            dt: period_ns as f64 * 1e-9,
            divider,
            geometry: kb.base.clone(),
            sonar_cfg: kb.sonar.clone(),
            laser_cfg: kb.laser.clone(),
            safety: kb.safety.clone(),
            v_max: kb.navigation.v_max,
            omega_max: kb.navigation.omega_max,
            rad_per_tick: TAU / f64::from(kb.base.encoder_ticks_per_rev.max(1)),
            supervisor: Supervisor::new(kb.safety.command_watchdog, kb.safety.command_max_age),
            requests: RequestTracker::new(kb.agents.olmra.id, kb.safety.target_lease),
            lease_expired: false,
            blocked_since_ns: None,
            card: CardMonitor::new(divider * period_ns),
            status_fault: false,
            odometry: Odometry::new(&kb.base, initial),
            last_enc: None,
            wheel_meas: (0.0, 0.0),
            belt: SonarBelt::new(kb.sonar.range_max),
            ring_ready: false,
            laser: LaserMemory::new(&kb.laser),
            obstacles: ObstacleSet::new(),
            navigator: Navigator::new(&kb.navigation, &kb.base, &kb.safety),
            cmd_v: 0.0,
            cmd_omega: 0.0,
            target: initial,
            target_speed: kb.navigation.v_max,
            request_id: 0,
            reached: false,
            blocked: false,
            proximity_stop: false,
            nearest: f64::INFINITY,
            wheel_cmd: (0.0, 0.0),
            nav_resync: true,
            stop_now: false,
            card_hold: false,
            cycle: 0,
            can_counter: 0,
            values: CounterValues::default(),
            shared: Arc::new(LayerCounters::default()),
            state: BaseState::default(),
            ring: SonarRing::default(),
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

    /// Send `BASE_CMD` every this many cycles (`can::load::loop_divider`).
    pub fn divider(&self) -> u64 {
        self.divider
    }

    /// The state published by the last step.
    pub fn state(&self) -> &BaseState {
        &self.state
    }

    /// The odometry pose.
    pub fn pose(&self) -> Pose2 {
        self.odometry.pose()
    }

    /// The obstacle points (R_B) used by the last step.
    pub fn obstacles(&self) -> &ObstacleSet {
        &self.obstacles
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
    pub fn step(&mut self, now_ns: u64, bus: &mut impl CanBus, io: &mut impl BaseIo) {
        self.receive(now_ns, bus);
        let (pose, laser_cfg, laser) = (self.odometry.pose(), &self.laser_cfg, &mut self.laser);
        io.newest_laser(|scan| {
            laser.update(laser_cfg, scan, pose, now_ns);
        });
        let cards_ok = self.card_ok(now_ns);
        for _ in 0..COMMANDS_PER_CYCLE {
            match io.next_command() {
                Some(cmd) => self.command(now_ns, &cmd, cards_ok),
                None => break,
            }
        }
        if self.supervisor.tick(now_ns) {
            self.stop_now = true;
        }
        if let Some((outcome, why)) = self.requests.expired(now_ns) {
            self.end_target(now_ns, outcome, why);
        }
        let hold = !cards_ok && self.supervisor.mode() == mode::TARGET;
        if hold && !self.card_hold {
            self.stop_now = true;
        }
        self.card_hold = hold;
        if !cards_ok && self.supervisor.mode() == mode::DIRECT {
            self.supervisor.force_stop();
            self.stop_now = true;
        }
        self.perceive(now_ns);
        let (v, omega) = self.motion(now_ns);
        self.wheels(v, omega);
        if self.stop_now || self.cycle.is_multiple_of(self.divider) {
            self.send(bus, !self.supervisor.estop_latched());
        }
        self.stop_now = false;
        self.publish(now_ns, io);
        self.cycle += 1;
    }

    /// Sends the final wheel command with the motors disabled (end of the loop).
    pub fn shutdown(&mut self, bus: &mut impl CanBus) {
        self.wheel_cmd = (0.0, 0.0);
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
                Ok(Message::BaseEnc(e)) => self.encoders(now_ns, e.ticks_left, e.ticks_right),
                Ok(Message::BaseStatus(s)) => {
                    self.status_fault = s.fault || s.watchdog_tripped;
                    self.card.set_fault(self.status_fault);
                }
                Ok(Message::Sonar(s)) => {
                    if self.belt.block(s.block, &s.ranges) {
                        self.ring_ready = true;
                    }
                }
                Ok(_) => {} // Another loop's traffic on the shared bus.
                Err(_) => self.values.can_errors += 1,
            }
        }
    }

    /// Odometry from the encoder counts, and the measured wheel speeds. An increment
    /// faster than [`ENCODER_JUMP_FACTOR`] × the wheel speed limit (a card that restarted
    /// its counters, a corrupted frame) is not integrated: it only resets the reference.
    fn encoders(&mut self, now_ns: u64, left: i32, right: i32) {
        self.card.seen(now_ns, self.status_fault);
        if let Some((t0, l0, r0)) = self.last_enc {
            let dt = now_ns.saturating_sub(t0) as f64 * 1e-9;
            let (dl, dr) = (left.wrapping_sub(l0), right.wrapping_sub(r0));
            let (wl, wr) = (
                f64::from(dl) * self.rad_per_tick,
                f64::from(dr) * self.rad_per_tick,
            );
            let limit = ENCODER_JUMP_FACTOR
                * self.geometry.wheel_speed_max
                * dt.max(ENCODER_STALL_TOLERANCE);
            if wl.abs() > limit || wr.abs() > limit {
                self.values.can_errors += 1;
            } else {
                let r = self.geometry.wheel_radius;
                self.odometry.step(wl * r, wr * r);
                if dt > 0.5 * self.dt {
                    self.wheel_meas = (wr / dt, wl / dt);
                }
            }
        }
        self.last_enc = Some((now_ns, left, right));
    }

    fn card_ok(&mut self, now_ns: u64) -> bool {
        !self.card.silent(now_ns) && !self.card.fault()
    }

    /// Ends the running target (lease expired, deadline passed, blocked for good) with
    /// `outcome` and `why`; the base stops at once.
    fn end_target(&mut self, now_ns: u64, outcome: u32, why: u32) {
        self.finish(now_ns, outcome, why);
        self.supervisor.force_stop();
        self.lease_expired = why == detail::LEASE_EXPIRED;
        self.stop_now = true;
    }

    /// Ends the running request with its report: the odometry pose and its distance
    /// from the target.
    fn finish(&mut self, now_ns: u64, outcome: u32, why: u32) {
        self.blocked_since_ns = None;
        if !self.requests.is_active() {
            return; // every direct-mode command passes here: nothing to end
        }
        let p = self.odometry.pose();
        let error = (p.x - self.target.x).hypot(p.y - self.target.y);
        let result = [p.x, p.y, p.theta, 0.0, 0.0, 0.0];
        self.requests.end(now_ns, outcome, why, result, error);
    }

    /// The layer's check of a command's fields, then the supervisor's gate.
    fn command(&mut self, now_ns: u64, cmd: &BaseCommand, cards_ok: bool) {
        let arrival = if cmd.kind == base_cmd::TARGET {
            self.requests.classify(&cmd.header, cmd.request_id)
        } else {
            Arrival::New
        };
        if arrival == Arrival::Ended {
            return;
        }
        let (motion, validity) = match cmd.kind {
            base_cmd::NONE => return,
            base_cmd::VELOCITY => (true, self.check_velocity(cmd.v, cmd.omega)),
            base_cmd::TARGET => (true, check_target(&cmd.target, cmd.max_speed)),
            base_cmd::STOP | base_cmd::ESTOP | base_cmd::RESET => (false, Ok(())),
            k => (false, Err(Rejection::UnknownKind(k))),
        };
        if let Err(r) = self
            .supervisor
            .gate(now_ns, &cmd.header, motion, cards_ok, validity)
        {
            if cmd.kind == base_cmd::TARGET {
                self.requests
                    .rejected(&cmd.header, cmd.request_id, cmd.kind, r);
            }
            return;
        }
        if motion {
            self.lease_expired = false;
        }
        match cmd.kind {
            base_cmd::TARGET if arrival == Arrival::Renewal => {
                self.requests.renew(now_ns, &cmd.header);
                let same = cmd.target[0] == self.target.x
                    && cmd.target[1] == self.target.y
                    && wrap_angle(cmd.target[2]) == self.target.theta;
                if !same && self.supervisor.mode() == mode::TARGET {
                    self.set_target(cmd);
                }
            }
            base_cmd::VELOCITY => {
                self.finish(now_ns, outcome::ABORTED, detail::SUPERSEDED);
                self.supervisor.direct(now_ns, cmd.header.stamp_ns);
                self.cmd_v = cmd.v;
                self.cmd_omega = cmd.omega;
                self.request_id = cmd.request_id;
                self.reached = false;
                self.blocked = false;
            }
            base_cmd::TARGET => {
                self.requests.start(
                    now_ns,
                    &cmd.header,
                    cmd.request_id,
                    cmd.kind,
                    cmd.deadline_ns,
                );
                self.supervisor.target();
                self.set_target(cmd);
            }
            base_cmd::STOP => {
                self.finish(now_ns, outcome::ABORTED, detail::STOPPED);
                self.supervisor.stop();
                self.stop_now = true;
            }
            base_cmd::ESTOP => {
                self.finish(now_ns, outcome::ABORTED, detail::STOPPED);
                self.supervisor.estop();
                self.stop_now = true;
            }
            base_cmd::RESET => self.supervisor.reset(),
            _ => {}
        }
    }

    /// Takes the target, speed limit and request id of an accepted TARGET command and
    /// hands the target to the navigation.
    fn set_target(&mut self, cmd: &BaseCommand) {
        self.target = Pose2 {
            x: cmd.target[0],
            y: cmd.target[1],
            theta: wrap_angle(cmd.target[2]),
        };
        self.target_speed = if cmd.max_speed > 0.0 {
            cmd.max_speed.min(self.v_max)
        } else {
            self.v_max
        };
        self.request_id = cmd.request_id;
        self.reached = false;
        self.blocked = false;
        self.blocked_since_ns = None;
        self.navigator.reset();
        self.nav_resync = true;
    }

    fn check_velocity(&self, v: f64, omega: f64) -> Result<(), Rejection> {
        all_finite(&[v, omega])?;
        if v.abs() > self.v_max || omega.abs() > self.omega_max {
            return Err(Rejection::OutOfRange);
        }
        Ok(())
    }

    /// Obstacle points of this cycle (sonar belt and laser, R_B) and the nearest one.
    fn perceive(&mut self, now_ns: u64) {
        self.obstacles.clear();
        let laser_fresh = !self.laser.stale(now_ns);
        sonar_points(
            &self.sonar_cfg,
            self.belt.ranges(),
            laser_fresh,
            &mut self.obstacles,
        );
        self.laser
            .points_into(self.odometry.pose(), now_ns, &mut self.obstacles);
        self.nearest = self.obstacles.nearest_to_outline(&self.geometry);
    }

    /// The requested body velocity of the mode, after the proximity rule.
    fn motion(&mut self, now_ns: u64) -> (f64, f64) {
        self.blocked = false;
        let (v, omega) = match self.supervisor.mode() {
            mode::DIRECT => (self.cmd_v, self.cmd_omega),
            mode::TARGET if !self.reached && !self.card_hold => {
                if self.nav_resync {
                    let (v0, w0) = self.body_command();
                    self.navigator.sync_velocity(v0, w0);
                    self.nav_resync = false;
                }
                let nav = self.navigator.step(
                    self.odometry.pose(),
                    self.target,
                    &self.obstacles,
                    self.dt,
                );
                match nav.state {
                    NavState::Reached => {
                        self.reached = true;
                        self.stop_now = true;
                        self.finish(now_ns, outcome::DONE, detail::NONE);
                        (0.0, 0.0)
                    }
                    NavState::Blocked => {
                        self.blocked = true;
                        let since = *self.blocked_since_ns.get_or_insert(now_ns);
                        if now_ns.saturating_sub(since) as f64 * 1e-9 > BLOCKED_GIVE_UP {
                            self.end_target(now_ns, outcome::OBSTACLE, detail::BLOCKED);
                            (0.0, 0.0)
                        } else {
                            (nav.v, nav.omega)
                        }
                    }
                    NavState::Driving | NavState::Turning => {
                        self.blocked_since_ns = None;
                        let k = if nav.v.abs() > self.target_speed {
                            self.target_speed / nav.v.abs()
                        } else {
                            1.0
                        };
                        (nav.v * k, nav.omega)
                    }
                }
            }
            _ => (0.0, 0.0),
        };
        let p = proximity(&self.geometry, &self.safety, &self.obstacles, v, omega);
        self.proximity_stop = p.stop;
        if p.stop && self.wheel_cmd != (0.0, 0.0) {
            self.stop_now = true;
        }
        (v * p.scale, omega * p.scale)
    }

    /// The body velocity of the current wheel commands.
    fn body_command(&self) -> (f64, f64) {
        let (r, l) = (self.geometry.wheel_radius, self.geometry.half_track);
        let (wr, wl) = self.wheel_cmd;
        (r * (wr + wl) / 2.0, r * (wr - wl) / (2.0 * l))
    }

    /// Wheel speeds ω_R = (v + ω·L)/r, ω_L = (v − ω·L)/r, scaled together to the wheel speed
    /// limit and rate-limited by the wheel acceleration limit (not on an immediate stop).
    fn wheels(&mut self, v: f64, omega: f64) {
        let (r, l) = (self.geometry.wheel_radius, self.geometry.half_track);
        let mut wr = (v + omega * l) / r;
        let mut wl = (v - omega * l) / r;
        let m = wr.abs().max(wl.abs());
        let max = self.geometry.wheel_speed_max;
        if m > max {
            wr *= max / m;
            wl *= max / m;
        }
        if !(wr.is_finite() && wl.is_finite()) {
            (wr, wl) = (0.0, 0.0);
        }
        let immediate = self.stop_now
            || !self.supervisor.is_moving_mode()
            || self.proximity_stop
            || self.reached;
        if immediate {
            self.wheel_cmd = (0.0, 0.0);
            self.nav_resync = true;
            return;
        }
        let (dr, dl) = (wr - self.wheel_cmd.0, wl - self.wheel_cmd.1);
        let step = self.geometry.wheel_accel_max * self.dt;
        let big = dr.abs().max(dl.abs());
        let k = if big > step { step / big } else { 1.0 };
        self.wheel_cmd = (self.wheel_cmd.0 + k * dr, self.wheel_cmd.1 + k * dl);
    }

    fn send(&mut self, bus: &mut impl CanBus, enable: bool) {
        let m = BaseCmd {
            omega_right: self.wheel_cmd.0,
            omega_left: self.wheel_cmd.1,
            enable,
            counter: self.can_counter,
        };
        self.can_counter = map::next_counter(self.can_counter);
        match m.encode() {
            Ok(f) if bus.send(&f).is_ok() => self.values.can_tx += 1,
            _ => self.values.can_errors += 1,
        }
    }

    fn publish(&mut self, now_ns: u64, io: &mut impl BaseIo) {
        let pose = self.odometry.pose();
        let (r, l) = (self.geometry.wheel_radius, self.geometry.half_track);
        let (mr, ml) = self.wheel_meas;
        let mode = self.supervisor.mode();
        let mut flags = self.supervisor.flags();
        if self.card.silent(now_ns) {
            flags |= status::CARD_SILENT;
        }
        if self.card.fault() {
            flags |= status::CARD_FAULT;
        }
        if self.proximity_stop {
            flags |= status::PROXIMITY_STOP;
        }
        if self.reached && mode == mode::TARGET {
            flags |= status::TARGET_REACHED;
        }
        if self.blocked && mode == mode::TARGET {
            flags |= status::BLOCKED;
        }
        if self.laser.stale(now_ns) {
            flags |= status::LASER_STALE;
        }
        if self.lease_expired {
            flags |= status::LEASE_EXPIRED;
        }
        let seq = self.state.header.seq + 1;
        self.state = BaseState {
            header: Header::new(self.sender, seq, now_ns),
            x: pose.x,
            y: pose.y,
            theta: pose.theta,
            v: r * (mr + ml) / 2.0,
            omega: r * (mr - ml) / (2.0 * l),
            wheel_right: mr,
            wheel_left: ml,
            cmd_right: self.wheel_cmd.0,
            cmd_left: self.wheel_cmd.1,
            target: [self.target.x, self.target.y, self.target.theta],
            nearest_obstacle: self.nearest,
            mode,
            flags,
            rejected: self.supervisor.rejected(),
            last_cmd_seq: self.supervisor.last_cmd_seq(),
            request_id: self.request_id,
        };
        io.publish_state(&self.state);
        self.requests.drain(now_ns, |r| io.publish_report(r));
        if self.ring_ready {
            self.ring_ready = false;
            self.ring.header = Header::new(self.sender, self.ring.header.seq + 1, now_ns);
            self.ring.ranges = *self.belt.ranges();
            io.publish_sonar(&self.ring);
        }
        self.values.rejected = self.supervisor.rejected();
        self.values.steps += 1;
        self.values.mode = mode;
        self.values.flags = flags;
        self.shared.store(&self.values);
    }
}

/// A target command's fields: a finite target and a finite, non-negative speed limit.
fn check_target(target: &[f64; 3], max_speed: f64) -> Result<(), Rejection> {
    all_finite(target)?;
    all_finite(&[max_speed])?;
    if max_speed < 0.0 {
        return Err(Rejection::OutOfRange);
    }
    Ok(())
}
