//! The RobuTER/ULM CAN map: message and signal tables generated from `config/robuter.dbc`,
//! a generic DBC signal codec, and typed messages in SI units.
//!
//! The DBC file is the single source: `build.rs` turns it into the constant tables
//! [`MESSAGES`], [`msg`], [`sig`], [`ids`] included here, so common CAN tools (cantools,
//! SavvyCAN, Vector tools) decode a trace with the same file the controller is built from.
//!
//! Everything here runs in the RT cycle: encode and decode never allocate, never panic on
//! any frame, and only touch a `[u8; 8]` on the stack.
//!
//! Signal semantics are exactly DBC's: Intel byte order with the start bit at the signal's
//! least significant bit (frame bit `b` is bit `b % 8` of byte `b / 8`), two's complement
//! for signed signals, `physical = raw × factor + offset`.

use super::{CAN_MAX_DLEN, CanFrame};
use thiserror::Error;

/// Which operative loop sends (or triggers) a message; from the DBC attribute `RobuterLoop`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LoopKind {
    /// Sent by the base loop (OLMRA), or by the base card in answer to it (`"base"`).
    Base,
    /// Sent by the arm loop (OLARA), or by an arm card in answer to it (`"arm"`).
    Arm,
    /// Sent by a card on its own timer (`""`).
    Timer,
}

/// One entry of a signal's value table (DBC `VAL_`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ValueDesc {
    /// Raw value.
    pub raw: i64,
    /// What it means.
    pub text: &'static str,
}

/// One signal of a message, as the DBC defines it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalDef {
    /// Signal name (unique within its message).
    pub name: &'static str,
    /// Intel start bit: position of the least significant bit in the frame (0..64).
    pub start_bit: u8,
    /// Length in bits (1..=32).
    pub len: u8,
    /// Two's-complement signed raw value.
    pub signed: bool,
    /// Resolution: physical = raw × factor + offset.
    pub factor: f64,
    /// Offset: physical = raw × factor + offset.
    pub offset: f64,
    /// Smallest physical value allowed.
    pub min: f64,
    /// Largest physical value allowed.
    pub max: f64,
    /// `min` as a raw value (rounded to the resolution).
    pub raw_min: i64,
    /// `max` as a raw value (rounded to the resolution).
    pub raw_max: i64,
    /// Unit of the physical value ("rad", "rad/s", "N", "N.m", "m" or "").
    pub unit: &'static str,
    /// Value descriptions (DBC `VAL_`), empty for most signals.
    pub values: &'static [ValueDesc],
}

/// One message of the map, as the DBC defines it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MessageDef {
    /// Standard 11-bit identifier.
    pub id: u32,
    /// Message name.
    pub name: &'static str,
    /// Data length in bytes.
    pub dlc: u8,
    /// Sending node (PC, BASE, ARM_A, ARM_B, EFFORT, SONAR).
    pub sender: &'static str,
    /// Fastest cycle time (ms), DBC attribute `GenMsgCycleTime`.
    pub cycle_time_ms: u32,
    /// Which loop sends or triggers it.
    pub loop_: LoopKind,
    /// Its signals, in DBC order.
    pub signals: &'static [SignalDef],
    /// The DBC comment.
    pub comment: &'static str,
}

impl MessageDef {
    /// The signal of that name, if any.
    pub fn signal(&self, name: &str) -> Option<&'static SignalDef> {
        self.signals.iter().find(|s| s.name == name)
    }
}

include!(concat!(env!("OUT_DIR"), "/can_map.rs"));

/// The definition of the message with this (standard) id, if the map has one.
pub fn message_def(id: u32) -> Option<&'static MessageDef> {
    MESSAGES.iter().find(|m| m.id == id)
}

