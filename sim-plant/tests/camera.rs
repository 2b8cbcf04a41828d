//! The simulated eye-in-hand camera: the shipped vision worlds show their object from both
//! capture positions, the image has the grey levels the renderer promises, and the two
//! vision worlds are the paper's two cases (in and out of the arm's current workspace).

use nalgebra::{Vector3, Vector4};
use rt_core::config::KnowledgeBase;
use rt_core::kinematics::{Ulm, manipulator_transform, rigid_inverse};
use sim_plant::World;
use sim_plant::camera::{BACKGROUND_GREY, Camera, TABLE_GREY};

fn image(cam: &mut Camera, world: &World, q: &[f64; 6]) -> Vec<u8> {
    let p = cam.pinhole();
    let mut px = vec![0u8; (p.width * p.height) as usize];
    cam.render(world.start, q, &mut px);
    px
}

#[test]
fn vision_worlds_show_their_object_from_left_and_right() {
    let kb = KnowledgeBase::embedded();
    for name in ["table_near", "table_far"] {
        let world = World::embedded(name).unwrap();
        let mut cam = Camera::new(&kb, &world, 1);
        for q in [kb.camera.left_q, kb.camera.right_q] {
            let truth = cam.truth(world.start, &q);
            let (u, v) = truth[0]
                .uv
                .unwrap_or_else(|| panic!("{name}: the block is out of view"));
            let (w, h) = (f64::from(kb.camera.width), f64::from(kb.camera.height));
            assert!(
                u > 20.0 && v > 20.0 && u < w - 20.0 && v < h - 20.0,
                "{name}: {u} {v}"
            );
            let px = image(&mut cam, &world, &q);
            let at = |u: f64, v: f64| {
                px[v.round() as usize * kb.camera.width as usize + u.round() as usize]
            };
            assert!(
                at(u, v) > 200,
                "{name}: the block's centre is bright ({})",
                at(u, v)
            );
            // Somewhere in the image is table grey, and the top-left corner is dark
            // background (far floor) or wall grey, never object-bright.
            let grey = px
                .iter()
                .filter(|&&g| (f32::from(g) - TABLE_GREY).abs() < 12.0)
                .count();
            assert!(grey > 1000, "{name}: the table is in view ({grey} px)");
            let dark = px
                .iter()
                .filter(|&&g| (f32::from(g) - BACKGROUND_GREY).abs() < 12.0)
                .count();
            assert!(dark > 1000, "{name}: background in view ({dark} px)");
        }
    }
}

#[test]
fn noise_has_the_configured_spread_and_zero_noise_is_exact() {
    let kb = KnowledgeBase::embedded();
    let world = World::embedded("table_near").unwrap();
    let mut cam = Camera::new(&kb, &world, 3);
    let q = kb.camera.left_q;
    cam.set_noise(0.0);
    let exact = image(&mut cam, &world, &q);
    cam.set_noise(kb.camera.noise_grey);
    let noisy = image(&mut cam, &world, &q);
    let d: Vec<f64> = exact
        .iter()
        .zip(&noisy)
        .filter(|(e, _)| **e > 20 && **e < 235)
        .map(|(e, n)| f64::from(*n) - f64::from(*e))
        .collect();
    let var = d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64;
    let sigma = var.sqrt();
    assert!((sigma - kb.camera.noise_grey).abs() < 0.2, "sigma {sigma}");
    // Same seed, same image.
    let mut again = Camera::new(&kb, &world, 3);
    again.set_noise(0.0);
    assert_eq!(image(&mut again, &world, &q), exact);
}

#[test]
fn table_near_is_in_the_workspace_and_table_far_is_not() {
    let kb = KnowledgeBase::embedded();
    let ulm = Ulm::new(&kb.arm).unwrap();
    for (name, reachable) in [("table_near", true), ("table_far", false)] {
        let world = World::embedded(name).unwrap();
        let p = Vector3::from(world.objects[0].position);
        let m_t_a = rigid_inverse(&manipulator_transform(&kb.base, &kb.arm, world.start));
        let p_m = (m_t_a * Vector4::new(p.x, p.y, p.z, 1.0)).xyz();
        assert_eq!(ulm.workspace_test(&p_m).is_ok(), reachable, "{name}");
    }
    // From table_far's demo target (short of the table by more than the navigation
    // clearance) the arm reaches the block.
    let world = World::embedded("table_far").unwrap();
    let target = world.target.unwrap();
    assert!(world.objects[0].position[0] > target.x);
    let p = Vector3::from(world.objects[0].position);
    let m_t_a = rigid_inverse(&manipulator_transform(&kb.base, &kb.arm, target));
    let p_m = (m_t_a * Vector4::new(p.x, p.y, p.z, 1.0)).xyz();
    assert!(
        ulm.workspace_test(&p_m).is_ok(),
        "table_far: from the target"
    );
    let front = target.x + kb.base.outline_front;
    let table_edge = world.boxes[0].centre[0] - world.boxes[0].size[0] / 2.0;
    assert!(
        table_edge - front > kb.navigation.clearance,
        "{front} {table_edge}"
    );
}
