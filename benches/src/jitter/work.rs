//! The bench as the loops' requester: it keeps both loops at work while they are measured
//! and counts, from their published states, how much of the time they really worked.
//!
//! - The base gets targets that go back and forth along the corridor world; the next one
//!   goes out as soon as the base reports the running one reached (`TARGET_REACHED` in its
//!   state, or the report on `base/report`; a failed target is followed by the next one
//!   too). The arm alternates between two joint targets the same way.
//! - Each running target is renewed every 50 ms with [`Lease::renew`], the requesters'
//!   one lease, so that the 300 ms lease never lapses.
//! - A state *worked* when the base was navigating (mode TARGET and not `TARGET_REACHED`)
//!   or the arm was on a profile (mode TARGET, not `TARGET_REACHED`, and `q_cmd` moved
//!   since the previous state received), its cards answering (no `CARD_SILENT` or
//!   `CARD_FAULT`: the layer holds a target while a card is down). The first target goes
//!   out once a state says the cards answer. The states come every cycle into a queue of a
//!   few; the bench reads them every 2 ms, so it samples most of them (the sequence
//!   numbers say how many were published).
//! - The loop statistics come from each loop's `AgentStatus` (`base/status`,
//!   `arm/status`); the one published when the loop stops covers all its cycles.

use super::Layer;
use harness::lockstep::{arm_target, base_target};
use iceoryx2::node::Node;
use iceoryx2::prelude::ZeroCopySend;
use rt_core::config::KnowledgeBase;
use rt_core::cycle::now_ns;
use rt_core::frames::{
    ARM_JOINTS, AgentStatus, ArmCommand, ArmState, BaseCommand, BaseState, PlantTruth, Report,
    agent, status,
};
use rt_core::odometry::Pose2;
use rt_core::requests::{Lease, LeasedCommand, Mode, Outcome};
use rt_core::services::{
    self, ArmCommandTopic, ArmReportTopic, ArmStateTopic, ArmStatusTopic, BaseCommandTopic,
    BaseReportTopic, BaseStateTopic, BaseStatusTopic, Ipc, PlantTruthTopic, Pub, Sub,
};
use std::fmt::Debug;

/// A target that failed is followed by the next one after this long (ns), so that a
/// loop refusing targets (not ready yet) is not flooded.
const RETRY_NS: u64 = 50_000_000;

/// A card silent or faulted: the layer holds its target (and refuses new ones) until it
/// answers again, so such a state did not do the work.
const CARDS_DOWN: u32 = status::CARD_SILENT | status::CARD_FAULT;

/// Of a loop's states: how many the bench read, how many of those worked, how many the
/// loop published over the same span (by sequence number).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Share {
    /// States read.
    pub sampled: u64,
    /// States read in which the loop worked.
    pub working: u64,
    /// States published from the first read to the last read.
    pub published: u64,
}

impl Share {
    /// The share of working states (0..1); 0 without samples.
    pub fn ratio(&self) -> f64 {
        if self.sampled == 0 {
            0.0
        } else {
            self.working as f64 / self.sampled as f64
        }
    }

    /// The share of published states that were read (0..1).
    pub fn coverage(&self) -> f64 {
        if self.published == 0 {
            0.0
        } else {
            self.sampled as f64 / self.published as f64
        }
    }

    /// Adds another turn's states.
    pub fn add(&mut self, o: &Share) {
        self.sampled += o.sampled;
        self.working += o.working;
        self.published += o.published;
    }
}

/// What the loops did, as their states and reports tell.
#[derive(Debug, Clone, Copy, Default)]
pub struct Work {
    /// Base states read.
    pub base_states: u64,
    /// Base states navigating (mode TARGET, not reached).
    pub base_navigating: u64,
    /// Distance the base's odometry moved (m).
    pub base_distance_m: f64,
    /// Base targets given.
    pub base_targets: u64,
    /// Base targets reached.
    pub base_reached: u64,
    /// Base targets that ended otherwise (blocked, refused, timed out).
    pub base_failed: u64,
    /// Arm states read.
    pub arm_states: u64,
    /// Arm states on a profile (mode TARGET, not reached, `q_cmd` moving).
    pub arm_profiling: u64,
    /// Arm targets given.
    pub arm_targets: u64,
    /// Arm targets reached.
    pub arm_reached: u64,
    /// Arm targets that ended otherwise.
    pub arm_failed: u64,
    /// Commands rejected by OLMRA and OLARA (their last published counts).
    pub rejected: u64,
    /// Why each loop (OLMRA, OLARA) last refused a command (a `Detail` code, 0: never).
    pub last_rejection: [u32; 2],
}

