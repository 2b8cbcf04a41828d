//! Record and replay of CAN traffic in the candump log format (`candump -L`), which
//! can-utils (`canplayer`), cantools, SavvyCAN and Wireshark read:
//!
//! ```text
//! (1699999999.123456) can0 110#E803E8030100
//! (1699999999.123789) can0 1A0#R
//! (1699999999.124001) can0 1FFFFFFF#0102 T
//! ```
//!
//! A line is `(<s>.<µs, 6 digits>) <iface> <frame>[ <R|T>]`; the frame is `<id>#<hex data>`
//! or `<id>#R[<dlc>]` for a remote frame, the id written with 3 hex digits (standard) or 8
//! (extended); the optional last field (as `candump -x` writes it) says whether the frame
//! was received or transmitted. CAN FD and error frames are not part of our map and are
//! refused by name.
//!
//! - [`TraceReader`] parses a log; every error names the line and what is wrong, and no
//!   input makes it panic. [`TraceReader::one_bus`] (what [`read_trace`], and so every
//!   replay, uses) also holds a log to be one bus: a line on another interface than the first
//!   line's is refused ([`TraceErrorKind::OtherInterface`]), and so is a time stamp more
//!   than [`MAX_TRACE_GAP_US`] after or before the line before it
//!   ([`TraceErrorKind::TimeJump`]: one digit too many in a stamp is a valid line
//!   centuries later, which a replay would otherwise simulate to the end). [`TraceWriter`] writes the same format back, byte for byte.
//! - [`RecordingBus`] wraps any [`CanBus`] and records every frame sent and received, with
//!   its time, into a fixed-capacity lock-free SPSC queue that a [`Recorder`] thread drains
//!   to a file: the RT cycle never does file I/O, never blocks, and counts what it drops.
//! - [`TraceBus`] replays a log as a bus on a virtual clock and collects what is sent to it.

use super::map::MESSAGES;
use super::{CAN_EFF_MAX, CAN_MAX_DLEN, CAN_SFF_MAX, CanBus, CanBusError, CanFrame, RxFrame};
use core::fmt;
use heapless::spsc::{Consumer, Producer, Queue};
use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Read, Write};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use thiserror::Error;

/// Longest line the reader accepts (bytes, newline excluded); candump lines are < 100.
pub const MAX_LINE: usize = 256;

/// The largest jump of the time stamp between two lines of a log, forward or backward
/// (µs): 10 s. Our cards send every few milliseconds, so a live bus never falls silent
/// this long; a longer gap is a corrupted stamp or two logs pasted together.
pub const MAX_TRACE_GAP_US: u64 = 10_000_000;

/// `CLOCK_REALTIME` now, in µs since the Unix epoch (candump's time base).
pub fn realtime_us() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; clock_gettime writes only to it.
    unsafe { libc::clock_gettime(libc::CLOCK_REALTIME, &mut ts) };
    (ts.tv_sec.max(0) as u64)
        .wrapping_mul(1_000_000)
        .wrapping_add(ts.tv_nsec.max(0) as u64 / 1000)
}

/// Which way a frame went on the interface that logged it (`candump -x`'s `R` / `T`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// Received (`R`).
    Rx,
    /// Transmitted (`T`).
    Tx,
}

/// One line of a candump log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TraceRecord {
    /// Time stamp (µs; since the Unix epoch for a live capture).
    pub t_us: u64,
    /// Interface name (`can0`), at most 15 bytes.
    pub iface: heapless::String<16>,
    /// The frame.
    pub frame: CanFrame,
    /// Direction, when the log records it.
    pub dir: Option<Direction>,
}

impl TraceRecord {
    /// A record on `iface`; `None` when the interface name is empty, longer than 15 bytes
    /// or contains whitespace.
    pub fn new(t_us: u64, iface: &str, frame: CanFrame, dir: Option<Direction>) -> Option<Self> {
        Some(Self {
            t_us,
            iface: iface_name(iface.as_bytes())?,
            frame,
            dir,
        })
    }
}

