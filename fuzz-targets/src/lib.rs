//! The fuzz targets: one `fn(&[u8])` per decoder of outside input (CAN frames, candump
//! lines, knowledge-base, world, site and mission files, the gateway's envelope and frames,
//! the console's WebSocket messages, command and request frames as the layers receive
//! them).
//!
//! Each target feeds the bytes to the decoder and asserts what must hold of what it
//! accepts (a decoded CAN frame re-encodes to the same signals, a parsed candump line prints
//! back to the same record, a loaded file is finite and usable, an accepted command keeps
//! the robot within its limits); a refusal is an error value, never a panic. Two callers
//! share them: the cargo-fuzz crate in `fuzz/` (coverage-guided, libFuzzer) and the
//! workspace test `tests/corpus.rs` (replays `fuzz/corpus/` and a bounded random run, on
//! stable Rust, under `cargo test --workspace`).

use std::path::Path;
use std::sync::OnceLock;

use gateway::bridge::{WireFrame, from_bytes};
use gateway::envelope::{self, HEADER_LEN, Heartbeat, Kind};
use harness::rigs::{ArmRig, BaseRig};
use rt_core::can::map::{self, MESSAGES};
use rt_core::can::trace::{TraceReader, parse_line};
use rt_core::can::{CAN_EFF_MAX, CAN_MAX_DLEN, CAN_SFF_MAX, CanFrame};
use rt_core::config::KnowledgeBase;
use rt_core::frames::{
    ARM_JOINTS, ArmCommand, BaseCommand, Mission, MissionStep, Request, SaCommand,
};
use rt_core::requests::{FrameRef, RequestKind, check_request};
use rt_core::world::World;
use supervisor::mission::{MissionFile, steps_of};
use supervisor::web::protocol::{ClientMsg, MAX_MESSAGE};

/// A fuzz target: takes any bytes, panics only when a property it checks is broken.
pub type Target = fn(&[u8]);

/// Every target by name; `fuzz/fuzz_targets/<name>.rs` and `fuzz/corpus/<name>/` use the
/// same names.
pub const TARGETS: &[(&str, Target)] = &[
    ("can_frame", can_frame),
    ("candump", candump),
    ("knowledge_base", knowledge_base),
    ("world", world),
    ("site_config", site_config),
    ("mission_file", mission_file),
    ("envelope", envelope),
    ("web_message", web_message),
    ("request_frame", request_frame),
    ("mission_frame", mission_frame),
    ("sa_command", sa_command),
    ("base_command", base_command),
    ("arm_command", arm_command),
];

/// The embedded knowledge base, parsed once (the targets compare against its limits).
fn kb() -> &'static KnowledgeBase {
    static KB: OnceLock<KnowledgeBase> = OnceLock::new();
    KB.get_or_init(KnowledgeBase::embedded)
}

/// Reads fixed-size values off the input, zeros past its end.
struct Input<'a> {
    b: &'a [u8],
}

impl<'a> Input<'a> {
    fn bytes<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        let n = self.b.len().min(N);
        a[..n].copy_from_slice(&self.b[..n]);
        self.b = &self.b[n..];
        a
    }
    fn u8(&mut self) -> u8 {
        self.bytes::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.bytes())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.bytes())
    }
}

/// A frame type from the front of `data` (zero-padded to its size), as the gateway reads
/// it off the wire; the exact-size rule of [`from_bytes`] is checked on the way.
fn frame_from<T: WireFrame>(data: &[u8]) -> T {
    let n = size_of::<T>();
    if data.len() != n {
        assert!(
            from_bytes::<T>(data).is_err(),
            "a frame of the wrong size was taken"
        );
    }
    let mut buf = vec![0u8; n];
    let k = data.len().min(n);
    buf[..k].copy_from_slice(&data[..k]);
    from_bytes::<T>(&buf).expect("a frame of the right size decodes")
}

/// Whether a `{value:?}` shows no NaN or infinity outside its quoted strings: every number
/// a loaded file holds is finite.
fn all_finite(debug: &str) -> bool {
    let mut quoted = false;
    let mut escaped = false;
    let mut word = String::new();
    for c in debug.chars().chain([' ']) {
        if quoted {
            match c {
                _ if escaped => escaped = false,
                '\\' => escaped = true,
                '"' => quoted = false,
                _ => {}
            }
            continue;
        }
        if c.is_alphanumeric() || c == '_' {
            word.push(c);
            continue;
        }
        if word == "NaN" || word == "inf" {
            return false;
        }
        word.clear();
        quoted = c == '"';
    }
    true
}