/// Why a frame or a value could not be encoded or decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum CanMapError {
    /// No message of the map has this id.
    #[error("unknown CAN id {0:#05X}")]
    UnknownId(u32),
    /// The frame's length is not the message's DLC.
    #[error("CAN id {id:#05X}: length {got}, expected {expected}")]
    WrongLength {
        /// The message id.
        id: u32,
        /// The DLC of the message in the map.
        expected: u8,
        /// The frame's length.
        got: u8,
    },
    /// An extended (29-bit) frame: the map only has standard ids.
    #[error("extended CAN id {0:#010X} is not in the map")]
    ExtendedId(u32),
    /// A remote (RTR) frame: the map carries only data frames.
    #[error("remote frame for CAN id {0:#05X}")]
    RemoteFrame(u32),
    /// The value to encode is NaN or infinite.
    #[error("signal {signal}: value is not finite")]
    NotFinite {
        /// The signal's name.
        signal: &'static str,
    },
    /// The value, rounded to the signal's resolution, lies outside the signal's [min, max].
    #[error("signal {signal}: value out of range")]
    OutOfRange {
        /// The signal's name.
        signal: &'static str,
    },
    /// A sonar block index outside 0..6.
    #[error("no sonar block {0}")]
    NoSuchSonarBlock(u8),
}

fn mask(len: u8) -> u64 {
    if len >= 64 {
        u64::MAX
    } else {
        (1u64 << len) - 1
    }
}

/// Writes a raw value into the signal's bits; refuses it outside `[raw_min, raw_max]`.
pub fn encode_raw(
    sig: &SignalDef,
    raw: i64,
    data: &mut [u8; CAN_MAX_DLEN],
) -> Result<(), CanMapError> {
    if raw < sig.raw_min || raw > sig.raw_max {
        return Err(CanMapError::OutOfRange { signal: sig.name });
    }
    let m = mask(sig.len);
    let shift = u32::from(sig.start_bit.min(63));
    let mut word = u64::from_le_bytes(*data);
    word &= !(m << shift);
    word |= ((raw as u64) & m) << shift;
    *data = word.to_le_bytes();
    Ok(())
}

/// Reads the signal's raw value (sign-extended for signed signals); missing bytes read 0.
pub fn decode_raw(sig: &SignalDef, data: &[u8]) -> i64 {
    let mut buf = [0u8; CAN_MAX_DLEN];
    let n = data.len().min(CAN_MAX_DLEN);
    buf[..n].copy_from_slice(&data[..n]);
    let len = sig.len.clamp(1, 64);
    let bits = (u64::from_le_bytes(buf) >> u32::from(sig.start_bit.min(63))) & mask(len);
    if sig.signed {
        let up = 64 - u32::from(len);
        ((bits << up) as i64) >> up
    } else {
        bits as i64
    }
}

/// Encodes a physical value into the signal's bits of `data`, rounded to the resolution.
///
/// Refuses a non-finite value, and a value whose rounded raw value lies outside the
/// signal's `[min, max]`. Other bits of `data` are left as they are.
pub fn encode_signal(
    sig: &SignalDef,
    physical: f64,
    data: &mut [u8; CAN_MAX_DLEN],
) -> Result<(), CanMapError> {
    if !physical.is_finite() {
        return Err(CanMapError::NotFinite { signal: sig.name });
    }
    let raw = ((physical - sig.offset) / sig.factor).round();
    // `physical` and `factor` are finite, so `raw` is finite or infinite, never NaN.
    if raw < sig.raw_min as f64 || raw > sig.raw_max as f64 {
        return Err(CanMapError::OutOfRange { signal: sig.name });
    }
    encode_raw(sig, raw as i64, data)
}

/// Decodes the signal's physical value from a frame's payload (DBC semantics).
pub fn decode_signal(sig: &SignalDef, data: &[u8]) -> f64 {
    decode_raw(sig, data) as f64 * sig.factor + sig.offset
}

/// The next value of a 4-bit rolling counter.
pub const fn next_counter(counter: u8) -> u8 {
    counter.wrapping_add(1) & 0x0F
}

fn put_bool(sig: &SignalDef, v: bool, d: &mut [u8; CAN_MAX_DLEN]) -> Result<(), CanMapError> {
    encode_raw(sig, i64::from(v), d)
}

