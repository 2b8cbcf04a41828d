//! The simulated plant: the four MPC555 cards and the sonar card behind one CAN bus, the
//! physics of base and arm, the sonar belt and the laser, stepped on a virtual clock.
//!
//! [`Plant::step`] is the whole plant for `dt` of simulated time:
//! 0. when `dt` is longer than `max_substep_ns` (a host stall being caught up), integrate
//!    all but the last sub-step first, so that the answers below carry the counts of now;
//! 1. drain the bus and let each card answer its commands at once (BASE_CMD → BASE_ENC,
//!    ARM_A_CMD → ARM_A_STATE, ARM_B_CMD → ARM_B_STATE); anything else is counted and
//!    ignored. An arm card's answer is its state on receipt, before the command takes
//!    effect (so the answer to the first command after a watchdog trip shows the trip);
//! 2. integrate the physics in sub-steps of at most `max_substep_ns`, checking each card's
//!    watchdog at every sub-step;
//! 3. fire the cards' own timers that fell due: BASE_STATUS (20 ms), EFFORT_FORCE and
//!    EFFORT_TORQUE (4 ms), the six SONAR frames (the belt's rate), and the laser scan
//!    (the laser's rate; not on CAN, see [`Plant::scan`]).
//!
//! No wall clock, no hash map, a seeded generator per noise source, no allocation after
//! [`Plant::new`]: the same seed and the same inputs give the same frames, bit for bit.

use crate::arm::{ArmModel, EffortSensor, Gripper, ServoParams};
use crate::base::{BaseModel, LEFT, RIGHT};
use crate::cards::{CardStats, CounterCheck, Timer, Watchdog};
use crate::geometry::Obb;
use crate::rng::Rng;
use crate::sensors::{Laser, SonarBelt};
use crate::world::World;
use rt_core::can::map::{
    self, ArmCard, ArmCmd, ArmStateMsg, BaseCmd, BaseEnc, BaseStatus, CanMapError, EffortForce,
    EffortTorque, Message, SONAR_BLOCKS, Sonar,
};
use rt_core::can::{CanBus, CanBusError, CanFrame};
use rt_core::config::{ArmConfig, KnowledgeBase};
use rt_core::frames::{ARM_JOINTS, Header, LaserScan, PlantTruth, SONAR_COUNT, agent};
use rt_core::odometry::Pose2;

/// Most frames taken from the bus in one step (a flooding peer cannot stall the plant).
pub const MAX_RX_PER_STEP: usize = 1024;

/// Noise streams: one generator each (see [`Rng::stream`]).
mod stream {
    pub const SLIP: u64 = 1;
    pub const EFFORT: u64 = 2;
    pub const SONAR: u64 = 3;
    pub const LASER: u64 = 4;
}

/// Tuning of the plant beyond the knowledge base; [`Default`] is the usual simulation.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantOptions {
    /// Time constant of the wheel motors (s).
    pub wheel_time_constant: f64,
    /// Relative slip of each wheel per step, standard deviation (0 = no slip).
    pub wheel_slip_std: f64,
    /// Joint servo tuning.
    pub servo: ServoParams,
    /// Joint positions at start (rad).
    pub initial_q: [f64; ARM_JOINTS],
    /// Centre of mass of the gripper in the sensor frame R_E (m).
    pub gripper_com: [f64; 3],
    /// Effort sensor force noise (N, standard deviation per axis).
    pub effort_force_std: f64,
    /// Effort sensor torque noise (N·m, standard deviation per axis).
    pub effort_torque_std: f64,
    /// Rays cast across each sonar cone.
    pub sonar_rays: usize,
    /// Sonar range noise (m, standard deviation).
    pub sonar_std: f64,
    /// Laser range noise (m, standard deviation).
    pub laser_std: f64,
    /// Longest physics sub-step (ns).
    pub max_substep_ns: u64,
}

impl Default for PlantOptions {
    fn default() -> Self {
        Self {
            wheel_time_constant: 0.05,
            wheel_slip_std: 0.002,
            servo: ServoParams::default(),
            initial_q: [0.0; ARM_JOINTS],
            gripper_com: [0.0, 0.0, 0.05],
            effort_force_std: 0.05,
            effort_torque_std: 0.005,
            sonar_rays: 5,
            sonar_std: 0.01,
            laser_std: 0.005,
            max_substep_ns: 1_000_000,
        }
    }
}

