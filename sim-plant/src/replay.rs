//! Replay of candump traces, in both directions, on a virtual clock taken from the trace.
//!
//! - [`replay_plant`]: the trace's PC → card frames (BASE_CMD, ARM_A_CMD, ARM_B_CMD) drive
//!   the simulated cards at their recorded times; the cards' frames come out.
//! - [`replay_controller`]: the trace's card → PC frames of one role (base: BASE_ENC,
//!   BASE_STATUS, SONAR_*; arm: ARM_A_STATE, ARM_B_STATE, EFFORT_*) drive an operative
//!   layer (OLMRA or OLARA) stepped at its loop period; the commands it sends come out,
//!   optionally after giving it a target.
//!
//! Virtual time 0 is the trace's first record (its `t_us` is epoch time: only differences
//! count); output records are stamped trace start + virtual time. Records with a time
//! earlier than their predecessor's are taken at the predecessor's time. Nothing reads a
//! wall clock and the plant's noise is seeded: the same trace in gives the same bytes out.
//!
//! Causality at equal time stamps: a lockstep trace stamps a layer's command, the cards'
//! frames sent just before it and the answer to it with the same microsecond. A layer
//! stepped at time t is therefore fed the frames stamped before t, and those stamped t
//! that precede, in trace order, its own first command stamped t (if the trace has one);
//! the rest wait for its next step. Replaying a lockstep trace thus reproduces the
//! recorded frames exactly.

use crate::lockstep::{CLOCK_ORIGIN_NS, arm_target, base_target};
use crate::plant::{Plant, PlantOptions};
use crate::world::World;
use operative::{MemoryArmIo, MemoryBaseIo, Olara, Olmra};
use rt_core::can::map::{ids, message_def};
use rt_core::can::trace::{TraceError, TraceRecord, TraceWriteError, TraceWriter};
use rt_core::can::{CanBus, CanBusError, CanFrame};
use rt_core::config::KnowledgeBase;
use rt_core::frames::{ARM_JOINTS, ArmCommand, BaseCommand, Header, agent, arm_cmd};
use rt_core::odometry::Pose2;
use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a replay failed.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// The input trace could not be read or parsed (the line is named).
    #[error("{}: {source}", path.display())]
    Trace {
        /// The trace file.
        path: PathBuf,
        /// What went wrong, with the line number.
        source: TraceError,
    },
    /// The output could not be written.
    #[error("{}: {source}", path.display())]
    Write {
        /// The output file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The trace has no frame this replay direction takes.
    #[error("the trace has no {0} frames")]
    NothingToReplay(&'static str),
}

/// The PC → card ids that drive [`replay_plant`].
pub const PC_TO_CARD: [u32; 3] = [ids::BASE_CMD, ids::ARM_A_CMD, ids::ARM_B_CMD];

/// Which operative layer [`replay_controller`] drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// OLMRA, the base loop.
    Base,
    /// OLARA, the arm loop.
    Arm,
}

impl Role {
    /// The card → PC messages this layer reads.
    pub fn inputs(self) -> &'static [u32] {
        match self {
            Role::Base => &BASE_INPUTS,
            Role::Arm => &ARM_INPUTS,
        }
    }

    /// The PC → card messages this layer sends.
    pub fn outputs(self) -> &'static [u32] {
        match self {
            Role::Base => &PC_TO_CARD[..1],
            Role::Arm => &PC_TO_CARD[1..],
        }
    }
}

const BASE_INPUTS: [u32; 8] = [
    ids::BASE_ENC,
    ids::BASE_STATUS,
    ids::SONAR_0,
    ids::SONAR_1,
    ids::SONAR_2,
    ids::SONAR_3,
    ids::SONAR_4,
    ids::SONAR_5,
];
const ARM_INPUTS: [u32; 4] = [
    ids::ARM_A_STATE,
    ids::ARM_B_STATE,
    ids::EFFORT_FORCE,
    ids::EFFORT_TORQUE,
];

/// A target for [`replay_controller`], given to the layer at virtual time `at_ns`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Drive the base to a pose.
    Base(Pose2),
    /// Move the joints to positions (rad).
    Arm([f64; ARM_JOINTS]),
    /// Open the gripper.
    GripperOpen,
    /// Close the gripper.
    GripperClose,
}