fn iface_name(b: &[u8]) -> Option<heapless::String<16>> {
    if b.is_empty() || b.len() > 15 || !b.iter().all(|c| c.is_ascii_graphic()) {
        return None;
    }
    let mut s = heapless::String::new();
    s.push_str(core::str::from_utf8(b).ok()?).ok()?;
    Some(s)
}

/// What is wrong with a line (or with reading it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum TraceErrorKind {
    /// Reading failed.
    #[error("read error: {0}")]
    Io(io::ErrorKind),
    /// The line is longer than [`MAX_LINE`] bytes.
    #[error("line longer than {MAX_LINE} bytes")]
    LineTooLong,
    /// The line is not ASCII.
    #[error("line is not ASCII text")]
    NotAscii,
    /// The time stamp is not `(<seconds>.<6 digits>)`.
    #[error("time stamp is not (<seconds>.<6 digits>)")]
    BadTimestamp,
    /// The line ends after the time stamp.
    #[error("interface name missing")]
    MissingInterface,
    /// The interface name is longer than 15 bytes.
    #[error("interface name longer than 15 bytes")]
    BadInterface,
    /// The line ends after the interface name.
    #[error("frame missing")]
    MissingFrame,
    /// The frame has no `#` between id and data.
    #[error("frame has no '#'")]
    MissingHash,
    /// The id has neither 3 (standard) nor 8 (extended) hex digits.
    #[error("id must have 3 (standard) or 8 (extended) hex digits")]
    BadIdWidth,
    /// The id has a non-hex digit.
    #[error("id is not hexadecimal")]
    BadIdHex,
    /// The id does not fit 11 (3 digits) or 29 (8 digits) bits.
    #[error("id out of range for its width")]
    IdOutOfRange,
    /// An error frame (`CAN_ERR_FLAG` set in the id): not carried by our buses.
    #[error("error frames are not supported")]
    ErrorFrame,
    /// A CAN FD frame (`##`): not carried by our buses.
    #[error("CAN FD frames are not supported")]
    CanFd,
    /// `R` followed by something other than one DLC digit 0..8.
    #[error("remote frame DLC must be one digit 0..8")]
    BadRemoteDlc,
    /// The data has a non-hex digit.
    #[error("data is not hexadecimal")]
    BadDataHex,
    /// The data has an odd number of hex digits.
    #[error("data has an odd number of hex digits")]
    OddData,
    /// More than 8 data bytes.
    #[error("more than 8 data bytes")]
    DataTooLong,
    /// The `_<dlc>` suffix (raw DLC > 8) is not supported.
    #[error("'_<dlc>' suffix is not supported")]
    DlcSuffix,
    /// The field after the frame is neither `R` nor `T`.
    #[error("direction must be R or T")]
    BadDirection,
    /// More fields than time stamp, interface, frame and direction.
    #[error("unexpected field after the frame")]
    TrailingField,
    /// The interface differs from the first line's: a log is one bus.
    #[error("interface differs from the first line's (a trace is one bus)")]
    OtherInterface,
    /// The time stamp is more than [`MAX_TRACE_GAP_US`] after or before the line before.
    #[error(
        "time stamp jumps from {from_us} µs to {to_us} µs, more than {} s from the line before",
        MAX_TRACE_GAP_US / 1_000_000
    )]
    TimeJump {
        /// The stamp of the line before (µs).
        from_us: u64,
        /// This line's stamp (µs).
        to_us: u64,
    },
}

/// A trace line that could not be read, with its 1-based line number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("line {line}: {kind}")]
pub struct TraceError {
    /// Line number (1-based).
    pub line: u64,
    /// What is wrong.
    pub kind: TraceErrorKind,
}

