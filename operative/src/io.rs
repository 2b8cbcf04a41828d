//! The non-CAN side of the operative layers ("Communication" in the paper): commands in,
//! state and sensor frames out. One trait per layer, implemented over iceoryx2 ports for
//! the deployed process and over plain memory for lockstep simulation, replay and tests.
//!
//! Every method runs inside the RT cycle: none may block, lock or allocate. The iceoryx2
//! implementations copy a frame into a loaned sample and send it, and receive by taking
//! samples from the subscriber queue; the laser scan is read in place from its sample.
//!
//! Measured (`tests/no_alloc.rs`): receiving from iceoryx2 0.10 does not allocate, but
//! every `Publisher::loan_uninit` does: it creates a 48-byte `Rc` for the sample's shared
//! state (`SingleThreaded` arc policy of `ipc::Service`), freed when the sample is sent.
//! The binaries therefore install `rt_core::rt_alloc::RtAllocator`, which serves the RT
//! thread from a pre-faulted fixed-block pool: no system heap call, no lock, no page
//! fault on the RT thread (`tests/no_alloc_iceoryx.rs` proves 0 system-heap calls with
//! real ports). The memory implementations and the layers themselves do not allocate.

use crate::layer::{CommandQueue, LayerIo};
use crate::supervision::COMMANDS_PER_CYCLE;
use iceoryx2::node::Node;
use iceoryx2::prelude::ZeroCopySend;
use rt_core::frames::{ArmCommand, ArmState, BaseCommand, BaseState, LaserScan, Report, SonarRing};
use rt_core::services::{
    self, ArmCommandTopic, ArmReportTopic, ArmStateTopic, BaseCommandTopic, BaseReportTopic,
    BaseStateTopic, Ipc, LaserTopic, Pub, ServiceError, SonarTopic, Sub,
};

/// What OLMRA exchanges besides CAN: its commands and reports ([`LayerIo`]; the cycle
/// takes the waiting commands until `None`, at most [`COMMANDS_PER_CYCLE`] a cycle, and
/// gates every command in order, so a STOP or ESTOP followed by another command in the
/// same period is never lost), the laser, its state and the sonar belt.
pub trait BaseIo: LayerIo<Command = BaseCommand> {
    /// Calls `f` with the newest laser scan if one arrived since the last call (older
    /// waiting scans are dropped); the scan is lent, not copied, where the transport allows.
    fn newest_laser<F: FnOnce(&LaserScan)>(&mut self, f: F);
    /// Publishes the base state of this cycle.
    fn publish_state(&mut self, state: &BaseState);
    /// Publishes a complete sonar belt.
    fn publish_sonar(&mut self, ring: &SonarRing);
}

/// What OLARA exchanges besides CAN: its commands and reports ([`LayerIo`]) and its state.
pub trait ArmIo: LayerIo<Command = ArmCommand> {
    /// Publishes the arm state of this cycle.
    fn publish_state(&mut self, state: &ArmState);
}

/// Reports the memory implementations keep (the oldest is dropped when full).
pub const MEMORY_REPORTS: usize = 16;

/// The reports a memory implementation received, oldest first, and their count.
#[derive(Debug, Clone, Default)]
pub struct ReportLog {
    reports: heapless::Deque<Report, MEMORY_REPORTS>,
    total: u64,
}

impl ReportLog {
    fn push(&mut self, report: &Report) {
        push_overwrite(&mut self.reports, *report);
        self.total += 1;
    }

    /// Takes the reports kept so far, oldest first.
    pub fn take(&mut self) -> Vec<Report> {
        let mut v = Vec::with_capacity(self.reports.len());
        while let Some(r) = self.reports.pop_front() {
            v.push(r);
        }
        v
    }

    /// The newest report kept, if any.
    pub fn last(&self) -> Option<&Report> {
        self.reports.back()
    }

    /// Reports published since start.
    pub fn total(&self) -> u64 {
        self.total
    }
}

/// Capacity of the command queue of the memory implementations.
pub const MEMORY_COMMANDS: usize = COMMANDS_PER_CYCLE;

/// Pushes onto a full-capacity queue, dropping the oldest entry when full (as an iceoryx2
/// subscriber buffer does). Returns true when an entry was dropped.
fn push_overwrite<T, const N: usize>(q: &mut heapless::Deque<T, N>, v: T) -> bool {
    let mut dropped = false;
    if q.is_full() {
        q.pop_front();
        dropped = true;
    }
    let _ = q.push_back(v);
    dropped
}

/// The part of a memory io every layer has: the command queue and the reports.
#[derive(Debug, Clone)]
pub struct MemoryLink<C> {
    commands: heapless::Deque<C, MEMORY_COMMANDS>,
    /// The reports the layer published.
    pub reports: ReportLog,
}

impl<C> Default for MemoryLink<C> {
    fn default() -> Self {
        Self {
            commands: heapless::Deque::new(),
            reports: ReportLog::default(),
        }
    }
}

impl<C> MemoryLink<C> {
    /// Queues a command for the next cycle; returns true if the queue was full and the
    /// oldest command was dropped.
    pub fn push_command(&mut self, cmd: C) -> bool {
        push_overwrite(&mut self.commands, cmd)
    }

