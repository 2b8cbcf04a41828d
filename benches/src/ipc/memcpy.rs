//! The floor the camera cases are compared with: the plain copy of one image's 307,200
//! pixel bytes from one buffer to another, on the ping side's CPU, both buffers warm in
//! its caches. Each copy is timed alone and recorded like a one-way trip.

use super::Budget;
use super::frames::{CAMERA_PIXELS, paint};
use rt_core::cycle::now_ns;
use rt_core::stats::AtomicHistogram;
use std::hint::black_box;

/// Its name in the tables, the JSON (`baselines.<name>`) and the comparisons.
pub const MEMCPY_CAMERA: &str = "memcpy_camera";

/// Copies of an image measured: warm-up, then `budget.iterations` copies (at most
/// `budget.max_ns`), each recorded into `hist`. Returns the number recorded.
pub fn measure(budget: &Budget, hist: &AtomicHistogram) -> u64 {
    let mut src = vec![0u8; CAMERA_PIXELS];
    paint(&mut src[..], 1);
    let mut dst = vec![0u8; CAMERA_PIXELS];
    let start = now_ns();
    for _ in 0..budget.warmup {
        dst.copy_from_slice(black_box(&src));
        black_box(&mut dst);
        if now_ns() - start > budget.max_ns / 5 {
            break;
        }
    }
    let mut n = 0;
    let start = now_ns();
    for _ in 0..budget.iterations {
        let t0 = now_ns();
        // `black_box` on both sides: the copy cannot be hoisted out of the loop or dropped.
        dst.copy_from_slice(black_box(&src));
        black_box(&mut dst);
        let t1 = now_ns();
        hist.record(t1 - t0);
        n += 1;
        if t1 - start > budget.max_ns {
            break;
        }
    }
    assert_eq!(dst, src, "the copy was made");
    n
}