fn hex_val(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

fn parse_timestamp(f: &[u8]) -> Result<u64, TraceErrorKind> {
    use TraceErrorKind::BadTimestamp as Bad;
    let inner = f
        .strip_prefix(b"(")
        .and_then(|f| f.strip_suffix(b")"))
        .ok_or(Bad)?;
    let dot = inner.iter().position(|&c| c == b'.').ok_or(Bad)?;
    let (sec, usec) = (&inner[..dot], &inner[dot + 1..]);
    if sec.is_empty() || usec.len() != 6 || !sec.iter().chain(usec).all(u8::is_ascii_digit) {
        return Err(Bad);
    }
    let digits = |d: &[u8]| {
        d.iter().try_fold(0u64, |acc, &c| {
            acc.checked_mul(10)?.checked_add(u64::from(c - b'0'))
        })
    };
    let s = digits(sec).ok_or(Bad)?;
    let us = digits(usec).ok_or(Bad)?;
    s.checked_mul(1_000_000)
        .and_then(|t| t.checked_add(us))
        .ok_or(Bad)
}

fn parse_frame(f: &[u8]) -> Result<CanFrame, TraceErrorKind> {
    use TraceErrorKind as K;
    let hash = f.iter().position(|&c| c == b'#').ok_or(K::MissingHash)?;
    let (id_s, rest) = (&f[..hash], &f[hash + 1..]);
    let extended = match id_s.len() {
        3 => false,
        8 => true,
        _ => return Err(K::BadIdWidth),
    };
    let id = id_s
        .iter()
        .try_fold(0u32, |acc, &c| {
            hex_val(c).map(|v| (acc << 4) | u32::from(v))
        })
        .ok_or(K::BadIdHex)?;
    if extended && id & 0x2000_0000 != 0 {
        return Err(K::ErrorFrame);
    }
    if id > if extended { CAN_EFF_MAX } else { CAN_SFF_MAX } {
        return Err(K::IdOutOfRange);
    }
    if rest.first() == Some(&b'#') {
        return Err(K::CanFd);
    }
    if rest.contains(&b'_') {
        return Err(K::DlcSuffix);
    }
    if let Some(dlc) = rest.strip_prefix(b"R") {
        let dlc = match dlc {
            [] => 0,
            [d @ b'0'..=b'8'] => d - b'0',
            _ => return Err(K::BadRemoteDlc),
        };
        return CanFrame::new_remote(id, extended, dlc).ok_or(K::IdOutOfRange);
    }
    if rest.len() % 2 != 0 {
        return Err(if rest.iter().all(|&c| hex_val(c).is_some()) {
            K::OddData
        } else {
            K::BadDataHex
        });
    }
    if rest.len() > 2 * CAN_MAX_DLEN {
        return Err(K::DataTooLong);
    }
    let mut data = [0u8; CAN_MAX_DLEN];
    for (i, pair) in rest.chunks_exact(2).enumerate() {
        let (hi, lo) = (
            hex_val(pair[0]).ok_or(K::BadDataHex)?,
            hex_val(pair[1]).ok_or(K::BadDataHex)?,
        );
        data[i] = (hi << 4) | lo;
    }
    let n = rest.len() / 2;
    Ok(CanFrame {
        id,
        len: n as u8,
        extended,
        rtr: false,
        _reserved: 0,
        data,
    })
}

/// Parses one log line (without its newline); `Ok(None)` for a blank line.
pub fn parse_line(line: &[u8]) -> Result<Option<TraceRecord>, TraceErrorKind> {
    use TraceErrorKind as K;
    if line.len() > MAX_LINE {
        return Err(K::LineTooLong);
    }
    if !line.is_ascii() {
        return Err(K::NotAscii);
    }
    let mut fields = line
        .split(|c| c.is_ascii_whitespace())
        .filter(|f| !f.is_empty());
    let Some(ts) = fields.next() else {
        return Ok(None);
    };
    let t_us = parse_timestamp(ts)?;
    let iface = fields.next().ok_or(K::MissingInterface)?;
    let iface = iface_name(iface).ok_or(K::BadInterface)?;
    let frame = parse_frame(fields.next().ok_or(K::MissingFrame)?)?;
    let dir = match fields.next() {
        None => None,
        Some(b"R" | b"r") => Some(Direction::Rx),
        Some(b"T" | b"t") => Some(Direction::Tx),
        Some(_) => return Err(K::BadDirection),
    };
    if fields.next().is_some() {
        return Err(K::TrailingField);
    }
    Ok(Some(TraceRecord {
        t_us,
        iface,
        frame,
        dir,
    }))
}

/// Reads candump log records from any `BufRead`.
#[derive(Debug)]
pub struct TraceReader<R> {
    rdr: R,
    buf: Vec<u8>,
    line: u64,
    failed: bool,
    /// [`TraceReader::one_bus`]: check interfaces and time jumps.
    one_bus: bool,
    /// The previous record's stamp and the first record's interface.
    prev_us: Option<u64>,
    iface: Option<heapless::String<16>>,
}

impl TraceReader<BufReader<File>> {
    /// Opens a log file.
    pub fn open(path: impl AsRef<Path>) -> io::Result<Self> {
        Ok(Self::new(BufReader::new(File::open(path)?)))
    }
}

impl<R: BufRead> TraceReader<R> {
    /// Reads from `rdr`.
    pub fn new(rdr: R) -> Self {
        Self {
            rdr,
            buf: Vec::with_capacity(MAX_LINE + 2),
            line: 0,
            failed: false,
            one_bus: false,
            prev_us: None,
            iface: None,
        }
    }

    /// Also refuses a line on another interface than the first line's
    /// ([`TraceErrorKind::OtherInterface`]) and a time stamp more than
    /// [`MAX_TRACE_GAP_US`] from the line before ([`TraceErrorKind::TimeJump`]).
    pub fn one_bus(mut self) -> Self {
        self.one_bus = true;
        self
    }

    /// The number of the last line read (1-based; 0 before the first).
    pub fn line(&self) -> u64 {
        self.line
    }

    /// The next record; `Ok(None)` at the end. Blank lines are skipped. After a read
    /// error the reader stays at its end.
    pub fn next_record(&mut self) -> Result<Option<TraceRecord>, TraceError> {
        loop {
            if self.failed {
                return Ok(None);
            }
            self.buf.clear();
            let limit = (MAX_LINE + 2) as u64;
            let n = match self
                .rdr
                .by_ref()
                .take(limit)
                .read_until(b'\n', &mut self.buf)
            {
                Ok(n) => n,
                Err(e) => {
                    self.failed = true;
                    return Err(TraceError {
                        line: self.line + 1,
                        kind: TraceErrorKind::Io(e.kind()),
                    });
                }
            };
            if n == 0 {
                return Ok(None);
            }
            self.line += 1;
            let complete = self.buf.last() == Some(&b'\n');
            if !complete && self.buf.len() as u64 == limit {
                self.skip_rest_of_line();
                return Err(TraceError {
                    line: self.line,
                    kind: TraceErrorKind::LineTooLong,
                });
            }
            let mut line = &self.buf[..];
            line = line.strip_suffix(b"\n").unwrap_or(line);
            line = line.strip_suffix(b"\r").unwrap_or(line);
            match parse_line(line).and_then(|r| r.map(|r| self.follows(r)).transpose()) {
                Ok(Some(r)) => return Ok(Some(r)),
                Ok(None) => continue,
                Err(kind) => {
                    return Err(TraceError {
                        line: self.line,
                        kind,
                    });
                }
            }
        }
    }

    /// Checks a record against the lines before it: the same interface as the first,
    /// no time jump beyond [`MAX_TRACE_GAP_US`].
    fn follows(&mut self, r: TraceRecord) -> Result<TraceRecord, TraceErrorKind> {
        if !self.one_bus {
            return Ok(r);
        }
        match &self.iface {
            Some(first) if *first != r.iface => return Err(TraceErrorKind::OtherInterface),
            Some(_) => {}
            None => self.iface = Some(r.iface.clone()),
        }
        if let Some(from_us) = self.prev_us
            && r.t_us.abs_diff(from_us) > MAX_TRACE_GAP_US
        {
            return Err(TraceErrorKind::TimeJump {
                from_us,
                to_us: r.t_us,
            });
        }
        self.prev_us = Some(r.t_us);
        Ok(r)
    }

    fn skip_rest_of_line(&mut self) {
        let mut scratch = Vec::with_capacity(MAX_LINE);
        loop {
            scratch.clear();
            match self.rdr.by_ref().take(4096).read_until(b'\n', &mut scratch) {
                Ok(0) => return,
                Ok(_) if scratch.last() == Some(&b'\n') => return,
                Ok(_) => {}
                Err(_) => {
                    self.failed = true;
                    return;
                }
            }
        }
    }
}

impl<R: BufRead> Iterator for TraceReader<R> {
    type Item = Result<TraceRecord, TraceError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_record().transpose()
    }
}