fn put_u8(sig: &SignalDef, v: u8, d: &mut [u8; CAN_MAX_DLEN]) -> Result<(), CanMapError> {
    encode_raw(sig, i64::from(v), d)
}

fn get_bool(sig: &SignalDef, d: &[u8]) -> bool {
    decode_raw(sig, d) != 0
}

fn get_u8(sig: &SignalDef, d: &[u8]) -> u8 {
    decode_raw(sig, d).clamp(0, 255) as u8
}

fn frame_of(def: &MessageDef, data: [u8; CAN_MAX_DLEN]) -> CanFrame {
    // Signals lie inside the DLC (checked by build.rs), so bytes past it are still 0.
    CanFrame {
        id: def.id,
        len: def.dlc,
        extended: false,
        rtr: false,
        _reserved: 0,
        data,
    }
}

/// Wheel speed setpoints, PC → base card (`BASE_CMD`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseCmd {
    /// Right wheel speed setpoint (rad/s).
    pub omega_right: f64,
    /// Left wheel speed setpoint (rad/s).
    pub omega_left: f64,
    /// Motors enabled.
    pub enable: bool,
    /// Rolling counter (0..16).
    pub counter: u8,
}

impl BaseCmd {
    /// The CAN frame of this message.
    pub fn encode(&self) -> Result<CanFrame, CanMapError> {
        use sig::base_cmd as s;
        let mut d = [0u8; CAN_MAX_DLEN];
        encode_signal(&s::OMEGA_RIGHT, self.omega_right, &mut d)?;
        encode_signal(&s::OMEGA_LEFT, self.omega_left, &mut d)?;
        put_bool(&s::ENABLE, self.enable, &mut d)?;
        put_u8(&s::COUNTER, self.counter, &mut d)?;
        Ok(frame_of(&msg::BASE_CMD, d))
    }

    fn read(d: &[u8]) -> Self {
        use sig::base_cmd as s;
        Self {
            omega_right: decode_signal(&s::OMEGA_RIGHT, d),
            omega_left: decode_signal(&s::OMEGA_LEFT, d),
            enable: get_bool(&s::ENABLE, d),
            counter: get_u8(&s::COUNTER, d),
        }
    }
}

/// Raw wheel encoder counts, base card → PC (`BASE_ENC`); they wrap around.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BaseEnc {
    /// Right wheel encoder count.
    pub ticks_right: i32,
    /// Left wheel encoder count.
    pub ticks_left: i32,
}

impl BaseEnc {
    /// The CAN frame of this message.
    pub fn encode(&self) -> Result<CanFrame, CanMapError> {
        use sig::base_enc as s;
        let mut d = [0u8; CAN_MAX_DLEN];
        encode_raw(&s::TICKS_RIGHT, i64::from(self.ticks_right), &mut d)?;
        encode_raw(&s::TICKS_LEFT, i64::from(self.ticks_left), &mut d)?;
        Ok(frame_of(&msg::BASE_ENC, d))
    }

    fn read(d: &[u8]) -> Self {
        use sig::base_enc as s;
        Self {
            ticks_right: decode_raw(&s::TICKS_RIGHT, d) as i32,
            ticks_left: decode_raw(&s::TICKS_LEFT, d) as i32,
        }
    }
}

/// Base card status on its own timer, base card → PC (`BASE_STATUS`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseStatus {
    /// Measured right wheel speed (rad/s).
    pub omega_right: f64,
    /// Measured left wheel speed (rad/s).
    pub omega_left: f64,
    /// The motors are powered.
    pub motors_enabled: bool,
    /// The card's command watchdog switched the motors off.
    pub watchdog_tripped: bool,
    /// The card reports a fault.
    pub fault: bool,
    /// Rolling counter (0..16).
    pub counter: u8,
}

