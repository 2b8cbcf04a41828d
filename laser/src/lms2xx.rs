//! SICK LMS 2xx binary telegrams (RS-232/RS-422): CRC, framing with resynchronisation,
//! the host's commands and the scanner's replies, the measured-values telegram (B0h).
//!
//! Source: SICK, "Telegrams for Configuring and Operating the LMS2xx Laser Measurement
//! Systems" (8007954, the "telegram listing"), and the "Quick Manual for LMS communication
//! setup". What this module relies on:
//!
//! - A telegram is `STX (02h) | ADR | LEN (u16, low byte first) | CMD | DATA.. | [STATUS] |
//!   CRC (u16, low byte first)`. LEN counts CMD, DATA and (in the scanner's replies) the
//!   STATUS byte. A reply's ADR has bit 7 set: `80h` is the host's address (what
//!   sicktoolbox and ARIA expect), and the listing's multi-drop RS-422 scanners answer with
//!   `80h | their address`; the framer takes both. A reply's command is the request's with
//!   bit 7 set (20h → A0h, 3Ah → BAh, 3Bh → BBh, 74h → F4h, 77h → F7h).
//! - The CRC is the listing's `CreateCRC` (generator 8005h, shifting in the byte pair
//!   `MKSHORT(this, previous)`), over every byte from STX to the end of DATA/STATUS.
//!   Telegrams used as test vectors: `02 00 02 00 20 40 50 08` (38 400 Bd),
//!   `02 00 02 00 20 48 58 08` (500 kBd), `02 00 02 00 20 42 52 08` (9600 Bd),
//!   `02 00 02 00 20 24 34 08` (continuous output), the reply `02 80 03 00 A0 00 10 16 0A`.
//! - A request is acknowledged by ACK (06h) before the reply; NAK (15h) refuses it (a
//!   telegram the scanner could not take: bad CRC, bad length); a command it does not know
//!   gets the reply 92h ("incorrect command") instead of its own.
//! - The configuration block of 74h/77h: byte 5 is the measuring mode (block D), byte 6
//!   the measured value unit (block E: 0 cm, 1 mm); 32 bytes in the LMS 200, 34 in later
//!   firmware.
//! - B0h data: a u16 whose bits 0-9 count the values and bits 14-15 give the unit (00 cm,
//!   01 mm); then the values, u16 each, low byte first, whose bits 0-12 are the range in
//!   the 8 m / 80 m modes (bits 13-15: field flags). Values from 8183 up are codes, not
//!   ranges (8190: dazzled; 8191: no measurement). Then the status byte.
//! - Status byte: bits 0-2 the error class (0 none, 1 info, 2 warning, 3 error, 4 fatal),
//!   bit 7 the front screen's pollution warning.

/// Start of a telegram.
pub const STX: u8 = 0x02;
/// Acknowledge: the scanner accepted the request.
pub const ACK: u8 = 0x06;
/// Not acknowledged: the scanner refused the request (bad CRC, unknown command).
pub const NAK: u8 = 0x15;
/// Bit set in the address of every telegram the scanner sends to the host.
pub const REPLY_ADDR: u8 = 0x80;
/// Longest LEN the listing allows (command, data and status bytes).
pub const MAX_LEN: usize = 812;
/// Longest telegram: header (4), body, CRC (2).
pub const MAX_TELEGRAM: usize = 4 + MAX_LEN + 2;
/// The installation-mode password of an LMS 2xx.
pub const PASSWORD: &[u8; 8] = b"SICK_LMS";
/// First measured value that is a code, not a range (8 m and 80 m modes).
pub const FIRST_CODE: u16 = 8183;
/// The code of a dazzled beam.
pub const CODE_DAZZLED: u16 = 8190;
/// Mask of the range bits of a measured value (8 m and 80 m modes).
pub const RANGE_MASK: u16 = 0x1FFF;
/// Shortest configuration block of 74h/77h (bytes after the command): 32 in the LMS 200's
/// firmware, 34 in later ones (blocks A3/A4); a block is written back at the length read.
pub const CONFIG_LEN: usize = 32;
/// Offset of the "measured value unit" byte (block E: 0 cm, 1 mm) in the configuration
/// block; block D, the measuring mode (8/80 m, 16 m, 32 m...), is the byte before it.
pub const CONFIG_UNIT: usize = 6;