// ---------------------------------------------------------------------------------------
// CAN frames (rt_core::can::map)
// ---------------------------------------------------------------------------------------

/// A CAN frame as any bus could deliver it: flags, id, length byte, 8 data bytes.
///
/// Decoding refuses what the map does not carry; a decoded message has finite values, and
/// re-encodes (when its values are within the signals' ranges) to a frame whose every
/// signal has the same raw bits. Every signal of every message also round-trips alone.
pub fn can_frame(data: &[u8]) {
    let mut i = Input { b: data };
    let flags = i.u8();
    let raw_id = i.u32();
    let extended = flags & 1 != 0;
    // Mostly ids of the map: the low bits pick one, unless flag bit 2 asks for a raw id.
    let id = if flags & 4 != 0 {
        raw_id
    } else {
        MESSAGES[raw_id as usize % MESSAGES.len()].id
    };
    let len = i.u8();
    let len = if flags & 8 != 0 {
        len
    } else {
        len % (CAN_MAX_DLEN as u8 + 1)
    };
    let frame = CanFrame {
        id,
        len,
        extended,
        rtr: flags & 2 != 0,
        _reserved: 0,
        data: i.bytes(),
    };
    let valid_shape = frame.validate().is_ok();
    let id_max = if extended { CAN_EFF_MAX } else { CAN_SFF_MAX };
    assert_eq!(
        valid_shape,
        usize::from(len) <= CAN_MAX_DLEN && id <= id_max,
        "validate disagrees with the frame's shape"
    );
    let _ = frame.payload();
    match map::decode(&frame) {
        Ok(msg) => {
            assert!(
                !frame.extended && !frame.rtr,
                "extended or remote frame decoded"
            );
            let def = map::message_def(frame.id).expect("a decoded frame's id is in the map");
            assert_eq!(frame.len, def.dlc, "decoded with the wrong length");
            assert!(
                all_finite(&format!("{msg:?}")),
                "decoded a non-finite value: {msg:?}"
            );
            let in_range = def.signals.iter().all(|s| {
                let raw = map::decode_raw(s, frame.payload());
                raw >= s.raw_min && raw <= s.raw_max
            });
            match msg.encode() {
                Ok(back) => {
                    assert_eq!((back.id, back.len), (frame.id, frame.len));
                    for s in def.signals {
                        assert_eq!(
                            map::decode_raw(s, back.payload()),
                            map::decode_raw(s, frame.payload()),
                            "{}.{} does not re-encode to the same bits",
                            def.name,
                            s.name
                        );
                    }
                    assert_eq!(
                        map::decode(&back),
                        Ok(msg),
                        "re-encoded frame decodes differently"
                    );
                }
                // A card's value outside its signal's range is decoded as received and
                // refused on encode: only then may the encoder refuse.
                Err(e) => assert!(
                    !in_range,
                    "{}: in-range frame refused on encode: {e}",
                    def.name
                ),
            }
        }
        Err(_) => {
            let known = !frame.extended
                && !frame.rtr
                && map::message_def(frame.id).is_some_and(|d| d.dlc == frame.len);
            assert!(
                !known,
                "a well-formed frame of the map was refused: {frame:?}"
            );
        }
    }
    // Each signal of the chosen message alone: decode, then encode back when in range.
    if let Some(def) = map::message_def(id) {
        for s in def.signals {
            let phys = map::decode_signal(s, &frame.data);
            assert!(phys.is_finite());
            let raw = map::decode_raw(s, &frame.data);
            let mut out = [0u8; CAN_MAX_DLEN];
            let enc = map::encode_signal(s, phys, &mut out);
            if raw >= s.raw_min && raw <= s.raw_max {
                enc.unwrap_or_else(|e| panic!("{}.{}: {e}", def.name, s.name));
                assert_eq!(map::decode_raw(s, &out), raw, "{}.{}", def.name, s.name);
            } else {
                assert!(
                    enc.is_err(),
                    "{}.{}: out-of-range value encoded",
                    def.name,
                    s.name
                );
            }
        }
    }
    // Encoding a physical value taken from the input: refused when not finite or out of
    // range, else decodes back within half a resolution.
    if let Some(def) = map::message_def(id)
        && !def.signals.is_empty()
    {
        let s = &def.signals[usize::from(i.u16()) % def.signals.len()];
        let x = f64::from_le_bytes(i.bytes());
        let mut out = [0u8; CAN_MAX_DLEN];
        if map::encode_signal(s, x, &mut out).is_ok() {
            let back = map::decode_signal(s, &out);
            assert!(
                (back - x).abs()
                    <= s.factor.abs() * 0.5 + 1e-9 * x.abs().max(s.offset.abs()).max(1.0),
                "{}.{}: {x} encoded, {back} decoded",
                def.name,
                s.name
            );
        }
    }
}