impl BaseStatus {
    /// The CAN frame of this message.
    pub fn encode(&self) -> Result<CanFrame, CanMapError> {
        use sig::base_status as s;
        let mut d = [0u8; CAN_MAX_DLEN];
        encode_signal(&s::OMEGA_RIGHT, self.omega_right, &mut d)?;
        encode_signal(&s::OMEGA_LEFT, self.omega_left, &mut d)?;
        put_bool(&s::MOTORS_ENABLED, self.motors_enabled, &mut d)?;
        put_bool(&s::WATCHDOG_TRIPPED, self.watchdog_tripped, &mut d)?;
        put_bool(&s::FAULT, self.fault, &mut d)?;
        put_u8(&s::COUNTER, self.counter, &mut d)?;
        Ok(frame_of(&msg::BASE_STATUS, d))
    }

    fn read(d: &[u8]) -> Self {
        use sig::base_status as s;
        Self {
            omega_right: decode_signal(&s::OMEGA_RIGHT, d),
            omega_left: decode_signal(&s::OMEGA_LEFT, d),
            motors_enabled: get_bool(&s::MOTORS_ENABLED, d),
            watchdog_tripped: get_bool(&s::WATCHDOG_TRIPPED, d),
            fault: get_bool(&s::FAULT, d),
            counter: get_u8(&s::COUNTER, d),
        }
    }
}

/// Which of the two manipulator cards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ArmCard {
    /// `ARM_A`: joints 1 to 3.
    #[default]
    A,
    /// `ARM_B`: joints 4 to 6 and the gripper.
    B,
}

impl ArmCard {
    /// Both cards, A then B.
    pub const ALL: [ArmCard; 2] = [ArmCard::A, ArmCard::B];

    /// Index (0-based) of the card's first joint in a 6-joint array: 0 for A, 3 for B.
    pub const fn first_joint(self) -> usize {
        match self {
            ArmCard::A => 0,
            ArmCard::B => 3,
        }
    }

    const fn layout(self) -> &'static ArmLayout {
        match self {
            ArmCard::A => &ARM_A,
            ArmCard::B => &ARM_B,
        }
    }
}

/// The signals of one card's command and state messages (both cards share the code).
struct ArmLayout {
    cmd: &'static MessageDef,
    cmd_q: [&'static SignalDef; 3],
    cmd_enable: &'static SignalDef,
    cmd_gripper: Option<&'static SignalDef>,
    cmd_counter: &'static SignalDef,
    state: &'static MessageDef,
    state_q: [&'static SignalDef; 3],
    state_motors: &'static SignalDef,
    state_watchdog: &'static SignalDef,
    state_fault: &'static SignalDef,
    state_hard_stop: &'static SignalDef,
    state_gripper: Option<&'static SignalDef>,
    state_counter: &'static SignalDef,
}

const ARM_A: ArmLayout = {
    use sig::{arm_a_cmd as c, arm_a_state as s};
    ArmLayout {
        cmd: &msg::ARM_A_CMD,
        cmd_q: [&c::Q1, &c::Q2, &c::Q3],
        cmd_enable: &c::ENABLE,
        cmd_gripper: None,
        cmd_counter: &c::COUNTER,
        state: &msg::ARM_A_STATE,
        state_q: [&s::Q1, &s::Q2, &s::Q3],
        state_motors: &s::MOTORS_ENABLED,
        state_watchdog: &s::WATCHDOG_TRIPPED,
        state_fault: &s::FAULT,
        state_hard_stop: &s::HARD_STOP,
        state_gripper: None,
        state_counter: &s::COUNTER,
    }
};

const ARM_B: ArmLayout = {
    use sig::{arm_b_cmd as c, arm_b_state as s};
    ArmLayout {
        cmd: &msg::ARM_B_CMD,
        cmd_q: [&c::Q4, &c::Q5, &c::Q6],
        cmd_enable: &c::ENABLE,
        cmd_gripper: Some(&c::GRIPPER_CMD),
        cmd_counter: &c::COUNTER,
        state: &msg::ARM_B_STATE,
        state_q: [&s::Q4, &s::Q5, &s::Q6],
        state_motors: &s::MOTORS_ENABLED,
        state_watchdog: &s::WATCHDOG_TRIPPED,
        state_fault: &s::FAULT,
        state_hard_stop: &s::HARD_STOP,
        state_gripper: Some(&s::GRIPPER_STATE),
        state_counter: &s::COUNTER,
    }
};

/// Gripper command codes of `ARM_B_CMD.GripperCmd`.
pub mod gripper_cmd {
    /// Keep the gripper as it is.
    pub const HOLD: u8 = 0;
    /// Open the gripper.
    pub const OPEN: u8 = 1;
    /// Close the gripper.
    pub const CLOSE: u8 = 2;
}

/// Joint position setpoints, PC → one arm card (`ARM_A_CMD` or `ARM_B_CMD`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArmCmd {
    /// Which card (A: joints 1-3, B: joints 4-6 and the gripper).
    pub card: ArmCard,
    /// Joint position setpoints of the card's three joints (rad).
    pub q: [f64; 3],
    /// Motors enabled.
    pub enable: bool,
    /// Gripper command (see [`gripper_cmd`]); must be 0 for card A.
    pub gripper_cmd: u8,
    /// Rolling counter (0..16).
    pub counter: u8,
}

impl ArmCmd {
    /// The CAN frame of this message.
    pub fn encode(&self) -> Result<CanFrame, CanMapError> {
        let l = self.card.layout();
        let mut d = [0u8; CAN_MAX_DLEN];
        for (s, &q) in l.cmd_q.iter().zip(&self.q) {
            encode_signal(s, q, &mut d)?;
        }
        put_bool(l.cmd_enable, self.enable, &mut d)?;
        match l.cmd_gripper {
            Some(s) => put_u8(s, self.gripper_cmd, &mut d)?,
            None if self.gripper_cmd != 0 => {
                return Err(CanMapError::OutOfRange {
                    signal: "GripperCmd",
                });
            }
            None => {}
        }
        put_u8(l.cmd_counter, self.counter, &mut d)?;
        Ok(frame_of(l.cmd, d))
    }