/// Commands of the host (the listing's names).
pub mod cmd {
    /// Change the operating mode (data: the mode byte, then the password for 00h).
    pub const MODE: u8 = 0x20;
    /// Request the status.
    pub const STATUS: u8 = 0x31;
    /// Request the LMS type (variant string).
    pub const TYPE: u8 = 0x3A;
    /// Set the variant: angular range (deg) and resolution (1/100 deg), u16 each.
    pub const VARIANT: u8 = 0x3B;
    /// Read the configuration block.
    pub const READ_CONFIG: u8 = 0x74;
    /// Write the configuration block (installation mode only).
    pub const CONFIG: u8 = 0x77;
    /// The scanner's measured values (reply to the continuous output mode).
    pub const MEASURED: u8 = 0xB0;
    /// The scanner's reply to a request it does not know ("incorrect command").
    pub const INCORRECT: u8 = 0x92;
    /// Bit that marks a reply.
    pub const REPLY: u8 = 0x80;
}

/// Operating modes of command 20h.
pub mod mode {
    /// Installation mode (followed by the password).
    pub const INSTALLATION: u8 = 0x00;
    /// Continuous output of all measured values.
    pub const CONTINUOUS: u8 = 0x24;
    /// Measured values on request only (stops the continuous output).
    pub const ON_REQUEST: u8 = 0x25;
    /// Switch to 38 400 Bd.
    pub const BAUD_38400: u8 = 0x40;
    /// Switch to 19 200 Bd.
    pub const BAUD_19200: u8 = 0x41;
    /// Switch to 9600 Bd.
    pub const BAUD_9600: u8 = 0x42;
    /// Switch to 500 kBd.
    pub const BAUD_500K: u8 = 0x48;
}

/// The mode byte of 20h that switches to `baud`, if the scanner has that speed.
pub fn baud_mode(baud: u32) -> Option<u8> {
    match baud {
        9600 => Some(mode::BAUD_9600),
        19_200 => Some(mode::BAUD_19200),
        38_400 => Some(mode::BAUD_38400),
        500_000 => Some(mode::BAUD_500K),
        _ => None,
    }
}

/// The listing's CRC-16 (`CreateCRC`, generator 8005h) of `bytes`.
pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0;
    let mut prev: u8 = 0;
    for &b in bytes {
        if crc & 0x8000 != 0 {
            crc = ((crc & 0x7fff) << 1) ^ 0x8005;
        } else {
            crc <<= 1;
        }
        crc ^= u16::from(b) | (u16::from(prev) << 8);
        prev = b;
    }
    crc
}

/// A host request to the scanner at `addr`: command `command` with `data`, framed and
/// with its CRC.
pub fn request(addr: u8, command: u8, data: &[u8]) -> Vec<u8> {
    let len = (1 + data.len()) as u16;
    let mut t = Vec::with_capacity(4 + len as usize + 2);
    t.extend_from_slice(&[STX, addr, len as u8, (len >> 8) as u8, command]);
    t.extend_from_slice(data);
    let crc = crc16(&t);
    t.extend_from_slice(&crc.to_le_bytes());
    t
}

/// One checked telegram from the scanner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Telegram<'a> {
    /// Address byte (80h | scanner address).
    pub addr: u8,
    /// Command byte (a reply's has bit 7 set).
    pub command: u8,
    /// Data between the command and the status byte.
    pub data: &'a [u8],
    /// The status byte.
    pub status: u8,
}

/// What the framer found in the byte stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event<'a> {
    /// An ACK byte between telegrams.
    Ack,
    /// A NAK byte between telegrams.
    Nak,
    /// A telegram whose CRC checked.
    Telegram(Telegram<'a>),
}

/// What the framer counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FramerCounters {
    /// Telegrams whose CRC checked.
    pub telegrams: u64,
    /// Candidate telegrams whose CRC did not check (resynchronised one byte later).
    pub crc_errors: u64,
    /// Bytes skipped while looking for a telegram (garbage, broken headers).
    pub skipped_bytes: u64,
}

