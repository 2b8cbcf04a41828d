//! A CPU and memory load beside the measured loops, like `stress-ng --cpu N --vm N`: a
//! child process (the bench re-executed with `--load-worker`) with one thread per CPU that
//! sweeps a 64 MiB buffer (cache and memory bandwidth) and maps, touches and unmaps 8 MiB
//! blocks (page faults, TLB shoot-down interrupts), at normal (SCHED_OTHER) priority.

use std::process::{Child, Command, Stdio};

/// The hidden argument that turns the bench binary into the load worker.
pub const WORKER_ARG: &str = "--load-worker";

/// Bytes each thread sweeps.
const SWEEP_BYTES: usize = 64 << 20;
/// Bytes each thread maps, touches and unmaps per round.
const CHURN_BYTES: usize = 8 << 20;

/// The running load; dropping it stops the child.
pub struct Load {
    child: Child,
    threads: usize,
}

impl Load {
    /// Starts the load: one thread per CPU in a child process.
    pub fn start() -> std::io::Result<Load> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let exe = std::env::current_exe()?;
        let child = Command::new(exe)
            .arg(WORKER_ARG)
            .arg(threads.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()?;
        Ok(Load { child, threads })
    }

    /// What the load is, in words.
    pub fn describe(&self) -> String {
        format!(
            "{} threads (one per CPU, SCHED_OTHER), each sweeping {} MiB and mapping/touching/\
             unmapping {} MiB blocks",
            self.threads,
            SWEEP_BYTES >> 20,
            CHURN_BYTES >> 20
        )
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The worker's life (never returns): `threads` load threads until killed. The parent's
/// death kills it too.
pub fn worker_main(threads: usize) -> ! {
    // SAFETY: PR_SET_PDEATHSIG takes a signal number and touches no memory of ours.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
    }
    let handles: Vec<_> = (0..threads.max(1))
        .map(|i| std::thread::spawn(move || load_thread(i as u64)))
        .collect();
    for h in handles {
        let _ = h.join();
    }
    std::process::exit(0)
}

fn load_thread(seed: u64) {
    let mut sweep = vec![0u64; SWEEP_BYTES / 8];
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    loop {
        // Cache and memory bandwidth: a read-modify-write every cache line.
        for v in sweep.iter_mut().step_by(8) {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *v = v.wrapping_add(x);
        }
        // Page faults and unmaps (a fresh mapping each round: glibc mmaps blocks this big).
        let mut block = vec![0u8; CHURN_BYTES];
        for b in block.iter_mut().step_by(4096) {
            *b = x as u8;
        }
        std::hint::black_box(&block);
        drop(block);
        std::hint::black_box(&sweep);
    }
}