    fn read(card: ArmCard, d: &[u8]) -> Self {
        let l = card.layout();
        Self {
            card,
            q: l.cmd_q.map(|s| decode_signal(s, d)),
            enable: get_bool(l.cmd_enable, d),
            gripper_cmd: l.cmd_gripper.map_or(0, |s| get_u8(s, d)),
            counter: get_u8(l.cmd_counter, d),
        }
    }
}

/// Measured joints and card flags, one arm card → PC (`ARM_A_STATE` or `ARM_B_STATE`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArmStateMsg {
    /// Which card.
    pub card: ArmCard,
    /// Measured positions of the card's three joints (rad).
    pub q: [f64; 3],
    /// The motors are powered.
    pub motors_enabled: bool,
    /// The card's command watchdog switched the motors off.
    pub watchdog_tripped: bool,
    /// The card reports a fault.
    pub fault: bool,
    /// Bit k set when the card's joint k (0..3) sits on its hard stop.
    pub hard_stop: u8,
    /// Gripper state (`frames::gripper` codes; 0 for card A).
    pub gripper_state: u8,
    /// Rolling counter (0..16).
    pub counter: u8,
}

impl ArmStateMsg {
    /// The CAN frame of this message.
    pub fn encode(&self) -> Result<CanFrame, CanMapError> {
        let l = self.card.layout();
        let mut d = [0u8; CAN_MAX_DLEN];
        for (s, &q) in l.state_q.iter().zip(&self.q) {
            encode_signal(s, q, &mut d)?;
        }
        put_bool(l.state_motors, self.motors_enabled, &mut d)?;
        put_bool(l.state_watchdog, self.watchdog_tripped, &mut d)?;
        put_bool(l.state_fault, self.fault, &mut d)?;
        put_u8(l.state_hard_stop, self.hard_stop, &mut d)?;
        match l.state_gripper {
            Some(s) => put_u8(s, self.gripper_state, &mut d)?,
            None if self.gripper_state != 0 => {
                return Err(CanMapError::OutOfRange {
                    signal: "GripperState",
                });
            }
            None => {}
        }
        put_u8(l.state_counter, self.counter, &mut d)?;
        Ok(frame_of(l.state, d))
    }