/// Cuts the scanner's byte stream into checked telegrams, in a fixed buffer.
///
/// A candidate starts at an STX followed by a reply address (`80h`, or `80h | the scanner's
/// address`); one whose length is absurd or whose CRC fails is dropped by one byte only, so
/// a telegram that starts inside a broken one (a lost byte, garbage) is still found.
pub struct Framer {
    buf: Box<[u8]>,
    start: usize,
    end: usize,
    addr: u8,
    /// Stamp (ns) of the push in which the byte at `start` arrived, if one was seen.
    head_ns: Option<u64>,
    /// What was counted so far.
    pub counters: FramerCounters,
}

/// When a telegram's bytes arrived: the first and the last (ns, as pushed).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Arrival {
    /// Stamp of the push that brought the telegram's STX.
    pub first_ns: u64,
    /// Stamp of the push that completed it.
    pub last_ns: u64,
}

impl Framer {
    /// A framer for the replies of the scanner at address `scanner_addr` (0 by default).
    pub fn new(scanner_addr: u8) -> Self {
        Self {
            buf: vec![0; 2 * MAX_TELEGRAM].into_boxed_slice(),
            start: 0,
            end: 0,
            addr: REPLY_ADDR | scanner_addr,
            head_ns: None,
            counters: FramerCounters::default(),
        }
    }

    /// Forgets every buffered byte (after a reconnection or a baud change).
    pub fn reset(&mut self) {
        self.start = 0;
        self.end = 0;
        self.head_ns = None;
    }

    /// Feeds `bytes` received at `now_ns`; calls `f` for each event, in order. Never
    /// allocates.
    pub fn push(&mut self, mut bytes: &[u8], now_ns: u64, f: &mut dyn FnMut(Event<'_>, Arrival)) {
        while !bytes.is_empty() {
            if self.start > 0 {
                self.buf.copy_within(self.start..self.end, 0);
                self.end -= self.start;
                self.start = 0;
            }
            let room = self.buf.len() - self.end;
            if room == 0 {
                // Cannot happen (a candidate never exceeds MAX_TELEGRAM): drop one byte.
                self.start += 1;
                self.counters.skipped_bytes += 1;
                self.head_ns = None;
                continue;
            }
            let n = room.min(bytes.len());
            self.buf[self.end..self.end + n].copy_from_slice(&bytes[..n]);
            self.end += n;
            bytes = &bytes[n..];
            self.parse(now_ns, f);
        }
    }

    fn advance(&mut self, n: usize) {
        self.start += n;
        self.head_ns = None;
    }

    fn parse(&mut self, now_ns: u64, f: &mut dyn FnMut(Event<'_>, Arrival)) {
        loop {
            while self.start < self.end && self.buf[self.start] != STX {
                match self.buf[self.start] {
                    ACK => f(
                        Event::Ack,
                        Arrival {
                            first_ns: now_ns,
                            last_ns: now_ns,
                        },
                    ),
                    NAK => f(
                        Event::Nak,
                        Arrival {
                            first_ns: now_ns,
                            last_ns: now_ns,
                        },
                    ),
                    _ => self.counters.skipped_bytes += 1,
                }
                self.advance(1);
            }
            if self.start >= self.end {
                return;
            }
            let first_ns = *self.head_ns.get_or_insert(now_ns);
            let avail = self.end - self.start;
            if avail < 4 {
                return;
            }
            let h = &self.buf[self.start..self.start + 4];
            let len = usize::from(u16::from_le_bytes([h[2], h[3]]));
            if (h[1] != self.addr && h[1] != REPLY_ADDR) || !(2..=MAX_LEN).contains(&len) {
                self.counters.skipped_bytes += 1;
                self.advance(1);
                continue;
            }
            let total = 4 + len + 2;
            if avail < total {
                return;
            }
            let t = &self.buf[self.start..self.start + total];
            let crc = u16::from_le_bytes([t[total - 2], t[total - 1]]);
            if crc16(&t[..total - 2]) != crc {
                self.counters.crc_errors += 1;
                self.counters.skipped_bytes += 1;
                self.advance(1);
                continue;
            }
            self.counters.telegrams += 1;
            let telegram = Telegram {
                addr: t[1],
                command: t[4],
                data: &t[5..total - 3],
                status: t[total - 3],
            };
            f(
                Event::Telegram(telegram),
                Arrival {
                    first_ns,
                    last_ns: now_ns,
                },
            );
            self.advance(total);
        }
    }
}

/// Unit of the measured values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    /// Centimetres (80 m mode).
    Cm,
    /// Millimetres (8 m mode).
    Mm,
}

impl Unit {
    /// Metres per unit.
    pub fn metres(self) -> f32 {
        match self {
            Unit::Cm => 0.01,
            Unit::Mm => 0.001,
        }
    }