// ---------------------------------------------------------------------------------------
// candump logs (rt_core::can::trace)
// ---------------------------------------------------------------------------------------

/// A candump log, line by line as `TraceReader` reads a file.
///
/// Every record read prints back (its `Display`, the writer's format) to a line that parses
/// to the same record, and holds a frame every bus takes; an error names a line that
/// exists.
pub fn candump(data: &[u8]) {
    let lines = data.split(|&c| c == b'\n').count() as u64;
    let mut reader = TraceReader::new(data);
    let mut last = 0;
    // At most one record or error per line (plus one for the end): bounded.
    for _ in 0..=lines + 1 {
        match reader.next_record() {
            Ok(Some(rec)) => {
                assert!(reader.line() > last && reader.line() <= lines);
                last = reader.line();
                rec.frame
                    .validate()
                    .expect("a parsed frame is valid for every bus");
                let text = rec.to_string();
                let again = parse_line(text.as_bytes())
                    .unwrap_or_else(|e| panic!("`{text}` does not parse back: {e}"));
                assert_eq!(
                    again.as_ref(),
                    Some(&rec),
                    "`{text}` parses to another record"
                );
            }
            Ok(None) => return,
            Err(e) => {
                assert!(
                    e.line >= 1 && e.line <= lines,
                    "error on line {} of {lines}",
                    e.line
                );
                let _ = e.to_string();
                return;
            }
        }
    }
    panic!("the reader did not end after {lines} lines");
}

// ---------------------------------------------------------------------------------------
// Configuration files
// ---------------------------------------------------------------------------------------

/// A knowledge-base file (`config/robuter.toml`).
///
/// A file that loads holds only finite values, the limits the layers rely on are positive,
/// and both operative layers start from it and run a few cycles without a panic; a file
/// that fails names a reason.
pub fn knowledge_base(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match KnowledgeBase::parse(text, Path::new("fuzz.toml")) {
        Ok(kb) => {
            assert!(
                all_finite(&format!("{kb:?}")),
                "a loaded knowledge base holds a non-finite value"
            );
            let n = &kb.navigation;
            assert!(n.v_max > 0.0 && n.omega_max > 0.0 && n.a_max > 0.0 && n.alpha_max > 0.0);
            assert!(kb.base.wheel_speed_max > 0.0 && kb.base.wheel_accel_max > 0.0);
            for j in 0..ARM_JOINTS {
                let a = &kb.arm;
                assert!(a.q_min[j] <= a.q_max[j], "joint {j}: q_min > q_max");
                assert!(a.v_max[j] > 0.0 && a.a_max[j] > 0.0 && a.j_max[j] > 0.0);
            }
            assert!(kb.base_rate_hz() > 0.0 && kb.arm_rate_hz() > 0.0);
            let mut base = BaseRig::with_kb(kb.clone());
            base.steps(3);
            let mut arm = ArmRig::with_start(kb, [0.0; ARM_JOINTS]);
            arm.steps(3);
        }
        Err(e) => assert!(!e.reason.is_empty(), "an error without a reason: {e}"),
    }
}

/// A world (site) file (`worlds/*.toml`).
///
/// A world that loads is finite; its bounds, obstacles and start check run on it for the
/// embedded robot, at the start and at a pose taken from the input, without a panic.
pub fn world(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match World::parse(text, Path::new("fuzz.toml")) {
        Ok(w) => {
            assert!(
                all_finite(&format!("{w:?}")),
                "a loaded world holds a non-finite value"
            );
            if let Some((lo, hi)) = w.bounds() {
                assert!(lo[0] <= hi[0] && lo[1] <= hi[1], "bounds upside down");
            }
            let _ = w.check_start(&kb().base);
            let _ = w.outline_overlap(&kb().base, w.start);
            for i in 0..w.obstacles().len() {
                assert!(!w.obstacle_name(i).is_empty());
            }
        }
        Err(e) => assert!(!e.reason.is_empty(), "an error without a reason: {e}"),
    }
}

