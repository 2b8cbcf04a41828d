//! The frame layouts documented in docs/frames.md match the Rust types (size, alignment
//! and iceoryx2 type name), so other languages' bindings built from the doc open the same
//! services.

use iceoryx2::prelude::ZeroCopySend;
use rt_core::frames::*;
use std::mem::{align_of, size_of};

fn documented() -> Vec<(String, usize, String)> {
    // Lines of the form: "### BaseState — 160 bytes, align 8, type name `RobuterBaseState`"
    let doc = include_str!("../../docs/frames.md");
    doc.lines()
        .filter_map(|l| {
            let l = l.strip_prefix("### ")?;
            let (name, rest) = l.split_once(" — ")?;
            let size: usize = rest.split_whitespace().next()?.parse().ok()?;
            let tn = rest.split('`').nth(1)?.to_string();
            Some((name.trim().to_string(), size, tn))
        })
        .collect()
}

fn check<T: ZeroCopySend>(name: &str, docs: &[(String, usize, String)]) {
    let (_, size, tn) = docs
        .iter()
        .find(|(n, _, _)| n == name)
        .unwrap_or_else(|| panic!("{name} is not in docs/frames.md"));
    assert_eq!(*size, size_of::<T>(), "{name}: documented size");
    assert_eq!(align_of::<T>(), 8, "{name}: alignment");
    // SAFETY: type_name only returns the static string given in the derive attribute.
    assert_eq!(
        tn,
        unsafe { <T as ZeroCopySend>::type_name() },
        "{name}: type name"
    );
}

#[test]
fn documented_layouts_match() {
    let d = documented();
    check::<Header>("Header", &d);
    check::<BaseState>("BaseState", &d);
    check::<BaseCommand>("BaseCommand", &d);
    check::<ArmState>("ArmState", &d);
    check::<ArmCommand>("ArmCommand", &d);
    check::<LaserScan>("LaserScan", &d);
    check::<SonarRing>("SonarRing", &d);
    check::<AgentStatus>("AgentStatus", &d);
    check::<SimCanFrame>("SimCanFrame", &d);
    check::<PlantTruth>("PlantTruth", &d);
    check::<Request>("Request", &d);
    check::<Report>("Report", &d);
    check::<LinkStatus>("LinkStatus", &d);
    check::<TestImage>("TestImage", &d);
    check::<CameraFrame>("CameraFrame", &d);
    check::<LocatedPoint>("LocatedPoint", &d);
    check::<LocatedObjects>("LocatedObjects", &d);
    check::<MissionStep>("MissionStep", &d);
    check::<Mission>("Mission", &d);
    check::<MissionProgress>("MissionProgress", &d);
    check::<SaCommand>("SaCommand", &d);
    assert_eq!(d.len(), 21, "every documented frame is checked");
}