    /// The configuration block's unit byte.
    pub fn config_byte(self) -> u8 {
        match self {
            Unit::Cm => 0,
            Unit::Mm => 1,
        }
    }
}

/// Why a B0h telegram was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MeasuredError {
    /// Not a B0h telegram.
    #[error("not a measured-values telegram (command {0:#04x})")]
    NotMeasured(u8),
    /// Shorter than its value count says.
    #[error("measured-values telegram too short: {have} bytes for {count} values")]
    Short {
        /// Bytes of data.
        have: usize,
        /// Values announced.
        count: usize,
    },
    /// A unit code the listing does not define for this mode.
    #[error("unknown unit code {0}")]
    Unit(u16),
}

/// A measured-values telegram (B0h), borrowed from the framer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Measured<'a> {
    /// Unit of the values.
    pub unit: Unit,
    /// The raw values (u16, low byte first), `count` of them.
    raw: &'a [u8],
    /// The telegram's status byte.
    pub status: u8,
}

impl<'a> Measured<'a> {
    /// Reads a B0h telegram.
    pub fn parse(t: &Telegram<'a>) -> Result<Self, MeasuredError> {
        if t.command != cmd::MEASURED {
            return Err(MeasuredError::NotMeasured(t.command));
        }
        let d = t.data;
        if d.len() < 2 {
            return Err(MeasuredError::Short {
                have: d.len(),
                count: 0,
            });
        }
        let info = u16::from_le_bytes([d[0], d[1]]);
        let count = usize::from(info & 0x03FF);
        let unit = match info >> 14 {
            0 => Unit::Cm,
            1 => Unit::Mm,
            u => return Err(MeasuredError::Unit(u)),
        };
        // Anything after the values (a scan index, if configured) is not ours.
        if d.len() < 2 + 2 * count {
            return Err(MeasuredError::Short {
                have: d.len(),
                count,
            });
        }
        Ok(Self {
            unit,
            raw: &d[2..2 + 2 * count],
            status: t.status,
        })
    }

    /// Number of values.
    pub fn count(&self) -> usize {
        self.raw.len() / 2
    }

    /// Value `i` (range bits only; codes from [`FIRST_CODE`] up).
    pub fn value(&self, i: usize) -> u16 {
        u16::from_le_bytes([self.raw[2 * i], self.raw[2 * i + 1]]) & RANGE_MASK
    }
}

/// The status byte's flags.
pub mod status {
    /// Mask of the error class (0 none, 1 info, 2 warning, 3 error, 4 fatal).
    pub const CLASS: u8 = 0x07;
    /// The front screen is polluted.
    pub const POLLUTION: u8 = 0x80;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Telegrams quoted in the listing and in drivers that talk to real scanners.
    #[test]
    fn crc_matches_the_listings_telegrams() {
        for t in [
            &[0x02, 0x00, 0x02, 0x00, 0x20, 0x40, 0x50, 0x08][..],
            &[0x02, 0x00, 0x02, 0x00, 0x20, 0x48, 0x58, 0x08],
            &[0x02, 0x00, 0x02, 0x00, 0x20, 0x42, 0x52, 0x08],
            &[0x02, 0x00, 0x02, 0x00, 0x20, 0x24, 0x34, 0x08],
            &[0x02, 0x80, 0x03, 0x00, 0xA0, 0x00, 0x10, 0x16, 0x0A],
        ] {
            let n = t.len();
            assert_eq!(
                crc16(&t[..n - 2]).to_le_bytes(),
                [t[n - 2], t[n - 1]],
                "{t:02x?}"
            );
        }
        assert_eq!(
            request(0, cmd::MODE, &[mode::BAUD_500K]),
            [2, 0, 2, 0, 0x20, 0x48, 0x58, 8]
        );
        let mut install = vec![mode::INSTALLATION];
        install.extend_from_slice(PASSWORD);
        assert_eq!(request(0, cmd::MODE, &install).len(), 16);
    }