/// Reads a whole log file into memory (for replay), held to be one bus
/// ([`TraceReader::one_bus`]); the first bad line fails it.
pub fn read_trace(path: impl AsRef<Path>) -> Result<Vec<TraceRecord>, TraceError> {
    let r = TraceReader::open(path).map_err(|e| TraceError {
        line: 0,
        kind: TraceErrorKind::Io(e.kind()),
    })?;
    r.one_bus().collect()
}

impl fmt::Display for TraceRecord {
    /// The candump line, without newline.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "({}.{:06}) {} ",
            self.t_us / 1_000_000,
            self.t_us % 1_000_000,
            self.iface
        )?;
        let fr = &self.frame;
        if fr.extended {
            write!(f, "{:08X}#", fr.id)?;
        } else {
            write!(f, "{:03X}#", fr.id)?;
        }
        if fr.rtr {
            f.write_str("R")?;
            if fr.len > 0 {
                write!(f, "{}", fr.len)?;
            }
        } else {
            for b in fr.payload() {
                write!(f, "{b:02X}")?;
            }
        }
        match self.dir {
            Some(Direction::Rx) => f.write_str(" R"),
            Some(Direction::Tx) => f.write_str(" T"),
            None => Ok(()),
        }
    }
}

/// Why a record could not be written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum TraceWriteError {
    /// The frame is malformed (length > 8, id too large for its kind).
    #[error("malformed CAN frame")]
    Malformed,
    /// Writing failed.
    #[error("write error: {0}")]
    Io(io::ErrorKind),
}

