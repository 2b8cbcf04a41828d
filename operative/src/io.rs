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
//! So each publish costs one `malloc` and one `free` of 48 bytes (served from glibc's
//! per-thread cache in steady state: no system call, no lock, but not allocation-free).
//! The memory implementations and the layers themselves do not allocate at all.

use crate::supervision::COMMANDS_PER_CYCLE;
use iceoryx2::node::Node;
use rt_core::frames::{ArmCommand, ArmState, BaseCommand, BaseState, LaserScan, Report, SonarRing};
use rt_core::services::{
    self, ArmCommandTopic, ArmReportTopic, ArmStateTopic, BaseCommandTopic, BaseReportTopic,
    BaseStateTopic, Ipc, LaserTopic, Pub, ServiceError, SonarTopic, Sub,
};

/// What OLMRA exchanges besides CAN.
pub trait BaseIo {
    /// The next waiting command, oldest first; `None` when none is waiting. The cycle
    /// calls it until `None`, at most [`COMMANDS_PER_CYCLE`] times, and gates every
    /// command in order, so a STOP or ESTOP followed by another command in the same
    /// period is never lost (the newest velocity still wins).
    fn next_command(&mut self) -> Option<BaseCommand>;
    /// Calls `f` with the newest laser scan if one arrived since the last call (older
    /// waiting scans are dropped); the scan is lent, not copied, where the transport allows.
    fn newest_laser<F: FnOnce(&LaserScan)>(&mut self, f: F);
    /// Publishes the base state of this cycle.
    fn publish_state(&mut self, state: &BaseState);
    /// Publishes a complete sonar belt.
    fn publish_sonar(&mut self, ring: &SonarRing);
    /// Publishes the report that ends a target request.
    fn publish_report(&mut self, report: &Report);
}

