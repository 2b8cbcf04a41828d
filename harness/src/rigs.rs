//! Test rigs for the operative layers, shared by their tests: tiny fake cards on a
//! loopback CAN bus and memory io, all in one thread. The fake base card integrates the commanded wheel speeds
//! into encoder counts and answers each BASE_CMD with BASE_ENC; the fake arm cards echo
//! each ARM_x_CMD's setpoints in ARM_x_STATE. Not a physics simulator (that is the
//! sim-plant crate's job); nothing here allocates after construction.
// The rigs' fields and helpers are a test vocabulary, read where they are used; they are
// not documented one by one.
#![allow(missing_docs)]

use operative::OperativeLayer as _;
use operative::{MemoryArmIo, MemoryBaseIo, Olara, Olmra};
use rt_core::can::loopback::{LoopbackBus, pair};
use rt_core::can::map::{
    self, ArmCard, ArmStateMsg, BaseEnc, BaseStatus, EffortForce, EffortTorque, Message, Sonar,
    gripper_cmd,
};
use rt_core::can::{CanBus, CanFrame};
use rt_core::config::KnowledgeBase;
use rt_core::frames::{ARM_JOINTS, ArmCommand, BaseCommand, Header, SONAR_COUNT, agent, gripper};
use rt_core::odometry::Pose2;
use rt_core::requests::{ArmCmdKind, BaseCmdKind};
use rt_core::requests::{Lease, LeasedCommand};
use std::f64::consts::TAU;

/// Capacity of the loopback queues.
pub const Q: usize = 256;
/// Start of the lockstep clock (ns): commands stamped at 0 would look stale.
pub const T0: u64 = 10_000_000_000;

/// The fake base card (and the sonar belt card), on any bus.
pub struct FakeBaseCard<B = LoopbackBus<Q>> {
    pub bus: B,
    rad_per_tick: f64,
    angle: (f64, f64),
    last_cmd_ns: Option<u64>,
    pub enabled: bool,
    pub commands: u64,
    pub last_omega: (f64, f64),
    /// Stop answering (a dead card).
    pub silent: bool,
    /// Report these bits in BASE_STATUS.
    pub fault: bool,
    pub watchdog_tripped: bool,
    /// Sonar ranges sent every 40 ms (m).
    pub sonar: [f64; SONAR_COUNT],
    pub send_sonar: bool,
    next_sonar_ns: u64,
    next_status_ns: u64,
}

impl<B: CanBus> FakeBaseCard<B> {
    pub fn new(kb: &KnowledgeBase, bus: B) -> Self {
        Self {
            bus,
            rad_per_tick: TAU / f64::from(kb.base.encoder_ticks_per_rev),
            angle: (0.0, 0.0),
            last_cmd_ns: None,
            enabled: false,
            commands: 0,
            last_omega: (0.0, 0.0),
            silent: false,
            fault: false,
            watchdog_tripped: false,
            sonar: [kb.sonar.range_max; SONAR_COUNT],
            send_sonar: true,
            next_sonar_ns: 0,
            next_status_ns: 0,
        }
    }

    /// Wheel angles integrated so far (right, left), rad.
    pub fn angles(&self) -> (f64, f64) {
        self.angle
    }

    /// Total wheel rotation so far (rad), both wheels.
    pub fn angle_moved(&self) -> f64 {
        self.angle.0.abs() + self.angle.1.abs()
    }

    /// Handles what the layer sent, then sends the card's own timed frames.
    pub fn process(&mut self, now_ns: u64) {
        while let Ok(Some(f)) = self.bus.try_recv() {
            if let Ok(Message::BaseCmd(c)) = map::decode(&f) {
                self.commands += 1;
                if self.silent {
                    continue;
                }
                // Integrate the previous command over the time since it arrived.
                if let Some(t) = self.last_cmd_ns {
                    let dt = now_ns.saturating_sub(t) as f64 * 1e-9;
                    if self.enabled {
                        self.angle.0 += self.last_omega.0 * dt;
                        self.angle.1 += self.last_omega.1 * dt;
                    }
                }
                self.last_cmd_ns = Some(now_ns);
                self.enabled = c.enable;
                self.last_omega = (c.omega_right, c.omega_left);
                let enc = BaseEnc {
                    ticks_right: (self.angle.0 / self.rad_per_tick).round() as i64 as i32,
                    ticks_left: (self.angle.1 / self.rad_per_tick).round() as i64 as i32,
                };
                let _ = self.bus.send(&enc.encode().unwrap());
            }
        }
        if self.silent {
            return;
        }
        if now_ns >= self.next_status_ns {
            self.next_status_ns = now_ns + 20_000_000;
            let s = BaseStatus {
                omega_right: self.last_omega.0,
                omega_left: self.last_omega.1,
                motors_enabled: self.enabled,
                watchdog_tripped: self.watchdog_tripped,
                fault: self.fault,
                counter: 0,
            };
            let _ = self.bus.send(&s.encode().unwrap());
        }
        if self.send_sonar && now_ns >= self.next_sonar_ns {
            self.next_sonar_ns = now_ns + 40_000_000;
            for b in 0..6u8 {
                let mut ranges = [0.0; 4];
                ranges.copy_from_slice(&self.sonar[usize::from(b) * 4..usize::from(b) * 4 + 4]);
                let _ = self.bus.send(&Sonar { block: b, ranges }.encode().unwrap());
            }
        }
    }
}