    /// Commands waiting.
    pub fn pending_commands(&self) -> usize {
        self.commands.len()
    }
}

impl<C> LayerIo for MemoryLink<C> {
    type Command = C;

    fn next_command(&mut self) -> Option<C> {
        self.commands.pop_front()
    }

    fn publish_report(&mut self, report: &Report) {
        self.reports.push(report);
    }
}

/// [`BaseIo`] in memory: commands are queued by the caller, the last state and sonar belt
/// are kept for it to read. All storage is allocated in [`new`](Self::new).
pub struct MemoryBaseIo {
    /// Commands in, reports out.
    pub link: MemoryLink<BaseCommand>,
    laser: Box<LaserScan>,
    laser_new: bool,
    state: BaseState,
    states: u64,
    sonar: SonarRing,
    sonars: u64,
}

impl Default for MemoryBaseIo {
    fn default() -> Self {
        Self::new()
    }
}

impl MemoryBaseIo {
    /// Empty queues, no laser scan.
    pub fn new() -> Self {
        Self {
            link: MemoryLink::default(),
            laser: Box::default(),
            laser_new: false,
            state: BaseState::default(),
            states: 0,
            sonar: SonarRing::default(),
            sonars: 0,
        }
    }

    /// Queues a command for the next cycle; returns true if the queue was full and the
    /// oldest command was dropped.
    pub fn push_command(&mut self, cmd: BaseCommand) -> bool {
        self.link.push_command(cmd)
    }

    /// Commands waiting.
    pub fn pending_commands(&self) -> usize {
        self.link.pending_commands()
    }

    /// The reports OLMRA published.
    pub fn reports(&mut self) -> &mut ReportLog {
        &mut self.link.reports
    }

    /// Offers a laser scan (copied) to the next cycle.
    pub fn set_laser(&mut self, scan: &LaserScan) {
        *self.laser = *scan;
        self.laser_new = true;
    }

    /// The last state published (default before the first).
    pub fn state(&self) -> &BaseState {
        &self.state
    }

    /// States published since start.
    pub fn states_published(&self) -> u64 {
        self.states
    }

    /// The last sonar belt published, if any.
    pub fn sonar(&self) -> Option<&SonarRing> {
        (self.sonars > 0).then_some(&self.sonar)
    }

    /// Sonar belts published since start.
    pub fn sonars_published(&self) -> u64 {
        self.sonars
    }
}

impl LayerIo for MemoryBaseIo {
    type Command = BaseCommand;

    fn next_command(&mut self) -> Option<BaseCommand> {
        self.link.next_command()
    }

    fn publish_report(&mut self, report: &Report) {
        self.link.publish_report(report);
    }
}

impl CommandQueue for MemoryBaseIo {
    fn push_command(&mut self, cmd: BaseCommand) -> bool {
        self.link.push_command(cmd)
    }
}

impl BaseIo for MemoryBaseIo {
    fn newest_laser<F: FnOnce(&LaserScan)>(&mut self, f: F) {
        if self.laser_new {
            self.laser_new = false;
            f(&self.laser);
        }
    }

    fn publish_state(&mut self, state: &BaseState) {
        self.state = *state;
        self.states += 1;
    }

    fn publish_sonar(&mut self, ring: &SonarRing) {
        self.sonar = *ring;
        self.sonars += 1;
    }
}

/// [`ArmIo`] in memory (see [`MemoryBaseIo`]).
pub struct MemoryArmIo {
    /// Commands in, reports out.
    pub link: MemoryLink<ArmCommand>,
    state: ArmState,
    states: u64,
}

impl Default for MemoryArmIo {
    fn default() -> Self {
        Self::new()
    }
}

impl MemoryArmIo {
    /// An empty command queue.
    pub fn new() -> Self {
        Self {
            link: MemoryLink::default(),
            state: ArmState::default(),
            states: 0,
        }
    }

    /// Queues a command for the next cycle; returns true if the oldest was dropped.
    pub fn push_command(&mut self, cmd: ArmCommand) -> bool {
        self.link.push_command(cmd)
    }

    /// Commands waiting.
    pub fn pending_commands(&self) -> usize {
        self.link.pending_commands()
    }

    /// The reports OLARA published.
    pub fn reports(&mut self) -> &mut ReportLog {
        &mut self.link.reports
    }

    /// The last state published (default before the first).
    pub fn state(&self) -> &ArmState {
        &self.state
    }

    /// States published since start.
    pub fn states_published(&self) -> u64 {
        self.states
    }
}

impl LayerIo for MemoryArmIo {
    type Command = ArmCommand;

    fn next_command(&mut self) -> Option<ArmCommand> {
        self.link.next_command()
    }

    fn publish_report(&mut self, report: &Report) {
        self.link.publish_report(report);
    }
}

impl CommandQueue for MemoryArmIo {
    fn push_command(&mut self, cmd: ArmCommand) -> bool {
        self.link.push_command(cmd)
    }
}