impl Target {
    /// Parses a command-line target for `role`: base `x_m,y_m,theta_deg`; arm
    /// `q1,..,q6` in degrees, or `open` / `close` for the gripper.
    pub fn parse(role: Role, text: &str) -> Result<Self, String> {
        let t = text.trim();
        if role == Role::Arm && t.eq_ignore_ascii_case("open") {
            return Ok(Target::GripperOpen);
        }
        if role == Role::Arm && t.eq_ignore_ascii_case("close") {
            return Ok(Target::GripperClose);
        }
        let xs: Vec<f64> = t
            .split(',')
            .map(|x| x.trim().parse::<f64>().map_err(|e| format!("`{x}`: {e}")))
            .collect::<Result<_, _>>()?;
        if let Some(x) = xs.iter().find(|x| !x.is_finite()) {
            return Err(format!("{x} is not a finite number"));
        }
        match (role, xs.as_slice()) {
            (Role::Base, &[x, y, th]) => Ok(Target::Base(Pose2 {
                x,
                y,
                theta: th.to_radians(),
            })),
            (Role::Base, _) => Err(format!(
                "a base target is x_m,y_m,theta_deg (3 numbers), got {}",
                xs.len()
            )),
            (Role::Arm, q) if q.len() == ARM_JOINTS => {
                let mut out = [0.0; ARM_JOINTS];
                for (o, d) in out.iter_mut().zip(q) {
                    *o = d.to_radians();
                }
                Ok(Target::Arm(out))
            }
            (Role::Arm, _) => Err(format!(
                "an arm target is q1..q6 in degrees (6 numbers) or open/close, got {}",
                xs.len()
            )),
        }
    }
}

/// Options of [`replay_controller`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerReplay {
    /// Which layer.
    pub role: Role,
    /// The target, if any.
    pub target: Option<Target>,
    /// When the target is given (virtual ns after the trace's start).
    pub target_at_ns: u64,
    /// Request id of the target command.
    pub request_id: u64,
}

/// A bus whose receive queue the replay fills and whose sent frames it collects.
#[derive(Debug, Default)]
struct ReplayBus {
    inbox: VecDeque<CanFrame>,
    sent: Vec<CanFrame>,
}

impl CanBus for ReplayBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanBusError> {
        frame.validate()?;
        self.sent.push(*frame);
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanBusError> {
        Ok(self.inbox.pop_front())
    }
}

fn is_one_of(f: &CanFrame, set: &[u32]) -> bool {
    !f.extended && set.contains(&f.id)
}

/// The records with their virtual times (µs after the first record), never decreasing.
fn virtual_times(records: &[TraceRecord]) -> Vec<u64> {
    let start = records.first().map_or(0, |r| r.t_us);
    let mut last = 0;
    records
        .iter()
        .map(|r| {
            last = r.t_us.saturating_sub(start).max(last);
            last
        })
        .collect()
}

fn out_record(start_us: u64, t_ns: u64, iface: &str, frame: CanFrame) -> Option<TraceRecord> {
    TraceRecord::new(start_us + t_ns / 1000, iface, frame, None)
}

fn iface_of(records: &[TraceRecord]) -> String {
    records
        .first()
        .map_or_else(|| "can0".to_owned(), |r| r.iface.as_str().to_owned())
}

/// Direction (a): the cards and physics driven by the trace's PC → card frames.
///
/// The plant steps in whole `options.max_substep_ns` periods of virtual time, and to each
/// command's exact time; it runs on for `tail_ns` after the last command. Returns the
/// cards' frames, stamped with their virtual time.
pub fn replay_plant(
    kb: &KnowledgeBase,
    world: &World,
    seed: u64,
    options: PlantOptions,
    records: &[TraceRecord],
    tail_ns: u64,
) -> Result<Vec<TraceRecord>, ReplayError> {
    let times = virtual_times(records);
    let start_us = records.first().map_or(0, |r| r.t_us);
    let iface = iface_of(records);
    let period = options.max_substep_ns.max(1000);
    let mut plant = Plant::with_options(kb, world, seed, options);
    let mut bus = ReplayBus::default();
    let mut out = Vec::new();
    let inputs: Vec<(u64, CanFrame)> = records
        .iter()
        .zip(&times)
        .filter(|(r, _)| is_one_of(&r.frame, &PC_TO_CARD))
        .map(|(r, &t)| (t * 1000, r.frame))
        .collect();
    if inputs.is_empty() {
        return Err(ReplayError::NothingToReplay(
            "PC → card (BASE_CMD, ARM_A_CMD, ARM_B_CMD)",
        ));
    }
    let end = inputs.last().map_or(0, |(t, _)| *t) + tail_ns;
    let mut flush = |plant: &Plant, bus: &mut ReplayBus| {
        for f in bus.sent.drain(..) {
            out.extend(out_record(start_us, plant.time_ns(), &iface, f));
        }
    };
    let mut next = 0;
    loop {
        // Every command due now is delivered and answered at this instant.
        let now = plant.time_ns();
        let mut delivered = false;
        while next < inputs.len() && inputs[next].0 <= now {
            bus.inbox.push_back(inputs[next].1);
            next += 1;
            delivered = true;
        }
        if delivered {
            plant.step(0, &mut bus);
            flush(&plant, &mut bus);
        }
        if now >= end {
            break;
        }
        let grid = (now / period + 1) * period;
        let to = inputs
            .get(next)
            .map_or(grid, |(t, _)| (*t).min(grid))
            .min(end);
        plant.step(to - now, &mut bus);
        flush(&plant, &mut bus);
    }
    Ok(out)
}