/// The two fake arm cards and the effort sensor card, on any bus.
pub struct FakeArmCards<B = LoopbackBus<Q>> {
    pub bus: B,
    pub q: [f64; ARM_JOINTS],
    pub enabled: [bool; 2],
    pub gripper: u8,
    pub silent: bool,
    pub fault: bool,
    pub commands: u64,
    next_effort_ns: u64,
}

impl<B: CanBus> FakeArmCards<B> {
    pub fn new(bus: B, q0: [f64; ARM_JOINTS]) -> Self {
        Self {
            bus,
            q: q0,
            enabled: [false; 2],
            gripper: gripper::OPEN as u8,
            silent: false,
            fault: false,
            commands: 0,
            next_effort_ns: 0,
        }
    }

    pub fn process(&mut self, now_ns: u64) {
        while let Ok(Some(f)) = self.bus.try_recv() {
            if let Ok(Message::ArmCmd(c)) = map::decode(&f) {
                self.commands += 1;
                if self.silent {
                    continue;
                }
                let i = match c.card {
                    ArmCard::A => 0,
                    ArmCard::B => 1,
                };
                self.enabled[i] = c.enable;
                let first = c.card.first_joint();
                if c.enable {
                    self.q[first..first + 3].copy_from_slice(&c.q);
                }
                if c.card == ArmCard::B {
                    match c.gripper_cmd {
                        gripper_cmd::OPEN => self.gripper = gripper::OPEN as u8,
                        gripper_cmd::CLOSE => self.gripper = gripper::CLOSED as u8,
                        _ => {}
                    }
                }
                let mut q = [0.0; 3];
                q.copy_from_slice(&self.q[first..first + 3]);
                let s = ArmStateMsg {
                    card: c.card,
                    q,
                    motors_enabled: c.enable,
                    watchdog_tripped: false,
                    fault: self.fault,
                    hard_stop: 0,
                    gripper_state: if c.card == ArmCard::B {
                        self.gripper
                    } else {
                        0
                    },
                    counter: c.counter,
                };
                let _ = self.bus.send(&s.encode().unwrap());
            }
        }
        if !self.silent && now_ns >= self.next_effort_ns {
            self.next_effort_ns = now_ns + 4_000_000;
            let _ = self.bus.send(
                &EffortForce {
                    f: [0.0, 0.0, -7.85],
                    counter: 0,
                }
                .encode()
                .unwrap(),
            );
            let _ = self.bus.send(
                &EffortTorque {
                    t: [0.1, 0.0, 0.0],
                    counter: 0,
                }
                .encode()
                .unwrap(),
            );
        }
    }
}

impl Default for BaseRig {
    fn default() -> Self {
        Self::new()
    }
}

impl Default for ArmRig {
    fn default() -> Self {
        Self::new()
    }
}

/// OLMRA with its fake card, memory io and a lockstep clock.
pub struct BaseRig {
    pub kb: KnowledgeBase,
    pub olmra: Olmra,
    pub bus: LoopbackBus<Q>,
    pub card: FakeBaseCard,
    pub io: MemoryBaseIo,
    pub now: u64,
    pub period: u64,
    pub seq: u64,
    /// The last TARGET sent, held as a [`Lease`] and renewed as a live requester renews its
    /// lease; `None` after any other command, or to stand for a requester that died.
    pub renew: Option<Lease<BaseCommand>>,
}

impl BaseRig {
    pub fn new() -> Self {
        Self::with_kb(KnowledgeBase::embedded())
    }

    pub fn with_kb(kb: KnowledgeBase) -> Self {
        let (bus, card_bus) = pair::<Q>();
        let olmra = Olmra::new(&kb, Pose2::default());
        let period = olmra.period_ns();
        let card = FakeBaseCard::new(&kb, card_bus);
        Self {
            kb,
            olmra,
            bus,
            card,
            io: MemoryBaseIo::new(),
            now: T0,
            period,
            seq: 0,
            renew: None,
        }
    }

    /// One lockstep period: the layer's cycle, then the card answers.
    pub fn step(&mut self) {
        self.renew_target();
        self.olmra.step(self.now, &mut self.bus, &mut self.io);
        self.card.process(self.now);
        self.now += self.period;
    }

