//! Golden traces: a fresh lockstep run of every shipped world gives, byte for byte, the
//! CAN trace committed in `harness/golden/`. A difference is a change of the controller's
//! or the plant's behaviour: review it, and re-record on purpose with
//! `cargo run -p harness -- golden --record`.

use harness::golden;
use sim_plant::World;

#[test]
fn every_shipped_world_reproduces_its_golden_trace() {
    let mut differ = Vec::new();
    for name in golden::worlds() {
        let world = World::resolve(name).expect("a shipped world");
        let path = golden::path(name);
        let golden = std::fs::read_to_string(&path).unwrap_or_else(|e| {
            panic!(
                "{}: {e} (record it with `harness golden --record`)",
                path.display()
            )
        });
        let fresh = golden::run(&world);
        assert!(
            fresh.lines().count() > 10_000,
            "{name}: a golden run puts traffic on the bus"
        );
        if let Some((line, g, f)) = golden::first_difference(&golden, &fresh) {
            differ.push(format!(
                "{name}, line {line}:\n  golden: {g}\n  fresh:  {f}"
            ));
        }
    }
    assert!(
        differ.is_empty(),
        "golden traces differ:\n{}",
        differ.join("\n")
    );
}