    fn read(card: ArmCard, d: &[u8]) -> Self {
        let l = card.layout();
        Self {
            card,
            q: l.state_q.map(|s| decode_signal(s, d)),
            motors_enabled: get_bool(l.state_motors, d),
            watchdog_tripped: get_bool(l.state_watchdog, d),
            fault: get_bool(l.state_fault, d),
            hard_stop: get_u8(l.state_hard_stop, d),
            gripper_state: l.state_gripper.map_or(0, |s| get_u8(s, d)),
            counter: get_u8(l.state_counter, d),
        }
    }
}

fn encode3(
    def: &MessageDef,
    s: [&SignalDef; 3],
    v: &[f64; 3],
    counter: (&SignalDef, u8),
) -> Result<CanFrame, CanMapError> {
    let mut d = [0u8; CAN_MAX_DLEN];
    for (s, &x) in s.iter().zip(v) {
        encode_signal(s, x, &mut d)?;
    }
    put_u8(counter.0, counter.1, &mut d)?;
    Ok(frame_of(def, d))
}

/// Effort sensor force in the sensor frame, effort card → PC (`EFFORT_FORCE`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EffortForce {
    /// Force Fx, Fy, Fz (N).
    pub f: [f64; 3],
    /// Rolling counter (0..16).
    pub counter: u8,
}

impl EffortForce {
    /// The CAN frame of this message.
    pub fn encode(&self) -> Result<CanFrame, CanMapError> {
        use sig::effort_force as s;
        encode3(
            &msg::EFFORT_FORCE,
            [&s::FX, &s::FY, &s::FZ],
            &self.f,
            (&s::COUNTER, self.counter),
        )
    }

    fn read(d: &[u8]) -> Self {
        use sig::effort_force as s;
        Self {
            f: [&s::FX, &s::FY, &s::FZ].map(|s| decode_signal(s, d)),
            counter: get_u8(&s::COUNTER, d),
        }
    }
}

/// Effort sensor torque in the sensor frame, effort card → PC (`EFFORT_TORQUE`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EffortTorque {
    /// Torque Tx, Ty, Tz (N·m).
    pub t: [f64; 3],
    /// Rolling counter (0..16).
    pub counter: u8,
}

impl EffortTorque {
    /// The CAN frame of this message.
    pub fn encode(&self) -> Result<CanFrame, CanMapError> {
        use sig::effort_torque as s;
        encode3(
            &msg::EFFORT_TORQUE,
            [&s::TX, &s::TY, &s::TZ],
            &self.t,
            (&s::COUNTER, self.counter),
        )
    }

    fn read(d: &[u8]) -> Self {
        use sig::effort_torque as s;
        Self {
            t: [&s::TX, &s::TY, &s::TZ].map(|s| decode_signal(s, d)),
            counter: get_u8(&s::COUNTER, d),
        }
    }
}

/// Number of sonar messages; block `i` carries sensors `4i .. 4i+4`.
pub const SONAR_BLOCKS: usize = 6;

/// The sonar messages and their four range signals, by block (a DBC with another layout
/// does not compile).
const SONAR: [(&MessageDef, &[SignalDef; 4]); SONAR_BLOCKS] = [
    (&msg::SONAR_0, &sig::sonar_0::ALL),
    (&msg::SONAR_1, &sig::sonar_1::ALL),
    (&msg::SONAR_2, &sig::sonar_2::ALL),
    (&msg::SONAR_3, &sig::sonar_3::ALL),
    (&msg::SONAR_4, &sig::sonar_4::ALL),
    (&msg::SONAR_5, &sig::sonar_5::ALL),
];

/// Four sonar ranges, sonar card → PC (`SONAR_0` .. `SONAR_5`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sonar {
    /// Block index (0..6).
    pub block: u8,
    /// Ranges of sensors `4 × block + j` (m); no echo reads the belt's max range.
    pub ranges: [f64; 4],
}