    pub fn steps(&mut self, n: usize) {
        for _ in 0..n {
            self.step();
        }
    }

    /// A command stamped now with the next sequence number.
    pub fn command(&mut self, kind: u32) -> BaseCommand {
        self.seq += 1;
        BaseCommand {
            header: Header::new(agent::PLMRA, self.seq, self.now),
            kind,
            ..BaseCommand::default()
        }
    }

    pub fn velocity(&mut self, v: f64, omega: f64) -> BaseCommand {
        BaseCommand {
            v,
            omega,
            ..self.command(BaseCmdKind::Velocity.code())
        }
    }

    /// A shared-mode command: (v, ω) through the obstacle avoidance.
    pub fn shared(&mut self, v: f64, omega: f64) -> BaseCommand {
        BaseCommand {
            v,
            omega,
            ..self.command(BaseCmdKind::Shared.code())
        }
    }

    pub fn send(&mut self, cmd: BaseCommand) {
        self.renew = cmd.is_leased().then(|| Lease::sent(cmd, self.now));
        self.io.push_command(cmd);
    }

    fn renew_target(&mut self) {
        let Some(lease) = self.renew.as_mut() else {
            return;
        };
        let sender = lease.cmd().header.sender;
        if let Some(c) = lease.due(self.now, sender, &mut self.seq) {
            self.io.push_command(c);
        }
    }

    /// Runs until the card has answered, so the layer accepts motion commands.
    pub fn warm_up(&mut self) {
        self.steps(10);
    }
}

/// OLARA with its fake cards, memory io and a lockstep clock.
pub struct ArmRig {
    pub kb: KnowledgeBase,
    pub olara: Olara,
    pub bus: LoopbackBus<Q>,
    pub cards: FakeArmCards,
    pub io: MemoryArmIo,
    pub now: u64,
    pub period: u64,
    pub seq: u64,
    /// The last TARGET sent, held as a [`Lease`] and renewed as a live requester renews its
    /// lease; `None` after any other command, or to stand for a requester that died.
    pub renew: Option<Lease<ArmCommand>>,
}

impl ArmRig {
    pub fn new() -> Self {
        Self::with_start(KnowledgeBase::embedded(), [0.0; ARM_JOINTS])
    }

    pub fn with_start(kb: KnowledgeBase, q0: [f64; ARM_JOINTS]) -> Self {
        let (bus, card_bus) = pair::<Q>();
        let olara = Olara::new(&kb);
        let period = olara.period_ns();
        Self {
            kb,
            olara,
            bus,
            cards: FakeArmCards::new(card_bus, q0),
            io: MemoryArmIo::new(),
            now: T0,
            period,
            seq: 0,
            renew: None,
        }
    }

    pub fn step(&mut self) {
        self.renew_target();
        self.olara.step(self.now, &mut self.bus, &mut self.io);
        self.cards.process(self.now);
        self.now += self.period;
    }

    pub fn steps(&mut self, n: usize) {
        for _ in 0..n {
            self.step();
        }
    }

    pub fn command(&mut self, kind: u32) -> ArmCommand {
        self.seq += 1;
        ArmCommand {
            header: Header::new(agent::PLARA, self.seq, self.now),
            kind,
            ..ArmCommand::default()
        }
    }

    pub fn velocity(&mut self, qd: [f64; ARM_JOINTS]) -> ArmCommand {
        ArmCommand {
            qd,
            ..self.command(ArmCmdKind::Velocity.code())
        }
    }

    pub fn target(&mut self, q: [f64; ARM_JOINTS], v_max: [f64; ARM_JOINTS]) -> ArmCommand {
        ArmCommand {
            q,
            v_max,
            ..self.command(ArmCmdKind::Target.code())
        }
    }

    pub fn send(&mut self, cmd: ArmCommand) {
        self.renew = cmd.is_leased().then(|| Lease::sent(cmd, self.now));
        self.io.push_command(cmd);
    }

    fn renew_target(&mut self) {
        let Some(lease) = self.renew.as_mut() else {
            return;
        };
        let sender = lease.cmd().header.sender;
        if let Some(c) = lease.due(self.now, sender, &mut self.seq) {
            self.io.push_command(c);
        }
    }

    pub fn warm_up(&mut self) {
        self.steps(10);
    }
}

/// A frame with a known id but the wrong length, and one with an unknown id.
pub fn malformed_frames() -> [CanFrame; 3] {
    [
        CanFrame::new(map::ids::BASE_ENC, &[1, 2, 3]).unwrap(),
        CanFrame::new(0x7AB, &[0; 8]).unwrap(),
        CanFrame::new(map::ids::ARM_A_STATE, &[0; 2]).unwrap(),
    ]
}