impl From<io::Error> for TraceWriteError {
    fn from(e: io::Error) -> Self {
        Self::Io(e.kind())
    }
}

/// Writes records as candump log lines.
#[derive(Debug)]
pub struct TraceWriter<W: Write> {
    w: W,
}

impl TraceWriter<BufWriter<File>> {
    /// Creates (truncates) a log file.
    pub fn create(path: impl AsRef<Path>) -> io::Result<Self> {
        Ok(Self::new(BufWriter::new(File::create(path)?)))
    }
}

impl<W: Write> TraceWriter<W> {
    /// Writes to `w` (wrap a file in a `BufWriter`).
    pub fn new(w: W) -> Self {
        Self { w }
    }

    /// Writes one record and its newline.
    pub fn write(&mut self, rec: &TraceRecord) -> Result<(), TraceWriteError> {
        rec.frame
            .validate()
            .map_err(|_| TraceWriteError::Malformed)?;
        writeln!(self.w, "{rec}")?;
        Ok(())
    }

    /// Flushes the underlying writer.
    pub fn flush(&mut self) -> io::Result<()> {
        self.w.flush()
    }

    /// The underlying writer.
    pub fn into_inner(self) -> W {
        self.w
    }
}

// ---------------------------------------------------------------------------------------
// Recording

/// Records the queue holds before the RT side starts dropping (and counting) them.
pub const RECORDER_CAPACITY: usize = 4095;