/// Direction (b): an operative layer driven by the trace's card → PC frames of its role.
///
/// The layer steps every loop period from the trace's start until its last record of
/// those frames; returns the frames it sent, stamped with their virtual time.
pub fn replay_controller(
    kb: &KnowledgeBase,
    start: Pose2,
    replay: ControllerReplay,
    records: &[TraceRecord],
) -> Result<Vec<TraceRecord>, ReplayError> {
    let times = virtual_times(records);
    let start_us = records.first().map_or(0, |r| r.t_us);
    let iface = iface_of(records);
    let (inputs, outputs) = (replay.role.inputs(), replay.role.outputs());
    let Some(last) = records
        .iter()
        .zip(&times)
        .rev()
        .find(|(r, _)| is_one_of(&r.frame, inputs))
    else {
        return Err(ReplayError::NothingToReplay(match replay.role {
            Role::Base => "base card → PC (BASE_ENC, BASE_STATUS, SONAR_*)",
            Role::Arm => "arm card → PC (ARM_A_STATE, ARM_B_STATE, EFFORT_*)",
        }));
    };
    let end_ns = *last.1 * 1000;
    let mut layer = Layer::new(kb, start, replay.role);
    let period = layer.period_ns();
    let mut bus = ReplayBus::default();
    let mut out = Vec::new();
    let mut next = 0;
    let mut given = replay.target.is_none();
    let mut seq = 0;
    let mut next_renew_ns = 0;
    let mut t = 0u64;
    while t <= end_ns {
        // Feed what the layer would have received by its step at t (see the module docs).
        let t_us = t / 1000;
        let cut = (next..records.len())
            .find(|&i| {
                times[i] > t_us || (times[i] == t_us && is_one_of(&records[i].frame, outputs))
            })
            .unwrap_or(records.len());
        for r in &records[next..cut] {
            if is_one_of(&r.frame, inputs) {
                bus.inbox.push_back(r.frame);
            }
        }
        next = cut;
        // The target is given at target_at_ns and renewed every RENEW_NS (its lease), as
        // the lockstep harness that recorded the trace did; a renewal changes nothing else.
        let leased = matches!(replay.target, Some(Target::Base(_) | Target::Arm(_)));
        let renew = given && leased && t >= next_renew_ns;
        if (!given && t >= replay.target_at_ns) || renew {
            given = true;
            next_renew_ns = t + crate::lockstep::RENEW_NS;
            seq += 1;
            let header = Header::new(agent::HARNESS, seq, CLOCK_ORIGIN_NS + t);
            layer.command(header, replay.target, replay.request_id);
        }
        layer.step(CLOCK_ORIGIN_NS + t, &mut bus);
        for f in bus.sent.drain(..) {
            out.extend(out_record(start_us, t, &iface, f));
        }
        t += period;
    }
    Ok(out)
}

/// One of the two layers with its memory io.
enum Layer {
    Base(Box<Olmra>, Box<MemoryBaseIo>),
    Arm(Box<Olara>, Box<MemoryArmIo>),
}

impl Layer {
    fn new(kb: &KnowledgeBase, start: Pose2, role: Role) -> Self {
        match role {
            Role::Base => Layer::Base(Box::new(Olmra::new(kb, start)), Box::default()),
            Role::Arm => Layer::Arm(Box::new(Olara::new(kb)), Box::default()),
        }
    }