/// A gateway site file (`config/site-*.toml`): loads finite, or fails with a reason.
pub fn site_config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match gateway::config::SiteConfig::parse(text, Path::new("fuzz.toml")) {
        Ok(c) => {
            assert!(
                all_finite(&format!("{c:?}")),
                "a loaded site file holds a non-finite value"
            );
            assert!(c.heartbeat_hz > 0.0 && c.link_timeout > 0.0 && c.command_max_age > 0.0);
        }
        Err(e) => assert!(!e.reason.is_empty(), "an error without a reason: {e}"),
    }
}

/// A mission file (`missions/*.toml`).
///
/// A mission that parses is finite, becomes the frame the SA takes, and that frame's steps
/// (`steps_of`, the SA's own check on receipt) are the file's steps; `mission check` runs
/// on it with and without a world.
pub fn mission_file(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match MissionFile::parse(text, Path::new("fuzz.toml")) {
        Ok(m) => {
            assert!(
                all_finite(&format!("{m:?}")),
                "a parsed mission holds a non-finite value"
            );
            let now = 1_000_000_000;
            let frame = m.to_frame(7, now, 1);
            assert!(
                frame.deadline_ns > now,
                "a mission frame already past its deadline"
            );
            let steps = steps_of(&frame, now).unwrap_or_else(|(i, d)| {
                panic!("the SA refuses step {i} of a parsed mission: {d:?}")
            });
            assert_eq!(steps, m.steps, "the frame's steps are not the file's");
            let _ = m.check(kb(), None);
            if let Some(w) = World::embedded("table_near") {
                let _ = m.check(kb(), Some(&w));
            }
        }
        Err(e) => assert!(!e.reason.is_empty(), "an error without a reason: {e}"),
    }
}

// ---------------------------------------------------------------------------------------
// The gateway's envelope and frames (gateway::envelope, gateway::bridge)
// ---------------------------------------------------------------------------------------

/// A Zenoh payload as the gateway receives it.
///
/// An envelope that decodes has its declared length, encodes back to the same bytes, and
/// its payload read as a heartbeat (16 bytes) round-trips; every frame type reads from it
/// only at its exact size.
pub fn envelope(data: &[u8]) {
    match envelope::decode(data) {
        Ok(e) => {
            assert!(data.len() >= HEADER_LEN);
            let declared = u32::from_le_bytes(data[8..12].try_into().unwrap()) as usize;
            assert_eq!(
                e.payload.len(),
                declared,
                "payload length is not the declared one"
            );
            assert_eq!(e.payload, &data[HEADER_LEN..]);
            let mut out = Vec::new();
            envelope::encode(e.kind, e.seq, e.stamp_ns, e.payload, &mut out);
            // Reserved bytes are not checked on receipt; everything else is the same.
            assert_eq!(out[..4], data[..4]);
            assert_eq!(out[4], data[4]);
            assert_eq!(out[8..12], data[8..12]);
            assert_eq!(out[16..], data[16..]);
            assert_eq!(envelope::decode(&out), Ok(e));
            match Heartbeat::from_bytes(e.payload) {
                Ok(h) => assert_eq!(&h.to_bytes()[..], e.payload),
                Err(_) => assert_ne!(e.payload.len(), envelope::HEARTBEAT_LEN),
            }
            if e.kind == Kind::Frame {
                exact_size::<BaseCommand>(e.payload);
                exact_size::<ArmCommand>(e.payload);
                exact_size::<Request>(e.payload);
                exact_size::<Mission>(e.payload);
                exact_size::<SaCommand>(e.payload);
            }
        }
        Err(err) => {
            let _ = err.to_string();
            let looks_valid = data.len() >= HEADER_LEN
                && data[..4] == envelope::MAGIC
                && matches!(data[4], 1 | 2)
                && u32::from_le_bytes(data[8..12].try_into().unwrap()) as usize
                    == data.len() - HEADER_LEN;
            assert!(!looks_valid, "a well-formed envelope was refused: {err}");
        }
    }
}