#[derive(Clone, Copy)]
struct RecItem {
    t_us: u64,
    dir: Direction,
    frame: CanFrame,
}

type RecQueue = Queue<RecItem, { RECORDER_CAPACITY + 1 }>;

/// Owns the heap-allocated queue shared by one producer and one consumer; frees it when
/// the last of the two halves is gone.
struct QueueBox(*mut RecQueue);

// SAFETY: the pointer is only dereferenced through the Producer/Consumer halves (which
// heapless makes `Send` for `T: Send`), each held by exactly one thread; the box itself
// is only freed in `Drop`, when no half is left (both hold an `Arc<QueueBox>`).
unsafe impl Send for QueueBox {}
// SAFETY: as above; `&QueueBox` gives no access to the queue.
unsafe impl Sync for QueueBox {}

impl Drop for QueueBox {
    fn drop(&mut self) {
        // SAFETY: the pointer came from `Box::into_raw` in `Recorder::spawn_writer` and this
        // is the only place that frees it, once, when the last owner is dropped.
        drop(unsafe { Box::from_raw(self.0) });
    }
}

struct Shared {
    dropped: AtomicU64,
    recorded: AtomicU64,
    stop: AtomicBool,
}

/// The RT side of a [`Recorder`]: enqueues records without blocking or allocating.
pub struct RecordTap {
    // Declared before `_queue` so it is dropped first.
    producer: Producer<'static, RecItem>,
    shared: Arc<Shared>,
    _queue: Arc<QueueBox>,
}

impl RecordTap {
    fn push(&mut self, t_us: u64, dir: Direction, frame: CanFrame) {
        if self.producer.enqueue(RecItem { t_us, dir, frame }).is_ok() {
            self.shared.recorded.fetch_add(1, Ordering::Relaxed);
        } else {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Records dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }
}

/// What a finished [`Recorder`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderReport {
    /// Lines written.
    pub written: u64,
    /// Records dropped because the queue was full.
    pub dropped: u64,
}

/// The writer thread of a recording: drains a [`RecordTap`]'s queue into a candump log.
pub struct Recorder {
    handle: Option<JoinHandle<io::Result<u64>>>,
    shared: Arc<Shared>,
}

impl Recorder {
    /// Starts recording into the file `path` (created or truncated), interface `can0`.
    pub fn spawn(path: impl AsRef<Path>) -> io::Result<(Recorder, RecordTap)> {
        Self::spawn_writer(BufWriter::new(File::create(path)?), "can0")
    }

