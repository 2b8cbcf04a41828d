//! Helpers shared by the plant tests: a PC endpoint that sends commands with rolling
//! counters and keeps every frame the cards send, with its plant time.
#![allow(dead_code)]

use rt_core::can::loopback::{LoopbackBus, pair};
use rt_core::can::map::{self, ArmCard, ArmCmd, BaseCmd, Message};
use rt_core::can::{CanBus, CanFrame};
use rt_core::config::KnowledgeBase;
use sim_plant::{Plant, PlantOptions, World};

/// Queue capacity of the test buses.
pub const CAP: usize = 512;
/// One millisecond (ns).
pub const MS: u64 = 1_000_000;

/// A plant, its bus end and the PC's, and what the PC received.
pub struct Rig {
    pub plant: Plant,
    pub plant_bus: LoopbackBus<CAP>,
    pub pc: LoopbackBus<CAP>,
    pub rx: Vec<(u64, CanFrame)>,
    pub base_counter: u8,
    pub arm_counter: [u8; 2],
}

impl Rig {
    pub fn new(world: &World, seed: u64, options: PlantOptions) -> Self {
        let kb = KnowledgeBase::embedded();
        let (plant_bus, pc) = pair::<CAP>();
        Self {
            plant: Plant::with_options(&kb, world, seed, options),
            plant_bus,
            pc,
            rx: Vec::new(),
            base_counter: 0,
            arm_counter: [0; 2],
        }
    }

    pub fn open_floor() -> Self {
        Self::new(&World::open_floor(), 1, PlantOptions::noiseless())
    }

    pub fn send(&mut self, f: &CanFrame) {
        self.pc.send(f).expect("room on the test bus");
    }

    pub fn base(&mut self, right: f64, left: f64, enable: bool) {
        let f = BaseCmd {
            omega_right: right,
            omega_left: left,
            enable,
            counter: self.base_counter,
        }
        .encode()
        .unwrap();
        self.base_counter = map::next_counter(self.base_counter);
        self.send(&f);
    }

    pub fn arm(&mut self, card: ArmCard, q: [f64; 3], enable: bool, gripper: u8) {
        let k = usize::from(card == ArmCard::B);
        let f = ArmCmd {
            card,
            q,
            enable,
            gripper_cmd: gripper,
            counter: self.arm_counter[k],
        }
        .encode()
        .unwrap();
        self.arm_counter[k] = map::next_counter(self.arm_counter[k]);
        self.send(&f);
    }

    /// One plant step of `dt` ns; collects what the cards sent.
    pub fn step(&mut self, dt: u64) {
        self.plant.step(dt, &mut self.plant_bus);
        let t = self.plant.time_ns();
        while let Some(f) = self.pc.try_recv().unwrap() {
            self.rx.push((t, f.frame));
        }
    }

    /// Steps for `ms` milliseconds in 1 ms steps, calling `each` before every step.
    pub fn run_ms(&mut self, ms: u64, mut each: impl FnMut(&mut Self, u64)) {
        for _ in 0..ms {
            let t = self.plant.time_ns();
            each(self, t);
            self.step(MS);
        }
    }

    /// The decoded frames received so far with their times.
    pub fn messages(&self) -> Vec<(u64, Message)> {
        self.rx
            .iter()
            .map(|(t, f)| (*t, map::decode(f).expect("the cards send valid frames")))
            .collect()
    }
}
