//! The Supervisory Agent's account to the operator: the mission progress on `sa/progress`
//! (at each change, about 5 Hz while a mission runs, and the last end for late consoles),
//! "Mission impossible" for a mission never accepted, and the SA's status.

use super::{Phase, Run, SA_STATUS_PERIOD_NS, Supervisor};
use nalgebra::Vector3;
use rt_core::frames::{AgentStatus, Header, Mission, MissionProgress, agent};
use rt_core::requests::{Detail, MissionAction, MissionState, Mode, Outcome};
use rt_core::services;

pub(super) fn agent_suffix(who: u32) -> String {
    if who == 0 {
        String::new()
    } else {
        format!(" ({})", agent_name(who))
    }
}

/// The paper's name of an agent id.
pub fn agent_name(id: u32) -> &'static str {
    match id {
        agent::SA => "SA",
        agent::PLMRA => "PLMRA",
        agent::PLARA => "PLARA",
        agent::OLMRA => "OLMRA",
        agent::OLARA => "OLARA",
        agent::SIM_PLANT => "sim plant",
        agent::GATEWAY => "gateway",
        agent::CONSOLE => "console",
        _ => "agent",
    }
}

impl Supervisor {
    /// "Mission impossible" for a mission that was never accepted.
    pub(super) fn refuse(&mut self, now: u64, m: &Mission, why: Detail, who: u32) {
        self.refused += 1;
        tracing::warn!(
            "SA: Mission impossible: `{}`: {why}{}",
            m.name(),
            agent_suffix(who)
        );
        let p = MissionProgress {
            header: Header::default(),
            mission_id: m.id,
            state: MissionState::Impossible.code(),
            // Refused as a whole, at no step.
            step: u32::MAX,
            count: m.count,
            outcome: Outcome::Rejected.code(),
            detail: why.code(),
            agent: who,
            ..self.progress_base()
        };
        self.send_progress(now, p);
    }

    pub(super) fn progress_base(&self) -> MissionProgress {
        let nan3 = [f64::NAN; 3];
        MissionProgress {
            control: self.mode.code(),
            base_pose: self.pose().map_or(nan3, |p| [p.x, p.y, p.theta]),
            distance: f64::NAN,
            point: nan3,
            new_position: nan3,
            ..MissionProgress::default()
        }
    }

    pub(super) fn send_progress(&mut self, now: u64, mut p: MissionProgress) {
        self.progress_seq += 1;
        p.header = Header::new(self.sender(), self.progress_seq, now);
        self.last_progress_ns = now;
        if MissionState::try_from(p.state).is_ok_and(MissionState::is_final) {
            self.last_final = Some(p);
        }
        let _ = services::publish(&self.progress, p);
    }

    pub(super) fn publish_progress(&mut self, now: u64, state: MissionState) {
        let mut p = self.progress_base();
        p.state = state.code();
        if let Some(r) = &self.run {
            p.mission_id = r.frame.id;
            p.step = r.index as u32;
            p.count = r.steps.len() as u32;
            p.action = r.steps.get(r.index).map_or(0, |s| s.action.code());
            p.outcome = r.outcome.code();
            p.detail = r.detail.code();
            p.agent = r.agent;
            p.elapsed = now.saturating_sub(r.accepted_ns) as f64 * 1e-9;
            if let Some(pt) = r.point {
                p.point = pt;
            }
            if let Some(np) = r.new_position {
                p.new_position = [np.x, np.y, np.theta];
            }
            p.distance = self.distance(r);
        }
        self.send_progress(now, p);
    }

    /// Distance from the current step's target: O_E from its point, the base from its pose.
    pub(super) fn distance(&self, r: &Run) -> f64 {
        // Once done, the distance left by the last step.
        let Some(s) = r.steps.get(r.index.min(r.steps.len().saturating_sub(1))) else {
            return f64::NAN;
        };
        match (s.action, r.phase) {
            (_, Phase::BaseFirst { .. }) | (MissionAction::GoTo, _) => {
                let goal = match r.phase {
                    Phase::BaseFirst { .. } => r.new_position,
                    _ => Some(s.pose()),
                };
                match (goal, self.pose()) {
                    (Some(g), Some(p)) => (g.x - p.x).hypot(g.y - p.y),
                    _ => f64::NAN,
                }
            }
            (MissionAction::Reach | MissionAction::MoveGripper, _) => {
                match (r.point, self.gripper()) {
                    (Some(pt), Some(o)) => (o - Vector3::from(pt)).norm(),
                    _ => f64::NAN,
                }
            }
            _ => f64::NAN,
        }
    }

    pub(super) fn publish_status(&mut self, now: u64) {
        if now.saturating_sub(self.last_status_ns) < SA_STATUS_PERIOD_NS {
            return;
        }
        self.last_status_ns = now;
        self.status_seq += 1;
        let s = AgentStatus {
            header: Header::new(self.sender(), self.status_seq, now),
            cycles: self.steps,
            rejected: self.refused,
            mode: if self.run.is_some() {
                Mode::Target
            } else {
                Mode::Idle
            }
            .code(),
            ..AgentStatus::default()
        };
        let _ = services::publish(&self.status, s);
        if self.run.is_none() {
            // The mode (and how the last mission ended) for consoles that connect late.
            match self.last_final {
                Some(mut p) => {
                    p.control = self.mode.code();
                    self.progress_seq += 1;
                    p.header = Header::new(self.sender(), self.progress_seq, now);
                    let _ = services::publish(&self.progress, p);
                }
                None => self.publish_progress(now, MissionState::None),
            }
        }
    }
}