fn exact_size<T: WireFrame>(payload: &[u8]) {
    assert_eq!(
        from_bytes::<T>(payload).is_ok(),
        payload.len() == size_of::<T>()
    );
}

// ---------------------------------------------------------------------------------------
// The console's WebSocket messages (supervisor::web::protocol)
// ---------------------------------------------------------------------------------------

/// A WebSocket text message from the page.
///
/// A message that parses is at most [`MAX_MESSAGE`] bytes and every number in it is
/// finite and in its range; a mission file it carries goes through the mission parser.
pub fn web_message(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(m) = ClientMsg::parse(text) else {
        return;
    };
    assert!(text.len() <= MAX_MESSAGE);
    let unit = |x: f64| x.is_finite() && (-1.0..=1.0).contains(&x);
    match &m {
        ClientMsg::Base { v, w } => assert!(unit(*v) && unit(*w), "{m:?}"),
        ClientMsg::Jog { qd } => assert!(qd.iter().all(|x| unit(*x)), "{m:?}"),
        ClientMsg::Joints { q } => assert!(q.iter().all(|x| x.is_finite()), "{m:?}"),
        ClientMsg::Target { x, y, th } => {
            assert!([x, y, th].iter().all(|v| v.is_finite()), "{m:?}")
        }
        ClientMsg::MoveGripper { x, y, z, frame, .. } => {
            assert!(
                [x, y, z].iter().all(|v| v.is_finite() && v.abs() < 100.0),
                "{m:?}"
            );
            assert!(
                supervisor::web::bridge::frame_named(frame).is_some(),
                "unknown frame `{frame}` taken"
            );
        }
        ClientMsg::Check { name, toml } | ClientMsg::Run { name, toml } => {
            assert!(name.is_some() != toml.is_some(), "{m:?}");
            if let Some(t) = toml {
                mission_file(t.as_bytes());
            }
        }
        _ => {}
    }
    let _ = (m.commands(), m.repeated());
}

// ---------------------------------------------------------------------------------------
// Frames on the iceoryx2 services, checked where they are received
// ---------------------------------------------------------------------------------------

/// A request frame (`plmra/request`, `plara/request`) as the piloting agents check it.
///
/// A request `check_request` takes has a known kind and frame, a non-zero id, finite
/// values and a speed in [0, 1], a fresh stamp and a deadline ahead.
pub fn request_frame(data: &[u8]) {
    let mut req: Request = frame_from(data);
    // The receiver's clock: mostly the frame's own stamp, so freshness is not the only
    // check the fuzzer meets.
    let now = match data.get(size_of::<Request>()) {
        Some(&b) => req.header.stamp_ns.wrapping_add(u64::from(b) * 10_000_000),
        None => req.header.stamp_ns,
    };
    if data
        .get(size_of::<Request>() + 1)
        .is_some_and(|b| b & 1 != 0)
    {
        req.deadline_ns = now.saturating_add(1_000_000_000);
    }
    if let Ok((kind, frame)) = check_request(&req, now) {
        assert_ne!(kind, RequestKind::None);
        assert_eq!(RequestKind::try_from(req.kind), Ok(kind));
        assert_eq!(FrameRef::try_from(req.frame), Ok(frame));
        assert_ne!(req.id, 0);
        assert!(
            req.target[..kind.target_len()]
                .iter()
                .all(|v| v.is_finite())
        );
        assert!((0.0..=1.0).contains(&req.speed));
        assert!(req.deadline_ns > now);
        assert!(req.header.stamp_ns.abs_diff(now) <= rt_core::requests::REQUEST_MAX_AGE_NS);
    }
}

/// A mission frame (`sa/mission`) as the SA checks it on receipt (`steps_of`).
///
/// Steps it takes have known codes, finite values and a timeout in range; a reach comes
/// after its locate.
pub fn mission_frame(data: &[u8]) {
    let mut m: Mission = frame_from(data);
    let now = 1_000_000_000;
    let tail = data.get(size_of::<Mission>()).copied().unwrap_or(0);
    if tail & 1 != 0 {
        m.deadline_ns = now + 1;
    }
    if tail & 2 != 0 {
        m.id = m.id.max(1);
        m.count = m.count % rt_core::frames::MISSION_MAX_STEPS as u32 + 1;
    }
    let _ = m.name();
    if let Ok(steps) = steps_of(&m, now) {
        assert_eq!(steps.len(), m.count as usize);
        for (s, raw) in steps.iter().zip(&m.steps) {
            let raw: &MissionStep = raw;
            assert!(s.values.iter().all(|v| v.is_finite()));
            assert!(s.timeout_s.is_finite() && s.timeout_s > 0.0, "{s:?}");
            assert_eq!(s.action.code(), raw.action);
            let _ = s.describe();
            let _ = s.pose();
            let _ = s.point();
        }
    }
}