impl PlantOptions {
    /// The default plant without any noise or slip (exact tests).
    pub fn noiseless() -> Self {
        Self {
            wheel_slip_std: 0.0,
            effort_force_std: 0.0,
            effort_torque_std: 0.0,
            sonar_std: 0.0,
            laser_std: 0.0,
            ..Self::default()
        }
    }
}

/// What one [`Plant::step`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepEvents {
    /// Frames taken from the bus.
    pub received: u32,
    /// Frames sent on the bus.
    pub sent: u32,
    /// A new laser scan is available ([`Plant::scan`]).
    pub new_scan: bool,
    /// A new sonar sweep was sent.
    pub new_sonar: bool,
}

/// The cards, the physics and the sensors of RobuTER/ULM.
#[derive(Debug, Clone)]
pub struct Plant {
    arm_config: ArmConfig,
    obstacles: Vec<Obb>,
    time_ns: u64,
    steps: u64,
    clock_origin_ns: u64,
    max_substep_ns: u64,

    base: BaseModel,
    arm: ArmModel,
    gripper: Gripper,
    effort: EffortSensor,
    sonar: SonarBelt,
    laser: Laser,

    base_wd: Watchdog,
    arm_wd: [Watchdog; 2],
    base_counter: CounterCheck,
    arm_counter: [CounterCheck; 2],
    base_status_timer: Timer,
    effort_timer: Timer,
    sonar_timer: Timer,
    laser_timer: Timer,
    base_status_seq: u8,
    arm_state_seq: [u8; 2],
    effort_seq: u8,

    wrench: [f64; 6],
    sonar_ranges: [f64; SONAR_COUNT],
    scan: LaserScan,
    scan_seq: u64,
    stats: CardStats,
}

fn ms(cycle_time_ms: u32, fallback_ms: u64) -> u64 {
    let m = if cycle_time_ms > 0 {
        u64::from(cycle_time_ms)
    } else {
        fallback_ms
    };
    m * 1_000_000
}

fn period_ns(rate_hz: f64) -> u64 {
    (1e9 / rate_hz).round().max(1.0) as u64
}

impl Plant {
    /// A plant for the robot `kb` in `world`, with the default options; `seed` fixes all noise.
    ///
    /// The start pose is the world's; check it with [`World::check_start`] first (a start
    /// inside an obstacle leaves the base unable to move).
    pub fn new(kb: &KnowledgeBase, world: &World, seed: u64) -> Self {
        Self::with_options(kb, world, seed, PlantOptions::default())
    }

    /// A plant with explicit options.
    pub fn with_options(kb: &KnowledgeBase, world: &World, seed: u64, o: PlantOptions) -> Self {
        let obstacles = world.obstacles().to_vec();
        let mut base = BaseModel::new(
            &kb.base,
            world.start,
            o.wheel_time_constant,
            o.wheel_slip_std,
            Rng::stream(seed, stream::SLIP),
        );
        base.init_clearance(&obstacles);
        let watchdog_ns = (kb.safety.card_watchdog * 1e9).round() as u64;
        let mut plant = Self {
            arm_config: kb.arm.clone(),
            obstacles,
            time_ns: 0,
            steps: 0,
            clock_origin_ns: 0,
            max_substep_ns: o.max_substep_ns.max(1000),
            base,
            arm: ArmModel::new(&kb.arm, o.initial_q, o.servo),
            gripper: Gripper::new(kb.arm.gripper_stroke_time),
            effort: EffortSensor::new(
                kb.arm.gripper_mass,
                o.gripper_com,
                o.effort_force_std,
                o.effort_torque_std,
                Rng::stream(seed, stream::EFFORT),
            ),
            sonar: SonarBelt::new(
                &kb.sonar,
                o.sonar_rays,
                o.sonar_std,
                Rng::stream(seed, stream::SONAR),
            ),
            laser: Laser::new(&kb.laser, o.laser_std, Rng::stream(seed, stream::LASER)),
            base_wd: Watchdog::new(watchdog_ns),
            arm_wd: [Watchdog::new(watchdog_ns), Watchdog::new(watchdog_ns)],
            base_counter: CounterCheck::default(),
            arm_counter: [CounterCheck::default(); 2],
            base_status_timer: Timer::new(ms(map::msg::BASE_STATUS.cycle_time_ms, 20)),
            effort_timer: Timer::new(ms(map::msg::EFFORT_FORCE.cycle_time_ms, 4)),
            sonar_timer: Timer::new(period_ns(kb.sonar.rate_hz)),
            laser_timer: Timer::new(period_ns(kb.laser.rate_hz)),
            base_status_seq: 0,
            arm_state_seq: [0; 2],
            effort_seq: 0,
            wrench: [0.0; 6],
            sonar_ranges: [kb.sonar.range_max; SONAR_COUNT],
            scan: LaserScan::default(),
            scan_seq: 0,
            stats: CardStats::default(),
        };
        plant.wrench = plant.effort.ideal(&plant.arm_config, &plant.arm.q());
        let pose = plant.base.pose();
        plant
            .laser
            .scan_into(pose, &plant.obstacles, &mut plant.scan);
        plant.scan.header = Header::new(agent::SIM_PLANT, 0, plant.stamp());
        plant.sonar_ranges = plant.sonar.sweep(pose, &plant.obstacles);
        plant
    }