    fn period_ns(&self) -> u64 {
        match self {
            Layer::Base(l, _) => l.period_ns(),
            Layer::Arm(l, _) => l.period_ns(),
        }
    }

    fn command(&mut self, header: Header, target: Option<Target>, request_id: u64) {
        match (self, target) {
            (Layer::Base(_, io), Some(Target::Base(p))) => {
                io.push_command(BaseCommand {
                    header,
                    ..base_target(p, request_id)
                });
            }
            (Layer::Arm(_, io), Some(t)) => {
                let cmd = match t {
                    Target::Arm(q) => arm_target(q, request_id),
                    Target::GripperOpen => ArmCommand {
                        kind: arm_cmd::GRIPPER_OPEN,
                        request_id,
                        ..ArmCommand::default()
                    },
                    Target::GripperClose => ArmCommand {
                        kind: arm_cmd::GRIPPER_CLOSE,
                        request_id,
                        ..ArmCommand::default()
                    },
                    Target::Base(_) => return,
                };
                io.push_command(ArmCommand { header, ..cmd });
            }
            _ => {}
        }
    }

    fn step(&mut self, now_ns: u64, bus: &mut ReplayBus) {
        match self {
            Layer::Base(l, io) => l.step(now_ns, bus, &mut **io),
            Layer::Arm(l, io) => l.step(now_ns, bus, &mut **io),
        }
    }
}

/// Reads a candump trace; errors name the file and the line.
pub fn read_trace(path: &Path) -> Result<Vec<TraceRecord>, ReplayError> {
    rt_core::can::trace::read_trace(path).map_err(|source| ReplayError::Trace {
        path: path.to_owned(),
        source,
    })
}

/// Writes records as candump lines.
pub fn write_trace(path: &Path, records: &[TraceRecord]) -> Result<(), ReplayError> {
    let werr = |source: std::io::Error| ReplayError::Write {
        path: path.to_owned(),
        source,
    };
    let file = std::fs::File::create(path).map_err(werr)?;
    let mut w = TraceWriter::new(std::io::BufWriter::new(file));
    for r in records {
        match w.write(r) {
            Ok(()) | Err(TraceWriteError::Malformed) => {}
            Err(TraceWriteError::Io(kind)) => return Err(werr(kind.into())),
        }
    }
    w.flush().map_err(werr)?;
    w.into_inner().flush().map_err(werr)
}

/// The records as candump text (one line each).
pub fn to_text(records: &[TraceRecord]) -> String {
    let mut s = String::new();
    for r in records {
        s.push_str(&r.to_string());
        s.push('\n');
    }
    s
}

/// The map's name of a frame's message (`BASE_CMD`), or `?`.
pub fn message_name(f: &CanFrame) -> &'static str {
    if f.extended {
        "?"
    } else {
        message_def(f.id).map_or("?", |m| m.name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_parse_with_units() {
        match Target::parse(Role::Base, "1, 2, 90").unwrap() {
            Target::Base(p) => assert!(
                p.x == 1.0 && p.y == 2.0 && (p.theta - std::f64::consts::FRAC_PI_2).abs() < 1e-15
            ),
            t => panic!("{t:?}"),
        }
        assert!(
            matches!(Target::parse(Role::Arm, "10,0,0,0,0,-10"), Ok(Target::Arm(q)) if (q[0] - 10f64.to_radians()).abs() < 1e-15)
        );
        assert_eq!(Target::parse(Role::Arm, "Close"), Ok(Target::GripperClose));
        assert!(
            Target::parse(Role::Base, "1,2")
                .unwrap_err()
                .contains("3 numbers")
        );
        assert!(
            Target::parse(Role::Arm, "1,x,3")
                .unwrap_err()
                .contains("`x`")
        );
        assert!(Target::parse(Role::Base, "open").is_err());
    }

    #[test]
    fn virtual_time_never_goes_back() {
        let f = CanFrame::new(0x110, &[0; 6]).unwrap();
        let recs: Vec<TraceRecord> = [1_000_000u64, 1_000_500, 1_000_200, 1_002_000]
            .iter()
            .map(|&t| TraceRecord::new(t, "can0", f, None).unwrap())
            .collect();
        assert_eq!(virtual_times(&recs), vec![0, 500, 500, 2000]);
    }
}