impl Work {
    /// Adds another turn's work.
    pub fn add(&mut self, o: &Work) {
        self.base_states += o.base_states;
        self.base_navigating += o.base_navigating;
        self.base_distance_m += o.base_distance_m;
        self.base_targets += o.base_targets;
        self.base_reached += o.base_reached;
        self.base_failed += o.base_failed;
        self.arm_states += o.arm_states;
        self.arm_profiling += o.arm_profiling;
        self.arm_targets += o.arm_targets;
        self.arm_reached += o.arm_reached;
        self.arm_failed += o.arm_failed;
        self.rejected += o.rejected;
        for (a, b) in self.last_rejection.iter_mut().zip(o.last_rejection) {
            if b != 0 {
                *a = b;
            }
        }
    }
}

/// One state read: when, its sequence number, whether the loop worked in it.
#[derive(Debug, Clone, Copy)]
struct Sample {
    stamp_ns: u64,
    seq: u64,
    working: bool,
}

/// What the bench keeps of one loop's publications.
#[derive(Debug, Default)]
struct Track {
    samples: Vec<Sample>,
    status: Option<AgentStatus>,
    ready: bool,
    rejected: u64,
}

impl Track {
    /// The share over the states stamped up to `until_ns`.
    fn share(&self, until_ns: u64) -> Share {
        let mut s = Share::default();
        let (mut first, mut last) = (None, 0);
        for x in self.samples.iter().filter(|x| x.stamp_ns <= until_ns) {
            s.sampled += 1;
            s.working += u64::from(x.working);
            first.get_or_insert(x.seq);
            last = x.seq;
        }
        s.published = first.map_or(0, |f| last.saturating_sub(f) + 1);
        s
    }
}

/// One loop's running target and the list it comes from.
struct Requester<C> {
    lease: Option<Lease<C>>,
    seq: u64,
    next_id: u64,
    next_after_ns: u64,
}

impl<C: LeasedCommand + Debug + ZeroCopySend + 'static> Requester<C> {
    fn new() -> Self {
        Self {
            lease: None,
            seq: 0,
            next_id: 0,
            next_after_ns: 0,
        }
    }

    /// The request id of the running target.
    fn current(&self) -> Option<u64> {
        self.lease.as_ref().map(Lease::request_id)
    }

    /// Gives the next target (made from its request id) and sends it at once.
    fn give(&mut self, now_ns: u64, make: impl FnOnce(u64) -> C, publisher: &Pub<C>) {
        self.next_id += 1;
        let mut lease = Lease::new(make(self.next_id));
        lease.renew(now_ns, agent::HARNESS, &mut self.seq, publisher);
        self.lease = Some(lease);
    }

    /// Renews the running target when due.
    fn renew(&mut self, now_ns: u64, publisher: &Pub<C>) {
        if let Some(l) = &mut self.lease {
            l.renew(now_ns, agent::HARNESS, &mut self.seq, publisher);
        }
    }

    /// The running target ended (reached or not): the next one is due after `hold_ns`.
    fn ended(&mut self, now_ns: u64, hold_ns: u64) {
        self.lease = None;
        self.next_after_ns = now_ns + hold_ns;
    }
}

/// The bench's ports on one robot's services, the targets it gives and what it counted.
pub struct Commander {
    base_cmd: Pub<BaseCommand>,
    arm_cmd: Pub<ArmCommand>,
    base_state: Sub<BaseState>,
    arm_state: Sub<ArmState>,
    base_status: Sub<AgentStatus>,
    arm_status: Sub<AgentStatus>,
    base_report: Sub<Report>,
    arm_report: Sub<Report>,
    truth: Sub<PlantTruth>,
    base_targets: Vec<Pose2>,
    arm_targets: [[f64; ARM_JOINTS]; 2],
    base: Requester<BaseCommand>,
    arm: Requester<ArmCommand>,
    tracks: [Track; 2],
    last_pose: Option<(f64, f64)>,
    last_q_cmd: Option<[f64; ARM_JOINTS]>,
    idle: bool,
    work: Work,
    _node: Node<Ipc>,
}

fn open_err(e: impl std::fmt::Display) -> String {
    format!("iceoryx2: {e}")
}

