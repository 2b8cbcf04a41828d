//! The logic of the `kin` tool: PLARA's Position Calculation (DKM, IKM, position-only IKM
//! and workspace test, paper §6.4) on JSON lines.
//!
//! One JSON object per input line, one JSON object per output line; blank lines are
//! skipped. Lengths in m, angles in rad, a pose as the 16 entries of a 4×4 homogeneous
//! transform in row-major order.
//!
//! | command    | request                                   | response                                                   |
//! |------------|-------------------------------------------|------------------------------------------------------------|
//! | `fk`       | `{"q":[6]}`                               | `{"pose":[16],"position":[3]}`                             |
//! | `ik`       | `{"pose":[16],"current":[6]?}`            | `{"solutions":[[6],...]}` (nearest to `current` first)     |
//! | `ik-point` | `{"point":[3],"current":[6]?}`            | `{"q":[6],"pose":[16],"solutions":[...],"approach":[3],"tilt":rad}` |
//! | `reach`    | `{"point":[3]}`                           | `{"reachable":bool,"reason":null or code,"message"?}`      |
//!
//! `current` defaults to the zero configuration. A request that cannot be answered gives
//! `{"line":n,"error":code,"message":"..."}` for that line, codes: `parse` (not JSON or not
//! the request's shape), `bad_request`, `non_finite`, `not_rigid`, `out_of_reach`,
//! `outside_joint_limits`; the `reach` reasons are those of
//! [`WorkspaceError::code`](rt_core::kinematics::WorkspaceError::code).
//!
//! Frames: by default poses and points are in R_M ([`Frame::Manipulator`]). With
//! [`Frame::Robot`] they are in R_A for a base pose (X_B, Y_B, θ_B), through
//! ᴬT_M = ᴬT_B·ᴮT_M (eq. 8-10); a request may then carry its own `"base":[x, y, θ]`.

use nalgebra::{Matrix4, Vector3, Vector4};
use rt_core::config::KnowledgeBase;
use rt_core::kinematics::{
    IkError, IkSolutions, ModelError, Ulm, manipulator_transform, position, rigid_inverse,
};
use rt_core::odometry::Pose2;
use serde::Deserialize;
use serde_json::{Value, json};
use std::io::{self, BufRead, Write};

/// The four commands of the tool.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// DKM: joint positions → pose.
    Fk,
    /// IKM: pose → every joint solution within the limits.
    Ik,
    /// Position-only IKM: point → chosen pose and joint solutions.
    IkPoint,
    /// Workspace test: point → reachable or the reason.
    Reach,
}

/// The frame of the poses and points of the requests and responses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Frame {
    /// R_M, the manipulator frame.
    Manipulator,
    /// R_A, the absolute frame, for this default base pose.
    Robot(Pose2),
}

/// Why a request line got an error object.
#[derive(Debug, Clone, PartialEq)]
pub struct LineError {
    /// Short snake-case code.
    pub code: &'static str,
    /// Human-readable explanation.
    pub message: String,
}

impl LineError {
    fn new(code: &'static str, message: impl Into<String>) -> Self {
        LineError {
            code,
            message: message.into(),
        }
    }
}

impl From<IkError> for LineError {
    fn from(e: IkError) -> Self {
        let code = match e {
            IkError::NonFinite => "non_finite",
            IkError::NotRigid => "not_rigid",
            IkError::OutOfReach => "out_of_reach",
            IkError::OutsideJointLimits => "outside_joint_limits",
        };
        LineError::new(code, e.to_string())
    }
}