    /// Starts recording into any writer, lines tagged with interface `iface`.
    pub fn spawn_writer<W: Write + Send + 'static>(
        w: W,
        iface: &str,
    ) -> io::Result<(Recorder, RecordTap)> {
        let iface = iface_name(iface.as_bytes())
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "bad interface name"))?;
        let raw = Box::into_raw(Box::new(RecQueue::new()));
        let owner = Arc::new(QueueBox(raw));
        // SAFETY: `raw` is a valid, uniquely owned allocation that lives until the last
        // `Arc<QueueBox>` is dropped; both halves carry such an Arc and are declared
        // before it in their holders, so the 'static borrow never outlives the box. The
        // queue is split exactly once here.
        let (producer, consumer) = unsafe { (*raw).split() };
        let shared = Arc::new(Shared {
            dropped: AtomicU64::new(0),
            recorded: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let tap = RecordTap {
            producer,
            shared: shared.clone(),
            _queue: owner.clone(),
        };
        let thread_shared = shared.clone();
        let handle = std::thread::Builder::new()
            .name("can-recorder".into())
            .spawn(move || {
                writer_loop(
                    ConsumerSide {
                        consumer,
                        _owner: owner,
                    },
                    &thread_shared,
                    TraceWriter::new(w),
                    iface,
                )
            })?;
        Ok((
            Recorder {
                handle: Some(handle),
                shared,
            },
            tap,
        ))
    }

    /// Records dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Writes what is queued, stops the thread and flushes the log.
    pub fn finish(mut self) -> io::Result<RecorderReport> {
        let written = self.stop()?;
        Ok(RecorderReport {
            written,
            dropped: self.dropped(),
        })
    }

    fn stop(&mut self) -> io::Result<u64> {
        self.shared.stop.store(true, Ordering::Release);
        match self.handle.take() {
            Some(h) => {
                h.thread().unpark();
                h.join()
                    .map_err(|_| io::Error::other("recorder thread panicked"))?
            }
            None => Ok(0),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

/// The consumer half and its share of the queue's ownership, dropped in that order.
struct ConsumerSide {
    consumer: Consumer<'static, RecItem>,
    _owner: Arc<QueueBox>,
}

fn writer_loop<W: Write>(
    mut side: ConsumerSide,
    shared: &Shared,
    mut out: TraceWriter<W>,
    iface: heapless::String<16>,
) -> io::Result<u64> {
    let mut written = 0u64;
    let mut unflushed = false;
    loop {
        let stopping = shared.stop.load(Ordering::Acquire);
        let mut n = 0;
        while let Some(item) = side.consumer.dequeue() {
            let rec = TraceRecord {
                t_us: item.t_us,
                iface: iface.clone(),
                frame: item.frame,
                dir: Some(item.dir),
            };
            match out.write(&rec) {
                Ok(()) => written += 1,
                // A frame the bus accepted is valid; should one not be, it is skipped.
                Err(TraceWriteError::Malformed) => {}
                Err(TraceWriteError::Io(kind)) => return Err(kind.into()),
            }
            n += 1;
        }
        if n > 0 {
            unflushed = true;
            continue;
        }
        if unflushed {
            out.flush()?;
            unflushed = false;
        }
        if stopping {
            break;
        }
        std::thread::park_timeout(std::time::Duration::from_millis(5));
    }
    drop(side);
    out.flush()?;
    Ok(written)
}

/// A bus wrapper that records every frame sent and received into a [`Recorder`].
pub struct RecordingBus<B: CanBus> {
    inner: B,
    tap: RecordTap,
    clock: fn() -> u64,
}

impl<B: CanBus> RecordingBus<B> {
    /// Wraps `inner`, stamping records with [`realtime_us`].
    pub fn new(inner: B, tap: RecordTap) -> Self {
        Self::with_clock(inner, tap, realtime_us)
    }

    /// Wraps `inner`, stamping records with `clock` (µs), e.g. a virtual clock in replay.
    pub fn with_clock(inner: B, tap: RecordTap, clock: fn() -> u64) -> Self {
        Self { inner, tap, clock }
    }

    /// The wrapped bus.
    pub fn inner(&self) -> &B {
        &self.inner
    }

    /// The wrapped bus, mutably.
    pub fn inner_mut(&mut self) -> &mut B {
        &mut self.inner
    }

    /// Records dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.tap.dropped()
    }
}

impl<B: CanBus> CanBus for RecordingBus<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanBusError> {
        self.inner.send(frame)?;
        self.tap.push((self.clock)(), Direction::Tx, *frame);
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<RxFrame>, CanBusError> {
        let got = self.inner.try_recv()?;
        if let Some(f) = got {
            self.tap.push((self.clock)(), Direction::Rx, f.frame);
        }
        Ok(got)
    }
}

// ---------------------------------------------------------------------------------------
// Replay

/// Which records of a trace a [`TraceBus`] feeds to its user.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Feed {
    /// Every record.
    All,
    /// Records marked received (`R`) by the logging node.
    Received,
    /// Records with one of these (standard) ids.
    Ids(Vec<u32>),
    /// Records of the map's messages sent by one of these DBC nodes (e.g. `["BASE"]` to
    /// replay the base card to OLMRA).
    SentBy(Vec<&'static str>),
}

impl Feed {
    fn accepts(&self, r: &TraceRecord) -> bool {
        match self {
            Feed::All => true,
            Feed::Received => r.dir == Some(Direction::Rx),
            Feed::Ids(ids) => !r.frame.extended && ids.contains(&r.frame.id),
            Feed::SentBy(nodes) => {
                !r.frame.extended
                    && MESSAGES
                        .iter()
                        .any(|m| m.id == r.frame.id && nodes.contains(&m.sender))
            }
        }
    }
}

/// A bus that replays a trace on a virtual clock and collects what is sent to it.
///
/// Time is the trace's (µs): [`TraceBus::advance_to`] makes every fed record with
/// `t_us ≤ now` receivable, in trace order. Once every fed record has been received,
/// `try_recv` reports [`CanBusError::Disconnected`] (end of trace). Sent frames are kept,
/// stamped with the virtual time, up to the capacity given at construction (then
/// [`CanBusError::TxFull`]): no allocation in `send`/`try_recv`.
#[derive(Debug, Clone)]
pub struct TraceBus {
    feed: Vec<TraceRecord>,
    next: usize,
    now_us: u64,
    sent: Vec<TraceRecord>,
    iface: heapless::String<16>,
}

impl TraceBus {
    /// A replay of the records that `feed` accepts, keeping up to `sent_capacity` sent frames.
    pub fn new(
        records: impl IntoIterator<Item = TraceRecord>,
        feed: &Feed,
        sent_capacity: usize,
    ) -> Self {
        let feed: Vec<TraceRecord> = records.into_iter().filter(|r| feed.accepts(r)).collect();
        let iface = feed
            .first()
            .map(|r| r.iface.clone())
            .or_else(|| iface_name(b"can0"))
            .unwrap_or_default();
        Self {
            feed,
            next: 0,
            now_us: 0,
            sent: Vec::with_capacity(sent_capacity),
            iface,
        }
    }

    /// Time of the first fed record (0 when there is none).
    pub fn start_us(&self) -> u64 {
        self.feed.first().map_or(0, |r| r.t_us)
    }

    /// The virtual clock (µs).
    pub fn now_us(&self) -> u64 {
        self.now_us
    }

    /// Moves the virtual clock to `t_us` (never backwards).
    pub fn advance_to(&mut self, t_us: u64) {
        self.now_us = self.now_us.max(t_us);
    }

    /// Moves the virtual clock on by `dt_us`.
    pub fn advance_by(&mut self, dt_us: u64) {
        self.now_us = self.now_us.saturating_add(dt_us);
    }

    /// Fed records not yet received.
    pub fn remaining(&self) -> usize {
        self.feed.len() - self.next
    }

    /// Every fed record has been received.
    pub fn is_finished(&self) -> bool {
        self.next >= self.feed.len()
    }

    /// Frames sent so far, stamped with the virtual time and direction `T`.
    pub fn sent(&self) -> &[TraceRecord] {
        &self.sent
    }

    /// Takes the frames sent so far (not in the RT cycle: the buffer is re-allocated).
    pub fn take_sent(&mut self) -> Vec<TraceRecord> {
        let cap = self.sent.capacity();
        core::mem::replace(&mut self.sent, Vec::with_capacity(cap))
    }
}

impl CanBus for TraceBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanBusError> {
        frame.validate()?;
        if self.sent.len() == self.sent.capacity() {
            return Err(CanBusError::TxFull);
        }
        self.sent.push(TraceRecord {
            t_us: self.now_us,
            iface: self.iface.clone(),
            frame: *frame,
            dir: Some(Direction::Tx),
        });
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<RxFrame>, CanBusError> {
        match self.feed.get(self.next) {
            Some(r) if r.t_us <= self.now_us => {
                self.next += 1;
                Ok(Some(RxFrame {
                    frame: r.frame,
                    stamp_ns: r.t_us.saturating_mul(1000),
                }))
            }
            Some(_) => Ok(None),
            None => Err(CanBusError::Disconnected),
        }
    }
}