impl Commander {
    /// Opens the ports of robot `robot` before its processes start (so that no state is
    /// missed); the base's targets go back and forth between `start` and `goal`, turned
    /// round at each end; `idle`: give no target at all.
    pub fn open(
        robot: &str,
        kb: &KnowledgeBase,
        start: Pose2,
        goal: Pose2,
        idle: bool,
    ) -> Result<Self, String> {
        let node = services::node(&format!("bench-jitter-{robot}")).map_err(open_err)?;
        let a = &kb.arm;
        let mid: [f64; ARM_JOINTS] = std::array::from_fn(|k| 0.5 * (a.q_min[k] + a.q_max[k]));
        let far: [f64; ARM_JOINTS] = std::array::from_fn(|k| mid[k] + 0.4 * (a.q_max[k] - mid[k]));
        let back = |p: Pose2| Pose2 {
            theta: rt_core::odometry::wrap_angle(p.theta + std::f64::consts::PI),
            ..p
        };
        Ok(Self {
            base_cmd: services::publisher::<BaseCommandTopic>(&node, robot).map_err(open_err)?,
            arm_cmd: services::publisher::<ArmCommandTopic>(&node, robot).map_err(open_err)?,
            base_state: services::subscriber::<BaseStateTopic>(&node, robot).map_err(open_err)?,
            arm_state: services::subscriber::<ArmStateTopic>(&node, robot).map_err(open_err)?,
            base_status: services::subscriber::<BaseStatusTopic>(&node, robot).map_err(open_err)?,
            arm_status: services::subscriber::<ArmStatusTopic>(&node, robot).map_err(open_err)?,
            base_report: services::subscriber::<BaseReportTopic>(&node, robot).map_err(open_err)?,
            arm_report: services::subscriber::<ArmReportTopic>(&node, robot).map_err(open_err)?,
            truth: services::subscriber::<PlantTruthTopic>(&node, robot).map_err(open_err)?,
            base_targets: vec![goal, back(start)],
            arm_targets: [far, mid],
            base: Requester::new(),
            arm: Requester::new(),
            tracks: [Track::default(), Track::default()],
            last_pose: None,
            last_q_cmd: None,
            idle,
            work: Work::default(),
            _node: node,
        })
    }

    /// Whether the plant published its ground truth since the last call (it runs).
    pub fn plant_up(&self) -> bool {
        services::take_newest(&self.truth).is_some()
    }

    /// Reads what the loops published since the last call, gives the next targets that
    /// are due and renews the running ones. Call it every few ms.
    pub fn poll(&mut self) {
        let now = now_ns();
        let base_done = self.read_base();
        let arm_done = self.read_arm();
        let (base_report, arm_report) = self.read_reports();
        for (layer, sub) in [
            (Layer::Base, &self.base_status),
            (Layer::Arm, &self.arm_status),
        ] {
            if let Some(s) = services::take_newest(sub) {
                self.tracks[layer.index()].status = Some(s);
            }
        }
        self.work.rejected = self.tracks[0].rejected + self.tracks[1].rejected;
        if self.idle {
            return;
        }

        match (base_done, base_report) {
            (true, _) | (false, Some(true)) => {
                self.work.base_reached += 1;
                self.base.ended(now, 0);
            }
            (false, Some(false)) => {
                self.work.base_failed += 1;
                self.base.ended(now, RETRY_NS);
            }
            (false, None) => {}
        }
        if self.base.lease.is_none() && self.tracks[0].ready && now >= self.base.next_after_ns {
            let n = self.base_targets.len();
            let goal = self.base_targets[self.work.base_targets as usize % n];
            self.base
                .give(now, |id| base_target(goal, id), &self.base_cmd);
            self.work.base_targets += 1;
        }
        self.base.renew(now, &self.base_cmd);

        match (arm_done, arm_report) {
            (true, _) | (false, Some(true)) => {
                self.work.arm_reached += 1;
                self.arm.ended(now, 0);
            }
            (false, Some(false)) => {
                self.work.arm_failed += 1;
                self.arm.ended(now, RETRY_NS);
            }
            (false, None) => {}
        }
        if self.arm.lease.is_none() && self.tracks[1].ready && now >= self.arm.next_after_ns {
            let q = self.arm_targets[self.work.arm_targets as usize % 2];
            self.arm.give(now, |id| arm_target(q, id), &self.arm_cmd);
            self.work.arm_targets += 1;
        }
        self.arm.renew(now, &self.arm_cmd);
    }