    /// Sets the `CLOCK_MONOTONIC` time (ns) of plant time 0, for the stamps of the frames
    /// it publishes (real-time mode); 0 by default (stamps are plant time).
    pub fn set_clock_origin(&mut self, origin_ns: u64) {
        self.clock_origin_ns = origin_ns;
    }

    fn stamp(&self) -> u64 {
        self.clock_origin_ns.wrapping_add(self.time_ns)
    }

    /// Advances the plant by `dt_ns` of simulated time, exchanging frames on `bus`.
    ///
    /// `dt_ns = 0` only answers the frames waiting. Never panics on any frame; never
    /// allocates.
    pub fn step(&mut self, dt_ns: u64, bus: &mut impl CanBus) -> StepEvents {
        let mut ev = StepEvents::default();
        // A step longer than one sub-step is a host stall being caught up (the realtime
        // plant steps by the time since its last step): the physics first runs to the last
        // sub-step under the commands it had, so that the cards answer the commands waiting
        // for them with the counts of now, as a real card would, and not with those of
        // before the stall stamped now (a phantom speed for the layer that divides them by
        // the stamps' interval).
        let late = dt_ns.saturating_sub(self.max_substep_ns);
        self.integrate_span(late);
        self.receive(bus, &mut ev);
        self.integrate_span(dt_ns - late);
        self.steps += 1;
        self.fire_timers(bus, &mut ev);
        ev
    }

    /// Integrates `dt_ns` in sub-steps of at most `max_substep_ns` (none for 0).
    fn integrate_span(&mut self, dt_ns: u64) {
        let n = dt_ns.div_ceil(self.max_substep_ns);
        let mut done = 0;
        for i in 1..=n {
            let to = dt_ns * i / n;
            let sub = to - done;
            done = to;
            if sub > 0 {
                self.integrate(sub);
            }
        }
    }

    fn receive(&mut self, bus: &mut impl CanBus, ev: &mut StepEvents) {
        for _ in 0..MAX_RX_PER_STEP {
            match bus.try_recv() {
                Ok(Some(f)) => {
                    self.stats.rx += 1;
                    ev.received += 1;
                    self.handle(&f, bus, ev);
                }
                Ok(None) => break,
                Err(_) => {
                    self.stats.rx_errors += 1;
                    break;
                }
            }
        }
    }

    fn send(
        &mut self,
        frame: Result<CanFrame, CanMapError>,
        bus: &mut impl CanBus,
        ev: &mut StepEvents,
    ) {
        let sent: Result<(), CanBusError> = match frame {
            Ok(f) => bus.send(&f),
            Err(_) => Err(CanBusError::Malformed),
        };
        match sent {
            Ok(()) => {
                self.stats.tx += 1;
                ev.sent += 1;
            }
            Err(_) => self.stats.tx_errors += 1,
        }
    }

    fn handle(&mut self, f: &CanFrame, bus: &mut impl CanBus, ev: &mut StepEvents) {
        match map::decode(f) {
            Ok(Message::BaseCmd(c)) => self.on_base_cmd(&c, bus, ev),
            Ok(Message::ArmCmd(c)) => self.on_arm_cmd(&c, bus, ev),
            Ok(_) => self.stats.ignored += 1,
            Err(CanMapError::UnknownId(_) | CanMapError::ExtendedId(_)) => self.stats.unknown += 1,
            Err(_) => self.stats.malformed += 1,
        }
    }