impl Sonar {
    /// The CAN frame of this message.
    pub fn encode(&self) -> Result<CanFrame, CanMapError> {
        let (def, sigs) = SONAR
            .get(usize::from(self.block))
            .ok_or(CanMapError::NoSuchSonarBlock(self.block))?;
        let mut d = [0u8; CAN_MAX_DLEN];
        for (s, &r) in sigs.iter().zip(&self.ranges) {
            encode_signal(s, r, &mut d)?;
        }
        Ok(frame_of(def, d))
    }

    fn read(block: usize, d: &[u8]) -> Option<Self> {
        let (_, sigs) = SONAR.get(block)?;
        Some(Self {
            block: block as u8,
            ranges: sigs.map(|s| decode_signal(&s, d)),
        })
    }
}

/// Any message of the map, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// `BASE_CMD`.
    BaseCmd(BaseCmd),
    /// `BASE_ENC`.
    BaseEnc(BaseEnc),
    /// `BASE_STATUS`.
    BaseStatus(BaseStatus),
    /// `ARM_A_CMD` or `ARM_B_CMD`.
    ArmCmd(ArmCmd),
    /// `ARM_A_STATE` or `ARM_B_STATE`.
    ArmState(ArmStateMsg),
    /// `EFFORT_FORCE`.
    EffortForce(EffortForce),
    /// `EFFORT_TORQUE`.
    EffortTorque(EffortTorque),
    /// `SONAR_0` .. `SONAR_5`.
    Sonar(Sonar),
}

impl Message {
    /// The CAN frame of this message.
    pub fn encode(&self) -> Result<CanFrame, CanMapError> {
        match self {
            Message::BaseCmd(m) => m.encode(),
            Message::BaseEnc(m) => m.encode(),
            Message::BaseStatus(m) => m.encode(),
            Message::ArmCmd(m) => m.encode(),
            Message::ArmState(m) => m.encode(),
            Message::EffortForce(m) => m.encode(),
            Message::EffortTorque(m) => m.encode(),
            Message::Sonar(m) => m.encode(),
        }
    }
}

/// Decodes a frame of the map into its typed message.
///
/// Refuses extended and remote frames, ids the map does not have and a length other than
/// the message's DLC. Values are returned as received (a card's value outside the
/// signal's `[min, max]` is the caller's to judge).
pub fn decode(frame: &CanFrame) -> Result<Message, CanMapError> {
    if frame.extended {
        return Err(CanMapError::ExtendedId(frame.id));
    }
    if frame.rtr {
        return Err(CanMapError::RemoteFrame(frame.id));
    }
    let def = message_def(frame.id).ok_or(CanMapError::UnknownId(frame.id))?;
    if frame.len != def.dlc {
        return Err(CanMapError::WrongLength {
            id: frame.id,
            expected: def.dlc,
            got: frame.len,
        });
    }
    let d = frame.payload();
    Ok(match frame.id {
        ids::BASE_CMD => Message::BaseCmd(BaseCmd::read(d)),
        ids::BASE_ENC => Message::BaseEnc(BaseEnc::read(d)),
        ids::BASE_STATUS => Message::BaseStatus(BaseStatus::read(d)),
        ids::ARM_A_CMD => Message::ArmCmd(ArmCmd::read(ArmCard::A, d)),
        ids::ARM_B_CMD => Message::ArmCmd(ArmCmd::read(ArmCard::B, d)),
        ids::ARM_A_STATE => Message::ArmState(ArmStateMsg::read(ArmCard::A, d)),
        ids::ARM_B_STATE => Message::ArmState(ArmStateMsg::read(ArmCard::B, d)),
        ids::EFFORT_FORCE => Message::EffortForce(EffortForce::read(d)),
        ids::EFFORT_TORQUE => Message::EffortTorque(EffortTorque::read(d)),
        id => {
            let block = SONAR.iter().position(|(m, _)| m.id == id);
            match block.and_then(|b| Sonar::read(b, d)) {
                Some(s) => Message::Sonar(s),
                // In the DBC but without a typed decoder: a test catches this.
                None => return Err(CanMapError::UnknownId(id)),
            }
        }
    })
}
