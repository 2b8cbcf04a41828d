//! The plant's step, the lockstep tick's plant part, never allocates: checked with
//! `assert_no_alloc` (warning mode, debug builds) over a busy scripted second.

use assert_no_alloc::{AllocDisabler, assert_no_alloc, reset_violation_count, violation_count};
use rt_core::can::CanBus;
use rt_core::can::loopback::pair;
use rt_core::can::map::{ArmCard, ArmCmd, BaseCmd};
use rt_core::config::KnowledgeBase;
use sim_plant::{Plant, World};

#[global_allocator]
static ALLOCATOR: AllocDisabler = AllocDisabler;

#[test]
fn plant_step_does_not_allocate() {
    let kb = KnowledgeBase::embedded();
    let world = World::embedded("cluttered_room").unwrap();
    let mut plant = Plant::new(&kb, &world, 3);
    let (mut plant_bus, mut pc) = pair::<256>();
    // Frames encoded before the loop.
    let base = BaseCmd {
        omega_right: 2.0,
        omega_left: 1.5,
        enable: true,
        counter: 0,
    }
    .encode()
    .unwrap();
    let arm_a = ArmCmd {
        card: ArmCard::A,
        q: [0.5, 0.4, 1.0],
        enable: true,
        gripper_cmd: 0,
        counter: 0,
    }
    .encode()
    .unwrap();
    let arm_b = ArmCmd {
        card: ArmCard::B,
        q: [0.3, -0.2, 0.1],
        enable: true,
        gripper_cmd: 2,
        counter: 0,
    }
    .encode()
    .unwrap();
    reset_violation_count();
    assert_no_alloc(|| {
        for ms in 0..1000u64 {
            if ms % 5 == 0 {
                let _ = pc.send(&base);
            }
            if ms % 2 == 0 {
                let _ = pc.send(&arm_a);
                let _ = pc.send(&arm_b);
            }
            plant.step(1_000_000, &mut plant_bus);
            while let Ok(Some(_)) = pc.try_recv() {}
            let _ = plant.truth();
        }
    });
    assert_eq!(violation_count(), 0, "the plant step allocated");
    assert!(plant.stats().tx > 1500);
}