    fn on_base_cmd(&mut self, c: &BaseCmd, bus: &mut impl CanBus, ev: &mut StepEvents) {
        self.stats.commands += 1;
        if !self.base_counter.accept(c.counter) {
            self.stats.counter_errors += 1;
        }
        self.base_wd.command(self.time_ns, c.enable);
        let mut omega = [0.0; 2];
        omega[RIGHT] = c.omega_right;
        omega[LEFT] = c.omega_left;
        self.base.command(if c.enable { omega } else { [0.0; 2] });
        let t = self.base.encoder_ticks();
        let enc = BaseEnc {
            ticks_right: t[RIGHT],
            ticks_left: t[LEFT],
        };
        self.send(enc.encode(), bus, ev);
    }

    fn on_arm_cmd(&mut self, c: &ArmCmd, bus: &mut impl CanBus, ev: &mut StepEvents) {
        if c.gripper_cmd > map::gripper_cmd::CLOSE {
            self.stats.malformed += 1;
            return;
        }
        self.stats.commands += 1;
        let k = match c.card {
            ArmCard::A => 0,
            ArmCard::B => 1,
        };
        if !self.arm_counter[k].accept(c.counter) {
            self.stats.counter_errors += 1;
        }
        // The answer is the card's state on receipt, before the command takes effect: the
        // first answer after a watchdog trip still shows the trip.
        let state = self.arm_state(c.card);
        self.arm_wd[k].command(self.time_ns, c.enable);
        let first = c.card.first_joint();
        if c.enable {
            self.arm.command(first, c.q);
            if c.card == ArmCard::B {
                self.gripper.command(c.gripper_cmd);
            }
        } else {
            self.arm.hold(first, 3);
            if c.card == ArmCard::B {
                self.gripper.stop();
            }
        }
        self.send(state.encode(), bus, ev);
    }

    /// The state message card `card` would send now.
    fn arm_state(&mut self, card: ArmCard) -> ArmStateMsg {
        let k = usize::from(card == ArmCard::B);
        let first = card.first_joint();
        let q = self.arm.measured();
        let wd = &self.arm_wd[k];
        let counter = self.arm_state_seq[k];
        self.arm_state_seq[k] = map::next_counter(counter);
        ArmStateMsg {
            card,
            q: [q[first], q[first + 1], q[first + 2]],
            motors_enabled: wd.motors_on(),
            watchdog_tripped: wd.tripped(),
            fault: false,
            hard_stop: ((self.arm.hard_stops() >> first) & 0b111) as u8,
            gripper_state: if card == ArmCard::B {
                self.gripper.state() as u8
            } else {
                0
            },
            counter,
        }
    }

    fn integrate(&mut self, sub_ns: u64) {
        let t = self.time_ns + sub_ns;
        let mut trips = u64::from(self.base_wd.check(t));
        for wd in &mut self.arm_wd {
            trips += u64::from(wd.check(t));
        }
        if trips > 0 {
            self.stats.watchdog_trips += trips;
            for k in 0..2 {
                if !self.arm_wd[k].motors_on() {
                    self.arm.hold(3 * k, 3);
                }
            }
            if !self.arm_wd[1].motors_on() {
                self.gripper.stop();
            }
        }
        let dt = sub_ns as f64 * 1e-9;
        self.base
            .step(dt, self.base_wd.motors_on(), &self.obstacles);
        let (a, b) = (self.arm_wd[0].motors_on(), self.arm_wd[1].motors_on());
        self.arm.step(dt, [a, a, a, b, b, b]);
        if b {
            self.gripper.step(dt);
        }
        self.time_ns = t;
    }