/// What OLARA exchanges besides CAN.
pub trait ArmIo {
    /// The next waiting command, oldest first (see [`BaseIo::next_command`]).
    fn next_command(&mut self) -> Option<ArmCommand>;
    /// Publishes the arm state of this cycle.
    fn publish_state(&mut self, state: &ArmState);
    /// Publishes the report that ends a target request.
    fn publish_report(&mut self, report: &Report);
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

/// [`BaseIo`] in memory: commands are queued by the caller, the last state and sonar belt
/// are kept for it to read. All storage is allocated in [`new`](Self::new).
pub struct MemoryBaseIo {
    commands: heapless::Deque<BaseCommand, MEMORY_COMMANDS>,
    laser: Box<LaserScan>,
    laser_new: bool,
    state: BaseState,
    states: u64,
    sonar: SonarRing,
    sonars: u64,
    /// The reports OLMRA published.
    pub reports: ReportLog,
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
            commands: heapless::Deque::new(),
            laser: Box::default(),
            laser_new: false,
            state: BaseState::default(),
            states: 0,
            sonar: SonarRing::default(),
            sonars: 0,
            reports: ReportLog::default(),
        }
    }

    /// Queues a command for the next cycle; returns true if the queue was full and the
    /// oldest command was dropped.
    pub fn push_command(&mut self, cmd: BaseCommand) -> bool {
        push_overwrite(&mut self.commands, cmd)
    }

    /// Commands waiting.
    pub fn pending_commands(&self) -> usize {
        self.commands.len()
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

impl BaseIo for MemoryBaseIo {
    fn next_command(&mut self) -> Option<BaseCommand> {
        self.commands.pop_front()
    }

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

    fn publish_report(&mut self, report: &Report) {
        self.reports.push(report);
    }
}

/// [`ArmIo`] in memory (see [`MemoryBaseIo`]).
pub struct MemoryArmIo {
    commands: heapless::Deque<ArmCommand, MEMORY_COMMANDS>,
    state: ArmState,
    states: u64,
    /// The reports OLARA published.
    pub reports: ReportLog,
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
            commands: heapless::Deque::new(),
            state: ArmState::default(),
            states: 0,
            reports: ReportLog::default(),
        }
    }

    /// Queues a command for the next cycle; returns true if the oldest was dropped.
    pub fn push_command(&mut self, cmd: ArmCommand) -> bool {
        push_overwrite(&mut self.commands, cmd)
    }

    /// Commands waiting.
    pub fn pending_commands(&self) -> usize {
        self.commands.len()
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

impl ArmIo for MemoryArmIo {
    fn next_command(&mut self) -> Option<ArmCommand> {
        self.commands.pop_front()
    }

    fn publish_state(&mut self, state: &ArmState) {
        self.state = *state;
        self.states += 1;
    }

    fn publish_report(&mut self, report: &Report) {
        self.reports.push(report);
    }
}

/// [`BaseIo`] over iceoryx2: subscribes to the base command and laser topics, publishes
/// the base state and sonar topics of one robot. Not `Send` (iceoryx2 ports are not):
/// build it on the thread that runs the cycle.
pub struct IceoryxBaseIo {
    commands: Sub<BaseCommand>,
    laser: Sub<LaserScan>,
    state: Pub<BaseState>,
    sonar: Pub<SonarRing>,
    report: Pub<Report>,
    published: u64,
    publish_errors: u64,
}

impl IceoryxBaseIo {
    /// Opens the ports on `node` for robot `robot`.
    pub fn open(node: &Node<Ipc>, robot: &str) -> Result<Self, ServiceError> {
        Ok(Self {
            commands: services::subscriber::<BaseCommandTopic>(node, robot)?,
            laser: services::subscriber::<LaserTopic>(node, robot)?,
            state: services::publisher::<BaseStateTopic>(node, robot)?,
            sonar: services::publisher::<SonarTopic>(node, robot)?,
            report: services::publisher::<BaseReportTopic>(node, robot)?,
            published: 0,
            publish_errors: 0,
        })
    }

    /// Frames published since open.
    pub fn published(&self) -> u64 {
        self.published
    }

    /// Frames that could not be published (no sample could be loaned).
    pub fn publish_errors(&self) -> u64 {
        self.publish_errors
    }
}

impl BaseIo for IceoryxBaseIo {
    fn next_command(&mut self) -> Option<BaseCommand> {
        match self.commands.receive() {
            Ok(Some(sample)) => Some(*sample.payload()),
            _ => None,
        }
    }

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
        match services::publish(&self.state, *state) {
            Ok(()) => self.published += 1,
            Err(_) => self.publish_errors += 1,
        }
    }

    fn publish_sonar(&mut self, ring: &SonarRing) {
        match services::publish(&self.sonar, *ring) {
            Ok(()) => self.published += 1,
            Err(_) => self.publish_errors += 1,
        }
    }

    fn publish_report(&mut self, report: &Report) {
        match services::publish(&self.report, *report) {
            Ok(()) => self.published += 1,
            Err(_) => self.publish_errors += 1,
        }
    }
}

/// [`ArmIo`] over iceoryx2 (see [`IceoryxBaseIo`]).
pub struct IceoryxArmIo {
    commands: Sub<ArmCommand>,
    state: Pub<ArmState>,
    report: Pub<Report>,
    published: u64,
    publish_errors: u64,
}

impl IceoryxArmIo {
    /// Opens the ports on `node` for robot `robot`.
    pub fn open(node: &Node<Ipc>, robot: &str) -> Result<Self, ServiceError> {
        Ok(Self {
            commands: services::subscriber::<ArmCommandTopic>(node, robot)?,
            state: services::publisher::<ArmStateTopic>(node, robot)?,
            report: services::publisher::<ArmReportTopic>(node, robot)?,
            published: 0,
            publish_errors: 0,
        })
    }

    /// Frames published since open.
    pub fn published(&self) -> u64 {
        self.published
    }

    /// Frames that could not be published (no sample could be loaned).
    pub fn publish_errors(&self) -> u64 {
        self.publish_errors
    }
}

impl ArmIo for IceoryxArmIo {
    fn next_command(&mut self) -> Option<ArmCommand> {
        match self.commands.receive() {
            Ok(Some(sample)) => Some(*sample.payload()),
            _ => None,
        }
    }

    fn publish_state(&mut self, state: &ArmState) {
        match services::publish(&self.state, *state) {
            Ok(()) => self.published += 1,
            Err(_) => self.publish_errors += 1,
        }
    }

    fn publish_report(&mut self, report: &Report) {
        match services::publish(&self.report, *report) {
            Ok(()) => self.published += 1,
            Err(_) => self.publish_errors += 1,
        }
    }
}