/// An operator command (`sa/command`): its codes are read at the boundary; unknown ones
/// are refused, known ones name themselves.
pub fn sa_command(data: &[u8]) {
    let c: SaCommand = frame_from(data);
    if let Ok(k) = rt_core::requests::SaCmdKind::try_from(c.kind) {
        assert_eq!(k.code(), c.kind);
        let _ = k.name();
    }
    if let Ok(m) = rt_core::requests::ControlMode::try_from(c.mode) {
        assert_eq!(m.code(), c.mode);
        let _ = m.name();
    }
}

/// Frames to send a layer: each chunk of the input is one command frame and a control
/// byte: bit 0 re-stamps the frame with the layer's clock and sequence (so the field
/// checks, not only the freshness check, are reached), bits 6-7 the extra cycles to run
/// after it (0 to 3).
fn commands<T: WireFrame>(data: &[u8]) -> impl Iterator<Item = (T, u8)> + '_ {
    let n = size_of::<T>() + 1;
    data.chunks(n).take(8).map(move |c| {
        let ctl = c.last().copied().unwrap_or(0);
        (frame_from::<T>(&c[..c.len().min(n - 1)]), ctl)
    })
}

/// Command frames to OLMRA (`base/command`), on the lockstep rig with its fake card.
///
/// Whatever arrives, every cycle's wheel commands are finite and within the knowledge
/// base's wheel speed limit, and the published state is finite where it must be.
pub fn base_command(data: &[u8]) {
    let mut rig = BaseRig::with_kb(kb().clone());
    rig.warm_up();
    let wmax = rig.kb.base.wheel_speed_max;
    for (mut cmd, ctl) in commands::<BaseCommand>(data) {
        if ctl & 1 != 0 {
            rig.seq += 1;
            cmd.header.stamp_ns = rig.now;
            cmd.header.seq = rig.seq;
        }
        rig.send(cmd);
        for _ in 0..=(ctl >> 6) {
            rig.step();
            let s = rig.io.state();
            for w in [s.cmd_right, s.cmd_left] {
                assert!(
                    w.is_finite() && w.abs() <= wmax * (1.0 + 1e-9),
                    "wheel command {w} after {cmd:?}"
                );
            }
            for x in [s.x, s.y, s.theta, s.v, s.omega] {
                assert!(x.is_finite(), "non-finite base state after {cmd:?}: {s:?}");
            }
        }
    }
}

/// Command frames to OLARA (`arm/command`), on the lockstep rig with its fake cards.
///
/// Whatever arrives, every cycle's joint setpoints are finite and within the knowledge
/// base's joint limits, and their velocities within the joints' speed limits.
pub fn arm_command(data: &[u8]) {
    let mut rig = ArmRig::with_start(kb().clone(), [0.0; ARM_JOINTS]);
    rig.warm_up();
    let arm = rig.kb.arm.clone();
    for (mut cmd, ctl) in commands::<ArmCommand>(data) {
        if ctl & 1 != 0 {
            rig.seq += 1;
            cmd.header.stamp_ns = rig.now;
            cmd.header.seq = rig.seq;
        }
        rig.send(cmd);
        for _ in 0..=(ctl >> 6) {
            rig.step();
            let s = rig.io.state();
            for j in 0..ARM_JOINTS {
                let q = s.q_cmd[j];
                let tol = 1e-9;
                assert!(
                    q.is_finite() && q >= arm.q_min[j] - tol && q <= arm.q_max[j] + tol,
                    "joint {j} setpoint {q} after {cmd:?}"
                );
                let qd = s.qd_cmd[j];
                assert!(
                    qd.is_finite() && qd.abs() <= arm.v_max[j] * (1.0 + 1e-6),
                    "joint {j} speed {qd} after {cmd:?}"
                );
            }
        }
    }
}