impl ArmIo for MemoryArmIo {
    fn publish_state(&mut self, state: &ArmState) {
        self.state = *state;
        self.states += 1;
    }
}

/// Frames an iceoryx2 io published, and those it could not (no sample could be loaned).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PublishCounts {
    /// Frames published since open.
    pub published: u64,
    /// Frames that could not be published.
    pub errors: u64,
}

impl PublishCounts {
    /// Publishes `v` on `port`, counting it or its failure.
    pub fn publish<T: Copy + core::fmt::Debug + ZeroCopySend + 'static>(
        &mut self,
        port: &Pub<T>,
        v: T,
    ) {
        match services::publish(port, v) {
            Ok(()) => self.published += 1,
            Err(_) => self.errors += 1,
        }
    }
}

/// The part of an iceoryx2 io every layer has: the command subscriber, the report
/// publisher and the publish counts of all its ports.
pub struct IceoryxLink<C: Copy + core::fmt::Debug + ZeroCopySend + 'static> {
    commands: Sub<C>,
    report: Pub<Report>,
    /// What the io's ports published.
    pub counts: PublishCounts,
}

impl<C: Copy + core::fmt::Debug + ZeroCopySend + 'static> IceoryxLink<C> {
    /// The command and report ports of one layer.
    pub fn new(commands: Sub<C>, report: Pub<Report>) -> Self {
        Self {
            commands,
            report,
            counts: PublishCounts::default(),
        }
    }
}

impl<C: Copy + core::fmt::Debug + ZeroCopySend + 'static> LayerIo for IceoryxLink<C> {
    type Command = C;

    fn next_command(&mut self) -> Option<C> {
        match self.commands.receive() {
            Ok(Some(sample)) => Some(*sample.payload()),
            _ => None,
        }
    }

    fn publish_report(&mut self, report: &Report) {
        self.counts.publish(&self.report, *report);
    }
}

/// [`BaseIo`] over iceoryx2: subscribes to the base command and laser topics, publishes
/// the base state, sonar and report topics of one robot. Not `Send` (iceoryx2 ports are
/// not): build it on the thread that runs the cycle.
pub struct IceoryxBaseIo {
    /// Commands in, reports out, counters.
    pub link: IceoryxLink<BaseCommand>,
    laser: Sub<LaserScan>,
    state: Pub<BaseState>,
    sonar: Pub<SonarRing>,
}

impl IceoryxBaseIo {
    /// Opens the ports on `node` for robot `robot`.
    pub fn open(node: &Node<Ipc>, robot: &str) -> Result<Self, ServiceError> {
        Ok(Self {
            link: IceoryxLink::new(
                services::subscriber::<BaseCommandTopic>(node, robot)?,
                services::publisher::<BaseReportTopic>(node, robot)?,
            ),
            laser: services::subscriber::<LaserTopic>(node, robot)?,
            state: services::publisher::<BaseStateTopic>(node, robot)?,
            sonar: services::publisher::<SonarTopic>(node, robot)?,
        })
    }
}

impl LayerIo for IceoryxBaseIo {
    type Command = BaseCommand;

    fn next_command(&mut self) -> Option<BaseCommand> {
        self.link.next_command()
    }

    fn publish_report(&mut self, report: &Report) {
        self.link.publish_report(report);
    }
}

impl BaseIo for IceoryxBaseIo {
    fn newest_laser<F: FnOnce(&LaserScan)>(&mut self, f: F) {
        let mut newest = None;
        while let Ok(Some(sample)) = self.laser.receive() {
            // Dropping the previous sample returns it to the publisher at once.
            newest = Some(sample);
        }
        if let Some(sample) = newest {
            f(sample.payload());
        }
    }

    fn publish_state(&mut self, state: &BaseState) {
        self.link.counts.publish(&self.state, *state);
    }

    fn publish_sonar(&mut self, ring: &SonarRing) {
        self.link.counts.publish(&self.sonar, *ring);
    }
}

/// [`ArmIo`] over iceoryx2 (see [`IceoryxBaseIo`]).
pub struct IceoryxArmIo {
    /// Commands in, reports out, counters.
    pub link: IceoryxLink<ArmCommand>,
    state: Pub<ArmState>,
}

impl IceoryxArmIo {
    /// Opens the ports on `node` for robot `robot`.
    pub fn open(node: &Node<Ipc>, robot: &str) -> Result<Self, ServiceError> {
        Ok(Self {
            link: IceoryxLink::new(
                services::subscriber::<ArmCommandTopic>(node, robot)?,
                services::publisher::<ArmReportTopic>(node, robot)?,
            ),
            state: services::publisher::<ArmStateTopic>(node, robot)?,
        })
    }
}

impl LayerIo for IceoryxArmIo {
    type Command = ArmCommand;

    fn next_command(&mut self) -> Option<ArmCommand> {
        self.link.next_command()
    }

    fn publish_report(&mut self, report: &Report) {
        self.link.publish_report(report);
    }
}

impl ArmIo for IceoryxArmIo {
    fn publish_state(&mut self, state: &ArmState) {
        self.link.counts.publish(&self.state, *state);
    }
}