/// Counts of one run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunStats {
    /// Requests answered (blank lines not counted).
    pub requests: usize,
    /// Of them, answered with an error object.
    pub errors: usize,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FkRequest {
    q: [f64; 6],
    base: Option<[f64; 3]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct IkRequest {
    pose: [f64; 16],
    current: Option<[f64; 6]>,
    base: Option<[f64; 3]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PointRequest {
    point: [f64; 3],
    current: Option<[f64; 6]>,
    base: Option<[f64; 3]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ReachRequest {
    point: [f64; 3],
    base: Option<[f64; 3]>,
}

/// The tool: the model and the frame, built once.
#[derive(Debug, Clone)]
pub struct Kin {
    kb: KnowledgeBase,
    model: Ulm,
    frame: Frame,
}

/// A row-major 4×4 from 16 numbers.
fn matrix_from_row_major(v: &[f64; 16]) -> Matrix4<f64> {
    Matrix4::from_row_slice(v)
}

/// The 16 entries of `m`, row-major.
fn row_major(m: &Matrix4<f64>) -> Vec<f64> {
    (0..4)
        .flat_map(|r| (0..4).map(move |c| m[(r, c)]))
        .collect()
}

fn solutions_json(s: &IkSolutions) -> Value {
    Value::from(s.iter().map(|q| q.to_vec()).collect::<Vec<_>>())
}

impl Kin {
    /// Builds the tool for a knowledge base and a frame.
    pub fn new(kb: &KnowledgeBase, frame: Frame) -> Result<Self, ModelError> {
        Ok(Kin {
            model: Ulm::new(&kb.arm)?,
            kb: kb.clone(),
            frame,
        })
    }

    /// The kinematic model.
    pub fn model(&self) -> &Ulm {
        &self.model
    }

    /// ᴬT_M for this request, or `None` in R_M.
    fn request_frame(&self, base: Option<[f64; 3]>) -> Result<Option<Matrix4<f64>>, LineError> {
        let pose = match (self.frame, base) {
            (Frame::Manipulator, None) => return Ok(None),
            (Frame::Manipulator, Some(_)) => {
                return Err(LineError::new(
                    "bad_request",
                    "\"base\" needs the robot frame (--frame robot)",
                ));
            }
            (Frame::Robot(p), None) => p,
            (Frame::Robot(_), Some([x, y, theta])) => Pose2 { x, y, theta },
        };
        if ![pose.x, pose.y, pose.theta].iter().all(|v| v.is_finite()) {
            return Err(LineError::new("non_finite", "non-finite base pose"));
        }
        Ok(Some(manipulator_transform(
            &self.kb.base,
            &self.kb.arm,
            pose,
        )))
    }

    /// Answers one request line (without the line number).
    pub fn handle(&self, cmd: Command, line: &str) -> Result<Value, LineError> {
        let parse_err = |e: serde_json::Error| LineError::new("parse", e.to_string());
        match cmd {
            Command::Fk => {
                let r: FkRequest = serde_json::from_str(line).map_err(parse_err)?;
                if !r.q.iter().all(|v| v.is_finite()) {
                    return Err(IkError::NonFinite.into());
                }
                let mut t = self.model.dkm(&r.q);
                if let Some(am) = self.request_frame(r.base)? {
                    t = am * t;
                }
                let p = position(&t);
                Ok(json!({ "pose": row_major(&t), "position": [p.x, p.y, p.z] }))
            }
            Command::Ik => {
                let r: IkRequest = serde_json::from_str(line).map_err(parse_err)?;
                let mut t = matrix_from_row_major(&r.pose);
                if let Some(am) = self.request_frame(r.base)? {
                    t = rigid_inverse(&am) * t;
                }
                let current = r.current.unwrap_or([0.0; 6]);
                let sols = self.model.ikm(&t, &current)?;
                Ok(json!({ "solutions": solutions_json(&sols) }))
            }
            Command::IkPoint => {
                let r: PointRequest = serde_json::from_str(line).map_err(parse_err)?;
                let am = self.request_frame(r.base)?;
                let p = self.to_manipulator(am.as_ref(), r.point);
                let current = r.current.unwrap_or([0.0; 6]);
                let s = self.model.ikm_point(&p, &current)?;
                let (pose, approach) = match am {
                    Some(am) => (am * s.pose, am.fixed_view::<3, 3>(0, 0) * s.approach),
                    None => (s.pose, s.approach),
                };
                Ok(json!({
                    "q": s.q.to_vec(),
                    "pose": row_major(&pose),
                    "solutions": solutions_json(&s.solutions),
                    "approach": [approach.x, approach.y, approach.z],
                    "tilt": s.tilt,
                }))
            }
            Command::Reach => {
                let r: ReachRequest = serde_json::from_str(line).map_err(parse_err)?;
                let am = self.request_frame(r.base)?;
                let p = self.to_manipulator(am.as_ref(), r.point);
                Ok(match self.model.workspace_test(&p) {
                    Ok(()) => json!({ "reachable": true, "reason": null }),
                    Err(e) => json!({
                        "reachable": false,
                        "reason": e.code(),
                        "message": e.to_string(),
                    }),
                })
            }
        }
    }

    /// A point of a request in R_M.
    fn to_manipulator(&self, am: Option<&Matrix4<f64>>, p: [f64; 3]) -> Vector3<f64> {
        let p = Vector3::from(p);
        match am {
            Some(am) => (rigid_inverse(am) * Vector4::new(p.x, p.y, p.z, 1.0)).xyz(),
            None => p,
        }
    }

    /// Answers one line: the response, or an error object with the line number.
    pub fn respond(&self, cmd: Command, line: &str, line_no: usize) -> Value {
        match self.handle(cmd, line) {
            Ok(v) => v,
            Err(e) => json!({ "line": line_no, "error": e.code, "message": e.message }),
        }
    }

    /// Answers every line of `input` on `output`, one JSON object per line, flushed per
    /// line (the tool can serve as a co-process). Invalid UTF-8 is a malformed line.
    pub fn run(
        &self,
        cmd: Command,
        mut input: impl BufRead,
        mut output: impl Write,
    ) -> io::Result<RunStats> {
        let mut stats = RunStats::default();
        let mut buf = Vec::new();
        let mut line_no = 0;
        loop {
            buf.clear();
            if input.read_until(b'\n', &mut buf)? == 0 {
                break;
            }
            line_no += 1;
            let response = match std::str::from_utf8(&buf) {
                Ok(text) if text.trim().is_empty() => continue,
                Ok(text) => self.respond(cmd, text, line_no),
                Err(e) => json!({ "line": line_no, "error": "parse", "message": e.to_string() }),
            };
            stats.requests += 1;
            stats.errors += usize::from(response.get("error").is_some());
            serde_json::to_writer(&mut output, &response)?;
            output.write_all(b"\n")?;
            output.flush()?;
        }
        Ok(stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kin(frame: Frame) -> Kin {
        Kin::new(&KnowledgeBase::embedded(), frame).expect("the ULM table")
    }

    fn run(k: &Kin, cmd: Command, input: &str) -> Vec<Value> {
        let mut out = Vec::new();
        k.run(cmd, input.as_bytes(), &mut out)
            .expect("in-memory I/O");
        String::from_utf8(out)
            .expect("UTF-8")
            .lines()
            .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
            .collect()
    }

    fn floats(v: &Value) -> Vec<f64> {
        v.as_array()
            .expect("an array")
            .iter()
            .map(|x| x.as_f64().expect("a number"))
            .collect()
    }

    #[test]
    fn fk_ik_round_trip_on_json_lines() {
        let k = kin(Frame::Manipulator);
        let q = [0.1, 0.2, 0.9, -0.3, 0.4, 0.5];
        let fk = run(&k, Command::Fk, &format!("{}\n", json!({ "q": q })));
        assert_eq!(fk.len(), 1);
        let pose = floats(&fk[0]["pose"]);
        assert_eq!(pose.len(), 16);
        assert_eq!(&pose[12..], &[0.0, 0.0, 0.0, 1.0], "row-major: last row");
        assert_eq!(floats(&fk[0]["position"]), vec![pose[3], pose[7], pose[11]]);
        let line = json!({ "pose": pose, "current": q }).to_string();
        let ik = run(
            &k,
            Command::Ik,
            &format!("{line}\n\n{}\n", json!({ "pose": pose })),
        );
        assert_eq!(ik.len(), 2, "the blank line is skipped");
        let first = floats(&ik[0]["solutions"][0]);
        for (a, b) in first.iter().zip(q) {
            assert!((a - b).abs() < 1e-9, "{first:?} vs {q:?}");
        }
        assert!(ik[1]["solutions"].as_array().is_some_and(|s| !s.is_empty()));
    }

    #[test]
    fn malformed_lines_give_an_error_object_with_their_number() {
        let k = kin(Frame::Manipulator);
        let input =
            "{\"q\":[0,0,0,0,0,0]}\nnot json\n{\"q\":[1,2]}\n{\"q\":[0,0,0,0,0,0],\"x\":1}\n";
        let out = run(&k, Command::Fk, input);
        assert_eq!(out.len(), 4);
        assert!(out[0].get("pose").is_some());
        for (i, o) in out.iter().enumerate().skip(1) {
            assert_eq!(o["line"], json!(i + 1), "{o}");
            assert_eq!(o["error"], json!("parse"), "{o}");
        }
        let mut sink = Vec::new();
        let stats = k
            .run(
                Command::Fk,
                &b"\xff\xfe\n{\"q\":[0,0,0,0,0,0]}\n"[..],
                &mut sink,
            )
            .expect("in-memory I/O");
        assert_eq!(
            stats,
            RunStats {
                requests: 2,
                errors: 1
            }
        );
    }

    #[test]
    fn ik_errors_name_the_reason() {
        let k = kin(Frame::Manipulator);
        let far = json!({ "pose": [1,0,0,3, 0,-1,0,0, 0,0,-1,0, 0,0,0,1] });
        let skew = json!({ "pose": [2,0,0,0.5, 0,-1,0,0, 0,0,-1,0, 0,0,0,1] });
        // q1 = 150° is outside [−95°, 96°] and no other branch fits.
        let behind = k
            .model()
            .dkm(&[150f64.to_radians(), 0.3, 0.5, 0.2, -0.4, 0.1]);
        let behind = json!({ "pose": row_major(&behind) });
        let out = run(&k, Command::Ik, &format!("{far}\n{skew}\n{behind}\n"));
        assert_eq!(out[0]["error"], json!("out_of_reach"));
        assert!(out[0]["message"].as_str().is_some_and(|m| !m.is_empty()));
        assert_eq!(out[1]["error"], json!("not_rigid"));
        assert_eq!(out[2]["error"], json!("outside_joint_limits"));
        assert_eq!(out[2]["line"], json!(3));
    }

    #[test]
    fn ik_point_and_reach_agree() {
        let k = kin(Frame::Manipulator);
        let p = k.model().tool_point(&[0.2, 0.3, 1.0, 0.1, -0.4, 0.0]);
        let input = format!(
            "{}\n{}\n",
            json!({ "point": [p.x, p.y, p.z] }),
            json!({ "point": [3.0, 0.0, 0.5] })
        );
        let ikp = run(&k, Command::IkPoint, &input);
        let reach = run(&k, Command::Reach, &input);
        let q: [f64; 6] = floats(&ikp[0]["q"]).try_into().expect("6 joints");
        assert!((k.model().tool_point(&q) - p).norm() < 1e-9);
        assert_eq!(floats(&ikp[0]["pose"]).len(), 16);
        assert!(
            !ikp[0]["solutions"]
                .as_array()
                .expect("solutions")
                .is_empty()
        );
        assert_eq!(reach[0], json!({ "reachable": true, "reason": null }));
        assert_eq!(ikp[1]["error"], json!("out_of_reach"));
        assert_eq!(reach[1]["reachable"], json!(false));
        assert_eq!(reach[1]["reason"], json!("beyond_max_reach"));
    }

    #[test]
    fn the_robot_frame_goes_through_the_base_and_the_mount() {
        let base = Pose2 {
            x: 1.0,
            y: 2.0,
            theta: std::f64::consts::FRAC_PI_2,
        };
        let k = kin(Frame::Robot(base));
        let q = [0.0; 6];
        let fk = run(&k, Command::Fk, &format!("{}\n", json!({ "q": q })));
        // O_E at q = 0 in R_B: (X_M + a3, Y_M − d2, Z_M + d1 + d3 − d4 − d_eff).
        let p = floats(&fk[0]["position"]);
        let expect = [1.0 + 0.10849, 2.0 + 0.127 + 0.402, 0.120 + 0.520 - 0.206];
        for (a, b) in p.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12, "{p:?}");
        }
        // The pose in R_A comes back to q = 0; a per-line base moves the target.
        let pose = fk[0]["pose"].clone();
        let ik = run(&k, Command::Ik, &format!("{}\n", json!({ "pose": pose })));
        let first = floats(&ik[0]["solutions"][0]);
        assert!(first.iter().all(|x| x.abs() < 1e-9), "{first:?}");
        let point = json!({ "point": p, "base": [5.0, 5.0, 0.0] });
        let reach = run(&k, Command::Reach, &format!("{point}\n"));
        assert_eq!(reach[0]["reachable"], json!(false));
        let arm = kin(Frame::Manipulator);
        let out = run(&arm, Command::Reach, &format!("{point}\n"));
        assert_eq!(out[0]["error"], json!("bad_request"));
    }
}