    fn collect(f: &mut Framer, bytes: &[u8]) -> Vec<(u8, Vec<u8>, u8)> {
        let mut out = Vec::new();
        f.push(bytes, 0, &mut |e, _| {
            if let Event::Telegram(t) = e {
                out.push((t.command, t.data.to_vec(), t.status));
            }
        });
        out
    }

    fn reply(command: u8, data: &[u8], status: u8) -> Vec<u8> {
        let mut body = data.to_vec();
        body.push(status);
        // The reply's LEN counts the status byte too: it is part of `body`.
        request(REPLY_ADDR, command, &body)
    }

    #[test]
    fn framer_reads_the_listings_reply_and_counts_acks() {
        let mut f = Framer::new(0);
        let mut acks = 0;
        f.push(
            &[ACK, 0x02, 0x80, 0x03, 0x00, 0xA0, 0x00, 0x10, 0x16, 0x0A],
            7,
            &mut |e, a| match e {
                Event::Ack => acks += 1,
                Event::Telegram(t) => {
                    assert_eq!((t.command, t.data, t.status), (0xA0, &[0u8][..], 0x10));
                    assert_eq!(a.first_ns, 7);
                }
                Event::Nak => panic!("no NAK"),
            },
        );
        assert_eq!(acks, 1);
        assert_eq!(f.counters.telegrams, 1);
    }

    /// A scanner at address 3 may answer to the host's address (80h) or to its own (83h);
    /// a reply of another scanner on the same line (81h) is not ours.
    #[test]
    fn framer_takes_the_host_address_and_its_scanners_own() {
        let mut f = Framer::new(3);
        let mut stream = Vec::new();
        for addr in [0x80, 0x83, 0x81] {
            stream.extend_from_slice(&request(addr, 0xB0, &[0x00, 0x40, 0x10]));
        }
        let got = collect(&mut f, &stream);
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!(f.counters.telegrams, 2);
    }

    #[test]
    fn framer_resynchronises_after_garbage_a_lost_byte_and_a_bad_crc() {
        let good = reply(0xB0, &[2, 0x40, 0x10, 0x00, 0x20, 0x00], 0x10);
        let mut stream = vec![0x02, 0x80, 0xFF, 0x55, 0x02, 0x13];
        stream.extend_from_slice(&good);
        // A lost byte: the next telegram misses one of its values.
        let mut lost = good.clone();
        lost.remove(7);
        stream.extend_from_slice(&lost);
        // A bad CRC.
        let mut bad = good.clone();
        let n = bad.len();
        bad[n - 1] ^= 0xFF;
        stream.extend_from_slice(&bad);
        stream.extend_from_slice(&good);
        let mut f = Framer::new(0);
        // Byte by byte and all at once give the same telegrams.
        let mut one = Vec::new();
        for b in &stream {
            one.extend(collect(&mut f, &[*b]));
        }
        assert_eq!(one.len(), 2, "{one:?}");
        assert!(f.counters.crc_errors >= 2, "{:?}", f.counters);
        let mut g = Framer::new(0);
        assert_eq!(collect(&mut g, &stream), one);
        let m = Measured::parse(&Telegram {
            addr: 0x80,
            command: one[0].0,
            data: &one[0].1,
            status: one[0].2,
        })
        .unwrap();
        assert_eq!(
            (m.unit, m.count(), m.value(0), m.value(1)),
            (Unit::Mm, 2, 16, 32)
        );
    }

    #[test]
    fn measured_values_refuse_short_or_foreign_telegrams() {
        let t = Telegram {
            addr: 0x80,
            command: 0xB0,
            data: &[3, 0x40, 1, 0],
            status: 0,
        };
        assert_eq!(
            Measured::parse(&t),
            Err(MeasuredError::Short { have: 4, count: 3 })
        );
        let t = Telegram {
            addr: 0x80,
            command: 0xBA,
            data: &[],
            status: 0,
        };
        assert_eq!(Measured::parse(&t), Err(MeasuredError::NotMeasured(0xBA)));
        let t = Telegram {
            addr: 0x80,
            command: 0xB0,
            data: &[0, 0xC0],
            status: 0,
        };
        assert_eq!(Measured::parse(&t), Err(MeasuredError::Unit(3)));
    }
}