    /// Reads the base states; true when one says the running target is reached.
    fn read_base(&mut self) -> bool {
        let mut reached_now = false;
        let current = self.base.current();
        let track = &mut self.tracks[0];
        while let Ok(Some(sample)) = self.base_state.receive() {
            let s = *sample.payload();
            let reached = s.flags & status::TARGET_REACHED != 0;
            let cards_ok = s.flags & CARDS_DOWN == 0;
            let working = Mode::try_from(s.mode) == Ok(Mode::Target) && !reached && cards_ok;
            track.samples.push(Sample {
                stamp_ns: s.header.stamp_ns,
                seq: s.header.seq,
                working,
            });
            track.ready |= cards_ok;
            track.rejected = s.rejected;
            let w = &mut self.work;
            w.last_rejection[0] = s.last_rejection;
            w.base_states += 1;
            w.base_navigating += u64::from(working);
            if let Some((x, y)) = self.last_pose {
                w.base_distance_m += (s.x - x).hypot(s.y - y);
            }
            self.last_pose = Some((s.x, s.y));
            reached_now |= reached && current == Some(s.request_id);
        }
        reached_now
    }

    /// Reads the arm states; true when one says the running target is reached.
    fn read_arm(&mut self) -> bool {
        let mut reached_now = false;
        let current = self.arm.current();
        let track = &mut self.tracks[1];
        while let Ok(Some(sample)) = self.arm_state.receive() {
            let s = *sample.payload();
            let reached = s.flags & status::TARGET_REACHED != 0;
            let moving = self.last_q_cmd.is_some_and(|q| q != s.q_cmd);
            self.last_q_cmd = Some(s.q_cmd);
            let cards_ok = s.flags & CARDS_DOWN == 0;
            let working =
                Mode::try_from(s.mode) == Ok(Mode::Target) && !reached && moving && cards_ok;
            track.samples.push(Sample {
                stamp_ns: s.header.stamp_ns,
                seq: s.header.seq,
                working,
            });
            track.ready |= cards_ok;
            track.rejected = s.rejected;
            self.work.last_rejection[1] = s.last_rejection;
            self.work.arm_states += 1;
            self.work.arm_profiling += u64::from(working);
            reached_now |= reached && current == Some(s.request_id);
        }
        reached_now
    }

    /// The reports for the running targets: `Some(true)` reached, `Some(false)` ended
    /// otherwise (base, arm).
    fn read_reports(&mut self) -> (Option<bool>, Option<bool>) {
        let ended = |sub: &Sub<Report>, current: Option<u64>| {
            let mut out = None;
            while let Ok(Some(r)) = sub.receive() {
                let r = r.payload();
                if r.requester == agent::HARNESS && current == Some(r.request_id) {
                    out = Some(Outcome::try_from(r.outcome) == Ok(Outcome::Done));
                }
            }
            out
        };
        (
            ended(&self.base_report, self.base.current()),
            ended(&self.arm_report, self.arm.current()),
        )
    }

    /// Whether both loops have published a state whose cards are heard.
    pub fn loops_ready(&self) -> bool {
        self.tracks.iter().all(|t| t.ready)
    }

    /// The newest status of a loop, if one came.
    pub fn status(&self, layer: Layer) -> Option<&AgentStatus> {
        self.tracks[layer.index()].status.as_ref()
    }

    /// The share of a loop's working states, over the states its newest status covers
    /// (stamped no later than it); all states read when no status came.
    pub fn share(&self, layer: Layer) -> Share {
        let t = &self.tracks[layer.index()];
        t.share(t.status.map_or(u64::MAX, |s| s.header.stamp_ns))
    }

    /// What the loops did so far.
    pub fn work(&self) -> Work {
        self.work
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(states: &[(u64, u64, bool)]) -> Track {
        Track {
            samples: states
                .iter()
                .map(|&(stamp_ns, seq, working)| Sample {
                    stamp_ns,
                    seq,
                    working,
                })
                .collect(),
            ..Track::default()
        }
    }

    #[test]
    fn the_share_counts_only_the_states_the_status_covers() {
        // States 1..=10 read with gaps (4 and 7 missed), the last two after the status.
        let t = track(&[
            (10, 1, false),
            (20, 2, true),
            (30, 3, true),
            (50, 5, true),
            (60, 6, false),
            (80, 8, true),
            (90, 9, true),
            (100, 10, false),
        ]);
        let s = t.share(80);
        assert_eq!((s.sampled, s.working, s.published), (6, 4, 8));
        assert!((s.ratio() - 4.0 / 6.0).abs() < 1e-12);
        assert!((s.coverage() - 6.0 / 8.0).abs() < 1e-12);
        assert_eq!(t.share(5), Share::default());
        assert_eq!(Share::default().ratio(), 0.0);
    }
}