    fn fire_timers(&mut self, bus: &mut impl CanBus, ev: &mut StepEvents) {
        let now = self.time_ns;
        if self.base_status_timer.due(now) {
            let w = self.base.wheel_speeds();
            let counter = self.base_status_seq;
            self.base_status_seq = map::next_counter(counter);
            let lim = map::sig::base_status::OMEGA_RIGHT.max;
            let s = BaseStatus {
                omega_right: w[RIGHT].clamp(-lim, lim),
                omega_left: w[LEFT].clamp(-lim, lim),
                motors_enabled: self.base_wd.motors_on(),
                watchdog_tripped: self.base_wd.tripped(),
                fault: false,
                counter,
            };
            self.send(s.encode(), bus, ev);
        }
        if self.effort_timer.due(now) {
            let q = self.arm.q();
            self.wrench = self.effort.measure(&self.arm_config, &q);
            let counter = self.effort_seq;
            self.effort_seq = map::next_counter(counter);
            let (fl, tl) = (
                map::sig::effort_force::FX.max,
                map::sig::effort_torque::TX.max,
            );
            let w = self.wrench;
            let f = EffortForce {
                f: [w[0], w[1], w[2]].map(|x| x.clamp(-fl, fl)),
                counter,
            };
            let t = EffortTorque {
                t: [w[3], w[4], w[5]].map(|x| x.clamp(-tl, tl)),
                counter,
            };
            self.send(f.encode(), bus, ev);
            self.send(t.encode(), bus, ev);
        }
        if self.sonar_timer.due(now) {
            self.sonar_ranges = self.sonar.sweep(self.base.pose(), &self.obstacles);
            let lim = map::sig::sonar_0::RANGE0.max;
            for block in 0..SONAR_BLOCKS {
                let r = &self.sonar_ranges[4 * block..4 * block + 4];
                let s = Sonar {
                    block: block as u8,
                    ranges: [r[0], r[1], r[2], r[3]].map(|x| x.clamp(0.0, lim)),
                };
                self.send(s.encode(), bus, ev);
            }
            ev.new_sonar = true;
        }
        if self.laser_timer.due(now) {
            self.laser
                .scan_into(self.base.pose(), &self.obstacles, &mut self.scan);
            self.scan_seq += 1;
            self.scan.header = Header::new(agent::SIM_PLANT, self.scan_seq, self.stamp());
            ev.new_scan = true;
        }
    }

    /// Ground truth now, for tests and the console (`clearance` now, `min_clearance` the
    /// smallest since start).
    pub fn truth(&self) -> PlantTruth {
        let p = self.base.pose();
        PlantTruth {
            header: Header::new(agent::SIM_PLANT, self.steps, self.stamp()),
            base_pose: [p.x, p.y, p.theta],
            q: self.arm.q(),
            clearance: self.base.clearance(),
            contacts: self.base.contacts(),
            hard_stops: self.arm.hard_stops(),
            gripper: self.gripper.state(),
            sim_time_ns: self.time_ns,
            min_clearance: self.base.min_clearance(),
        }
    }

    /// The latest laser scan (its `header.seq` counts scans).
    pub fn scan(&self) -> &LaserScan {
        &self.scan
    }

    /// The latest sonar sweep (m), as sent on CAN.
    pub fn sonar_ranges(&self) -> &[f64; SONAR_COUNT] {
        &self.sonar_ranges
    }

    /// The latest effort measurement [Fx, Fy, Fz, Tx, Ty, Tz] (N, N·m), sensor frame.
    pub fn wrench(&self) -> [f64; 6] {
        self.wrench
    }

    /// Plant time since start (ns).
    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    /// True pose of the base.
    pub fn pose(&self) -> Pose2 {
        self.base.pose()
    }

    /// The base model (wheels, encoders, contacts, clearance).
    pub fn base(&self) -> &BaseModel {
        &self.base
    }

    /// The arm model (joints, setpoints, hard stops).
    pub fn arm(&self) -> &ArmModel {
        &self.arm
    }

    /// The gripper model.
    pub fn gripper(&self) -> &Gripper {
        &self.gripper
    }

    /// The base card's watchdog.
    pub fn base_watchdog(&self) -> &Watchdog {
        &self.base_wd
    }

    /// The watchdog of arm card A (index 0) or B (index 1).
    pub fn arm_watchdog(&self, card: ArmCard) -> &Watchdog {
        &self.arm_wd[usize::from(card == ArmCard::B)]
    }

    /// Frame counters of the cards.
    pub fn stats(&self) -> CardStats {
        self.stats
    }

    /// The obstacles of the world (walls, boxes, solid objects).
    pub fn obstacles(&self) -> &[Obb] {
        &self.obstacles
    }
}
