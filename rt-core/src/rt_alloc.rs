//! The global allocator of the controller's binaries: [`RtAllocator`] keeps every thread in
//! realtime mode ([`enter_realtime`]) off the system heap, serving its small allocations
//! from a static, pre-faulted, lock-free pool.
//!
//! # Why
//!
//! The operative cycles themselves never allocate (`operative/tests/no_alloc.rs`), but the
//! deployed io does: in iceoryx2 0.10, `Publisher::loan_uninit` creates a 48-byte
//! `Rc<ChunkMutInnerSharedState>` for every sample it loans and frees it when the sample is
//! sent (`port/publisher.rs`, `port/details/chunk_mut_shared_state.rs`). Every state frame,
//! sonar belt and simulated CAN frame published in a cycle is one `malloc` and one `free`
//! on the RT thread. glibc serves them from its per-thread cache in steady state, but that
//! is glibc's policy, not a guarantee: a cache miss takes an arena lock or calls `brk`.
//!
//! # What "the RT path never allocates" means with it
//!
//! After [`enter_realtime`] (which [`run_cycle`](crate::cycle::run_cycle) calls right
//! before its first sleep), the thread never calls the system heap: every allocation of at
//! most [`MAX_SIZE`] bytes and alignment at most [`MAX_ALIGN`] a dependency makes comes
//! from the thread's own sub-pool, in O(1), without a lock or a system call, in memory
//! faulted in before the loop. Everything else (a larger or over-aligned allocation, an
//! exhausted pool, a free of system memory) still goes to [`System`], and is counted in
//! [`stats`] (`system_allocs_in_realtime`, `system_frees_in_realtime`) so a test can prove
//! it never happens (`operative/tests/no_alloc_iceoryx.rs`). Outside realtime mode the
//! allocator is exactly [`System`], plus one address-range check per free.
//!
//! # Pool layout
//!
//! One static region of [`SLOTS`] sub-pools (one per RT thread: a thread claims a free
//! slot at [`enter_realtime`] and gives it back at [`leave_realtime`]). A sub-pool holds
//! [`BLOCKS_PER_CLASS`] blocks of each size class in [`CLASS_SIZES`] (64, 128 and 256
//! bytes, all 64-byte aligned): 8 × 512 × 448 B = 1.75 MiB of `.bss`. Each class has a
//! Treiber stack of free blocks (an atomic head, the link in the free block's first word)
//! and a fresh-block index. Allocation pops from the smallest class that fits, then from
//! the larger ones, then takes a fresh block. A free of a pool block (found by its address)
//! pushes it back on its stack, from any thread.
//!
//! # Limits
//!
//! - Only allocations of threads in realtime mode are pooled, and only small ones: an RT
//!   loop that allocates a large buffer still reaches the system heap (counted, not
//!   prevented: an allocator must not panic).
//! - A sub-pool holds 512 blocks of each class; more live small allocations on one RT
//!   thread (a leak) fall back to the system heap, counted as `pool_exhausted`.
//! - At most [`SLOTS`] threads are in realtime mode at once; a further one runs without a
//!   sub-pool (all its allocations counted as system allocations).
//! - A thread that ends in realtime mode without dropping its [`RealtimeGuard`] (or calling
//!   [`leave_realtime`]) keeps its slot for ever.
//! - Pool memory is never returned to the OS; pages are faulted in at the first claim of a
//!   slot and stay resident as long as the process has `mlockall` (else the kernel may
//!   still swap them out).
//! - It only guards the heap: page faults, locks and system calls of dependencies are the
//!   job of `prepare_realtime` and the other no-lock tests. Notably iceoryx2 connects its
//!   ports to new peers inside send and receive, so on the RT thread, in the first cycle
//!   and whenever a peer joins: about 100 small allocations (from the pool; the largest
//!   measured is 182 B, and grows with the service names) and the peer's shared memory
//!   opened and mapped (system calls).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::{Cell, UnsafeCell};
use std::marker::PhantomData;
use std::ptr::{self, NonNull};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicUsize, Ordering};

/// Sub-pools, so threads that can be in realtime mode at the same time.
pub const SLOTS: usize = 8;
/// Block sizes of the size classes (bytes), smallest first.
pub const CLASS_SIZES: [usize; CLASSES] = [64, 128, 256];
/// Largest allocation served from the pool (bytes).
pub const MAX_SIZE: usize = 256;
/// Largest alignment served from the pool (bytes); every block is aligned to it.
pub const MAX_ALIGN: usize = 64;
/// Blocks of each size class in each sub-pool of the allocator's pool.
pub const BLOCKS_PER_CLASS: usize = 512;

const CLASSES: usize = 3;
/// Stride of the pre-fault: touching one byte in every 4 KiB faults every page in.
const PAGE: usize = 4096;
/// Thread state: not in realtime mode.
const OFF: u8 = u8::MAX;
/// Thread state: in realtime mode without a sub-pool (all slots taken).
const NO_SLOT: u8 = u8::MAX - 1;
const _: () = assert!(SLOTS <= 32 && SLOTS < NO_SLOT as usize);

/// One block of a size class: `S` bytes, aligned to [`MAX_ALIGN`].
#[repr(C, align(64))]
struct Block<const S: usize>([u8; S]);

/// The memory of one sub-pool: `N` blocks of each class, classes in [`CLASS_SIZES`] order.
#[repr(C)]
struct SubPoolMem<const N: usize> {
    c64: [Block<64>; N],
    c128: [Block<128>; N],
    c256: [Block<256>; N],
}

impl<const N: usize> SubPoolMem<N> {
    const BYTES: usize = size_of::<Self>();

    const fn new() -> Self {
        Self {
            c64: [const { Block([0; 64]) }; N],
            c128: [const { Block([0; 128]) }; N],
            c256: [const { Block([0; 256]) }; N],
        }
    }

    /// Offset of class `c`'s first block in the sub-pool.
    const fn class_offset(c: usize) -> usize {
        let mut off = 0;
        let mut k = 0;
        while k < c {
            off += CLASS_SIZES[k] * N;
            k += 1;
        }
        off
    }
}

/// The free lists and fresh-block indices of one sub-pool.
#[repr(C, align(64))]
struct SubPoolMeta {
    /// Top of each class's free stack: block index + 1, 0 when empty.
    heads: [AtomicUsize; CLASSES],
    /// Blocks of each class at this index and above were never handed out. Written only by
    /// the sub-pool's owner.
    fresh: [AtomicUsize; CLASSES],
    /// The never-handed-out blocks have been touched once.
    prefaulted: AtomicBool,
}

impl SubPoolMeta {
    const fn new() -> Self {
        Self {
            heads: [const { AtomicUsize::new(0) }; CLASSES],
            fresh: [const { AtomicUsize::new(0) }; CLASSES],
            prefaulted: AtomicBool::new(false),
        }
    }
}

/// A fixed pool of [`SLOTS`] sub-pools of `N` blocks per size class, with lock-free free
/// lists. [`RtAllocator`] uses one static instance; this type is public so the pool logic
/// can be used (and tested) without being the global allocator.
///
/// Each sub-pool has a single allocating thread at a time (its owner), which makes its
/// Treiber stacks ABA-free; frees may come from any thread. The whole pool is one value
/// (`N × 448 × SLOTS` bytes): build it in a `static`, or in a `Box` for small `N`.
pub struct RtPool<const N: usize> {
    mem: UnsafeCell<[SubPoolMem<N>; SLOTS]>,
    meta: [SubPoolMeta; SLOTS],
}

// SAFETY: the pool memory is only reached through raw pointers handed out by `alloc_from`
// (the caller owns the block until it frees it) and through the free-list links, which are
// only accessed atomically. The metadata is atomics.
unsafe impl<const N: usize> Sync for RtPool<N> {}

impl<const N: usize> Default for RtPool<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> RtPool<N> {
    const BYTES: usize = SLOTS * SubPoolMem::<N>::BYTES;

    /// An empty pool, all blocks fresh. Zero-initialised, so a `static` lands in `.bss`.
    pub const fn new() -> Self {
        Self {
            mem: UnsafeCell::new([const { SubPoolMem::new() }; SLOTS]),
            meta: [const { SubPoolMeta::new() }; SLOTS],
        }
    }

    fn base(&self) -> *mut u8 {
        self.mem.get().cast()
    }

    /// True when `p` points into the pool's memory.
    #[inline]
    pub fn contains(&self, p: *const u8) -> bool {
        (p as usize).wrapping_sub(self.base() as usize) < Self::BYTES
    }

    /// The smallest class a block of `layout` fits in.
    #[inline]
    fn class_for(layout: Layout) -> Option<usize> {
        if layout.align() > MAX_ALIGN {
            return None;
        }
        CLASS_SIZES.iter().position(|&s| layout.size() <= s)
    }

    /// Block `index` of class `class` of sub-pool `sub` (all in range).
    #[inline]
    fn block(&self, sub: usize, class: usize, index: usize) -> *mut u8 {
        let off = sub * SubPoolMem::<N>::BYTES
            + SubPoolMem::<N>::class_offset(class)
            + index * CLASS_SIZES[class];
        debug_assert!(off < Self::BYTES);
        // SAFETY: `off` is inside the pool's memory (sub < SLOTS, class < CLASSES,
        // index < N), so the pointer stays in the same allocation.
        unsafe { self.base().add(off) }
    }

    /// Sub-pool, class and index of the pool block at `p`, if `p` is in the pool.
    #[inline]
    fn locate(&self, p: *const u8) -> Option<(usize, usize, usize)> {
        let off = (p as usize).wrapping_sub(self.base() as usize);
        if off >= Self::BYTES {
            return None;
        }
        let sub = off / SubPoolMem::<N>::BYTES;
        let rem = off % SubPoolMem::<N>::BYTES;
        let mut class = CLASSES - 1;
        while rem < SubPoolMem::<N>::class_offset(class) {
            class -= 1;
        }
        let index = (rem - SubPoolMem::<N>::class_offset(class)) / CLASS_SIZES[class];
        debug_assert_eq!(
            rem - SubPoolMem::<N>::class_offset(class),
            index * CLASS_SIZES[class],
            "pointer into the middle of a pool block"
        );
        Some((sub, class, index))
    }

    /// Usable size of the pool block at `p` (its class size), or `None` outside the pool.
    #[inline]
    pub fn block_size(&self, p: *const u8) -> Option<usize> {
        self.locate(p).map(|(_, class, _)| CLASS_SIZES[class])
    }

    /// The free-list link stored in the first word of block `p`.
    ///
    /// # Safety
    /// `p` is a pool block that no caller owns (free, or being freed by its owner).
    #[inline]
    unsafe fn link<'a>(p: *mut u8) -> &'a AtomicUsize {
        // SAFETY: blocks are 64-byte aligned and at least 64 bytes, so the first word is a
        // valid, aligned `usize`; per the contract nobody accesses the block non-atomically
        // while it is on a free list, and the free of its last owner happens-before any
        // link access through the release/acquire pair on the list head.
        unsafe { AtomicUsize::from_ptr(p.cast()) }
    }

    /// A block of sub-pool `sub` for `layout`, from the smallest class that fits with a free
    /// or fresh block; `None` when `layout` is too large or over-aligned, `sub` is out of
    /// range, or the sub-pool is exhausted. O(1): at most one pop per class (retried only
    /// while other threads push onto the same list).
    ///
    /// # Safety
    /// No other thread calls `alloc_from` or `prefault` with the same `sub` on this pool at
    /// the same time (the sub-pool has a single popper).
    pub unsafe fn alloc_from(&self, sub: usize, layout: Layout) -> Option<NonNull<u8>> {
        let first = Self::class_for(layout)?;
        let meta = self.meta.get(sub)?;
        for class in first..CLASSES {
            let head = &meta.heads[class];
            let mut h = head.load(Ordering::Acquire);
            while h != 0 {
                let p = self.block(sub, class, h - 1);
                // SAFETY: block `h - 1` is on the free list, owned by nobody.
                let next = unsafe { Self::link(p) }.load(Ordering::Relaxed);
                // ABA cannot happen: only this thread pops from this list (the contract),
                // so a block seen at the top stays on the list until this thread pops it,
                // and cannot be pushed again meanwhile (it is not allocated). The head
                // equals `h` again only if no push happened, so `next` is still its
                // successor. A failed exchange means a push: retry with the new head.
                match head.compare_exchange_weak(h, next, Ordering::Acquire, Ordering::Acquire) {
                    // SAFETY: `p` is in the pool, so not null.
                    Ok(_) => return Some(unsafe { NonNull::new_unchecked(p) }),
                    Err(now) => h = now,
                }
            }
            let fresh = &meta.fresh[class];
            let f = fresh.load(Ordering::Relaxed);
            if f < N {
                fresh.store(f + 1, Ordering::Relaxed);
                // SAFETY: `p` is in the pool, so not null.
                return Some(unsafe { NonNull::new_unchecked(self.block(sub, class, f)) });
            }
        }
        None
    }

    /// Returns the pool block at `p` to its free list (from any thread) and says which
    /// sub-pool it belongs to; `None`, doing nothing, when `p` is not in the pool.
    ///
    /// # Safety
    /// If `p` is in the pool, it was returned by [`alloc_from`](Self::alloc_from) of this
    /// pool and not freed since, and the caller does not use it afterwards.
    pub unsafe fn free(&self, p: *mut u8) -> Option<usize> {
        let (sub, class, index) = self.locate(p)?;
        let head = &self.meta[sub].heads[class];
        // SAFETY: the caller gives the block up (the contract): nobody else touches it.
        let link = unsafe { Self::link(p) };
        let mut h = head.load(Ordering::Relaxed);
        loop {
            link.store(h, Ordering::Relaxed);
            // Release: the link and the caller's last writes to the block happen-before
            // the pop that hands it out again.
            match head.compare_exchange_weak(h, index + 1, Ordering::Release, Ordering::Relaxed) {
                Ok(_) => return Some(sub),
                Err(now) => h = now,
            }
        }
    }

    /// Touches every page of sub-pool `sub`'s never-handed-out blocks, once, so that they
    /// are resident before an RT loop takes them (no page fault on the first allocation).
    ///
    /// # Safety
    /// As for [`alloc_from`](Self::alloc_from): no other thread allocates from `sub`
    /// meanwhile.
    pub unsafe fn prefault(&self, sub: usize) {
        let Some(meta) = self.meta.get(sub) else {
            return;
        };
        if meta.prefaulted.load(Ordering::Relaxed) {
            return;
        }
        for (class, size) in CLASS_SIZES.iter().enumerate() {
            let f = meta.fresh[class].load(Ordering::Relaxed);
            if f >= N {
                continue;
            }
            let start = self.block(sub, class, f);
            let len = (N - f) * size;
            let mut off = 0;
            while off < len {
                // SAFETY: blocks at `fresh` and above were never handed out, and only this
                // thread (the sub-pool's single allocator) could hand them out, so nothing
                // else accesses them; `start + off` is inside them.
                unsafe { ptr::write_volatile(start.add(off), 0) };
                off += PAGE;
            }
            // SAFETY: as above; the last byte of the class's fresh blocks.
            unsafe { ptr::write_volatile(start.add(len - 1), 0) };
        }
        meta.prefaulted.store(true, Ordering::Relaxed);
    }
}

/// The pool of [`RtAllocator`], shared by all instances (they are handles to it).
static POOL: RtPool<BLOCKS_PER_CLASS> = RtPool::new();

/// Slots taken, one bit each.
static CLAIMED: AtomicU32 = AtomicU32::new(0);

thread_local! {
    /// This thread's realtime state: [`OFF`], [`NO_SLOT`] or its slot. Const-initialised
    /// and without destructor, so reading it is a plain TLS access: no lazy
    /// initialisation, no allocation, no recursion into the allocator, valid even while
    /// the thread's other TLS destructors run.
    static STATE: Cell<u8> = const { Cell::new(OFF) };
}

#[inline]
fn state() -> u8 {
    STATE.try_with(Cell::get).unwrap_or(OFF)
}

#[inline]
fn set_state(s: u8) {
    let _ = STATE.try_with(|c| c.set(s));
}

/// Per-slot counters, on their own cache line: `allocs` is written by the slot's owner,
/// `frees` by whoever frees one of its blocks.
#[repr(C, align(64))]
struct SlotCounters {
    allocs: AtomicU64,
    frees: AtomicU64,
}

static COUNTERS: [SlotCounters; SLOTS] = [const {
    SlotCounters {
        allocs: AtomicU64::new(0),
        frees: AtomicU64::new(0),
    }
}; SLOTS];
static SYSTEM_ALLOCS_RT: AtomicU64 = AtomicU64::new(0);
static SYSTEM_FREES_RT: AtomicU64 = AtomicU64::new(0);
static EXHAUSTED: AtomicU64 = AtomicU64::new(0);

/// What [`RtAllocator`] did since the process started, over all threads. Counters are read
/// one by one, so a snapshot taken while other threads allocate may be slightly skewed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtAllocStats {
    /// Allocations served from the pool (realtime mode only).
    pub pool_allocs: u64,
    /// Pool blocks freed (by any thread, in any mode).
    pub pool_frees: u64,
    /// Allocations of threads in realtime mode that went to the system heap: too large,
    /// over-aligned, pool exhausted or no sub-pool. Zero is the goal.
    pub system_allocs_in_realtime: u64,
    /// Frees of system memory by threads in realtime mode. Zero is the goal.
    pub system_frees_in_realtime: u64,
    /// Of `system_allocs_in_realtime`, those that would have fitted a block but found the
    /// thread's sub-pool exhausted (or the thread without a sub-pool).
    pub pool_exhausted: u64,
}

impl RtAllocStats {
    /// Pool blocks allocated and not yet freed.
    pub fn pool_in_use(&self) -> u64 {
        self.pool_allocs.saturating_sub(self.pool_frees)
    }

    /// What happened between `earlier` and `self`.
    pub fn since(&self, earlier: &RtAllocStats) -> RtAllocStats {
        RtAllocStats {
            pool_allocs: self.pool_allocs.wrapping_sub(earlier.pool_allocs),
            pool_frees: self.pool_frees.wrapping_sub(earlier.pool_frees),
            system_allocs_in_realtime: self
                .system_allocs_in_realtime
                .wrapping_sub(earlier.system_allocs_in_realtime),
            system_frees_in_realtime: self
                .system_frees_in_realtime
                .wrapping_sub(earlier.system_frees_in_realtime),
            pool_exhausted: self.pool_exhausted.wrapping_sub(earlier.pool_exhausted),
        }
    }
}

/// The counters of [`RtAllocator`] (all instances, all threads). Does not allocate.
pub fn stats() -> RtAllocStats {
    let (mut pool_allocs, mut pool_frees) = (0, 0);
    for c in &COUNTERS {
        pool_allocs += c.allocs.load(Ordering::Relaxed);
        pool_frees += c.frees.load(Ordering::Relaxed);
    }
    RtAllocStats {
        pool_allocs,
        pool_frees,
        system_allocs_in_realtime: SYSTEM_ALLOCS_RT.load(Ordering::Relaxed),
        system_frees_in_realtime: SYSTEM_FREES_RT.load(Ordering::Relaxed),
        pool_exhausted: EXHAUSTED.load(Ordering::Relaxed),
    }
}

/// Takes the lowest free slot.
fn claim_slot() -> Option<usize> {
    let mut cur = CLAIMED.load(Ordering::Relaxed);
    loop {
        let free = !cur & ((1u32 << SLOTS) - 1);
        if free == 0 {
            return None;
        }
        let slot = free.trailing_zeros();
        // Acquire: the previous owner's pops happen-before ours.
        match CLAIMED.compare_exchange_weak(
            cur,
            cur | (1 << slot),
            Ordering::Acquire,
            Ordering::Relaxed,
        ) {
            Ok(_) => return Some(slot as usize),
            Err(now) => cur = now,
        }
    }
}

/// Puts the calling thread in realtime mode: from now on its small allocations come from
/// its own sub-pool (when [`RtAllocator`] is the global allocator) and its system-heap
/// calls are counted. Claims a slot and pre-faults its sub-pool; does not allocate. Call
/// it after the thread's set-up, right before its loop. Realtime mode ends when the guard
/// is dropped (or at [`leave_realtime`]); entering again while in it changes nothing (the
/// inner guard does nothing when dropped).
pub fn enter_realtime() -> RealtimeGuard {
    let entered = state() == OFF;
    if entered {
        let s = match claim_slot() {
            Some(slot) => {
                // SAFETY: the slot was just claimed by this thread, which is not in
                // realtime mode yet, so no thread allocates from its sub-pool.
                unsafe { POOL.prefault(slot) };
                slot as u8
            }
            None => NO_SLOT,
        };
        set_state(s);
    }
    RealtimeGuard {
        entered,
        _thread: PhantomData,
    }
}

/// Ends realtime mode on the calling thread and gives its slot back; does nothing when the
/// thread is not in realtime mode. Prefer dropping the [`RealtimeGuard`].
pub fn leave_realtime() {
    let s = state();
    if s == OFF {
        return;
    }
    set_state(OFF);
    if usize::from(s) < SLOTS {
        // Release: this thread's pops happen-before the next owner's.
        CLAIMED.fetch_and(!(1u32 << s), Ordering::Release);
    }
}

/// True when the calling thread is in realtime mode.
#[inline]
pub fn in_realtime() -> bool {
    state() != OFF
}

/// The slot (sub-pool) of the calling thread, when it is in realtime mode and got one.
#[inline]
pub fn realtime_slot() -> Option<usize> {
    let s = usize::from(state());
    (s < SLOTS).then_some(s)
}

/// Realtime mode of the calling thread, from [`enter_realtime`] until dropped. Not `Send`:
/// it belongs to the thread that entered.
#[must_use = "realtime mode ends when the guard is dropped"]
#[derive(Debug)]
pub struct RealtimeGuard {
    entered: bool,
    _thread: PhantomData<*const ()>,
}

impl RealtimeGuard {
    /// The slot of the thread (see [`realtime_slot`]).
    pub fn slot(&self) -> Option<usize> {
        realtime_slot()
    }
}

impl Drop for RealtimeGuard {
    fn drop(&mut self) {
        if self.entered {
            leave_realtime();
        }
    }
}

/// The global allocator of the controller's binaries: [`System`], except that threads in
/// realtime mode get their small allocations from the static pool (see the module doc).
/// All instances share one pool and one set of counters ([`stats`]).
///
/// ```
/// #[global_allocator]
/// static ALLOC: rt_core::rt_alloc::RtAllocator = rt_core::rt_alloc::RtAllocator::new();
///
/// fn main() {
///     let _rt = rt_core::rt_alloc::enter_realtime();
///     let b = Box::new(7u64); // from the pool
///     assert!(ALLOC.owns((&raw const *b).cast()));
/// }
/// ```
#[derive(Debug, Default, Clone, Copy)]
pub struct RtAllocator {
    _private: (),
}

impl RtAllocator {
    /// A handle to the allocator (const, for a `#[global_allocator]` static).
    pub const fn new() -> Self {
        Self { _private: () }
    }

    /// True when `p` points into the pool (it was served by the pool).
    #[inline]
    pub fn owns(&self, p: *const u8) -> bool {
        POOL.contains(p)
    }

    /// The counters (same as [`stats`]).
    pub fn stats(&self) -> RtAllocStats {
        stats()
    }

    /// An allocation on a thread in realtime mode (state `s`): from the pool when it fits,
    /// else from the system heap, counted.
    #[inline]
    fn alloc_realtime(&self, s: u8, layout: Layout) -> *mut u8 {
        let slot = usize::from(s);
        if layout.size() <= MAX_SIZE && layout.align() <= MAX_ALIGN {
            if slot < SLOTS {
                // SAFETY: this thread claimed `slot` (its state says so) and slots are
                // exclusive, so it is the only thread allocating from that sub-pool.
                if let Some(p) = unsafe { POOL.alloc_from(slot, layout) } {
                    COUNTERS[slot].allocs.fetch_add(1, Ordering::Relaxed);
                    return p.as_ptr();
                }
            }
            EXHAUSTED.fetch_add(1, Ordering::Relaxed);
        }
        SYSTEM_ALLOCS_RT.fetch_add(1, Ordering::Relaxed);
        ptr::null_mut()
    }
}

// SAFETY: pool blocks are distinct, at least `layout.size()` bytes and aligned to
// `MAX_ALIGN >= layout.align()`, handed to one owner at a time; everything else is
// `System`'s. `dealloc` tells them apart by address, so every pointer goes back where it
// came from. No path panics.
unsafe impl GlobalAlloc for RtAllocator {
    #[inline]
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let s = state();
        if s != OFF {
            let p = self.alloc_realtime(s, layout);
            if !p.is_null() {
                return p;
            }
        }
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }

    #[inline]
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let s = state();
        if s != OFF {
            let p = self.alloc_realtime(s, layout);
            if !p.is_null() {
                // SAFETY: `p` is a fresh pool block of at least `layout.size()` bytes.
                unsafe { ptr::write_bytes(p, 0, layout.size()) };
                return p;
            }
        }
        // SAFETY: same contract as ours.
        unsafe { System.alloc_zeroed(layout) }
    }

    #[inline]
    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        // SAFETY: `p` was allocated by this allocator and is given up (our contract); if it
        // is in the pool, it was served by `alloc_from`.
        if let Some(sub) = unsafe { POOL.free(p) } {
            COUNTERS[sub].frees.fetch_add(1, Ordering::Relaxed);
            return;
        }
        if state() != OFF {
            SYSTEM_FREES_RT.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: not a pool block, so `System` allocated it with `layout`.
        unsafe { System.dealloc(p, layout) }
    }

    #[inline]
    unsafe fn realloc(&self, p: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        match POOL.block_size(p) {
            // A pool block that still fits (alignment is unchanged by realloc).
            Some(cap) if new_size <= cap => return p,
            Some(_) => {}
            // SAFETY: a system block outside realtime mode: same contract as ours.
            None if state() == OFF => return unsafe { System.realloc(p, layout, new_size) },
            None => {}
        }
        // Move: allocate, copy, free; each step counted as usual.
        let Ok(new_layout) = Layout::from_size_align(new_size, layout.align()) else {
            return ptr::null_mut();
        };
        // SAFETY: `new_layout` has a non-zero size (our contract).
        let q = unsafe { self.alloc(new_layout) };
        if !q.is_null() {
            // SAFETY: `p` holds `layout.size()` bytes, `q` `new_size`; distinct blocks.
            unsafe { ptr::copy_nonoverlapping(p, q, layout.size().min(new_size)) };
            // SAFETY: `p` was allocated with `layout` and is not used again.
            unsafe { self.dealloc(p, layout) };
        }
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;
    use std::sync::mpsc;
    use std::thread;
    use std::time::{Duration, Instant};

    /// A small pool: 4 blocks per class per sub-pool (14 KiB).
    type Small = RtPool<4>;

    fn layout(size: usize, align: usize) -> Layout {
        Layout::from_size_align(size, align).unwrap()
    }

    /// Allocates from sub-pool 0 of a pool only this test allocates from.
    fn alloc0<const N: usize>(pool: &RtPool<N>, l: Layout) -> Option<NonNull<u8>> {
        // SAFETY: each test's pool is its own and only the test thread allocates from it.
        unsafe { pool.alloc_from(0, l) }
    }

    fn free<const N: usize>(pool: &RtPool<N>, p: NonNull<u8>) -> Option<usize> {
        // SAFETY: `p` came from `alloc0` of this pool and is not used again.
        unsafe { pool.free(p.as_ptr()) }
    }

    #[test]
    fn alloc_free_cycles_reuse_the_same_blocks() {
        let pool = Box::new(Small::new());
        let l = layout(48, 8);
        let first = alloc0(&pool, l).unwrap();
        assert!(pool.contains(first.as_ptr()));
        assert_eq!(pool.block_size(first.as_ptr()), Some(64));
        assert_eq!(free(&pool, first), Some(0));
        for i in 0..10_000u32 {
            let a = alloc0(&pool, l).unwrap();
            let b = alloc0(&pool, l).unwrap();
            assert_ne!(a, b);
            // SAFETY: both blocks are ours and at least 48 bytes.
            unsafe {
                a.as_ptr().write_bytes(i as u8, 48);
                b.as_ptr().write_bytes(!(i as u8), 48);
                assert_eq!(*a.as_ptr().add(47), i as u8);
            }
            free(&pool, b);
            free(&pool, a);
        }
        // LIFO: the block freed last comes back first, and only 2 blocks were ever used.
        assert_eq!(alloc0(&pool, l), Some(first));
        assert_eq!(pool.meta[0].fresh[0].load(Ordering::Relaxed), 2);
    }

    #[test]
    fn blocks_are_aligned_sized_and_disjoint() {
        let pool = Box::new(RtPool::<16>::new());
        let mut held = Vec::new();
        for (size, align) in [
            (1, 1),
            (7, 4),
            (64, 64),
            (65, 8),
            (100, 32),
            (128, 64),
            (129, 1),
        ]
        .into_iter()
        .chain([(200, 16), (256, 64), (3, 2)])
        {
            let p = alloc0(&pool, layout(size, align)).unwrap();
            assert_eq!(p.as_ptr() as usize % MAX_ALIGN, 0, "{size}/{align}");
            let cap = pool.block_size(p.as_ptr()).unwrap();
            assert!(
                cap >= size
                    && cap == CLASS_SIZES[RtPool::<16>::class_for(layout(size, align)).unwrap()]
            );
            held.push((p, size));
        }
        for (k, &(p, size)) in held.iter().enumerate() {
            // SAFETY: each block is ours and holds `size` bytes.
            unsafe { p.as_ptr().write_bytes(k as u8, size) };
        }
        for (k, &(p, size)) in held.iter().enumerate() {
            // SAFETY: as above.
            let bytes = unsafe { std::slice::from_raw_parts(p.as_ptr(), size) };
            assert!(bytes.iter().all(|&b| b == k as u8), "block {k} overwritten");
        }
        for (p, _) in held {
            assert_eq!(free(&pool, p), Some(0));
        }
        // Too large or over-aligned: not for the pool.
        assert_eq!(alloc0(&pool, layout(MAX_SIZE + 1, 8)), None);
        assert_eq!(alloc0(&pool, layout(16, 128)), None);
        // Outside the pool: not freed.
        let x = 5u64;
        // SAFETY: `x` is not in the pool, so `free` only checks its address.
        assert_eq!(unsafe { pool.free((&raw const x).cast_mut().cast()) }, None);
    }

    #[test]
    fn sub_pools_are_separate_and_located_by_address() {
        let pool = Box::new(Small::new());
        for sub in 0..SLOTS {
            for class in 0..CLASSES {
                for index in 0..4 {
                    let p = pool.block(sub, class, index);
                    assert_eq!(pool.locate(p), Some((sub, class, index)));
                }
            }
        }
        // SAFETY: only this thread allocates from this pool.
        let p = unsafe { pool.alloc_from(SLOTS - 1, layout(8, 8)) }.unwrap();
        assert_eq!(free(&pool, p), Some(SLOTS - 1));
        // SAFETY: as above.
        assert_eq!(unsafe { pool.alloc_from(SLOTS, layout(8, 8)) }, None);
    }

    #[test]
    fn exhaustion_spills_to_larger_classes_then_fails_until_a_free() {
        let pool = Box::new(Small::new());
        let l = layout(16, 8);
        // SAFETY: only this thread allocates from this pool.
        unsafe { pool.prefault(0) };
        let held: Vec<_> = (0..3 * 4).map(|_| alloc0(&pool, l).unwrap()).collect();
        let sizes: Vec<_> = held
            .iter()
            .map(|p| pool.block_size(p.as_ptr()).unwrap())
            .collect();
        assert_eq!(sizes, [[64; 4], [128; 4], [256; 4]].concat());
        assert_eq!(
            held.iter()
                .map(|p| p.as_ptr())
                .collect::<HashSet<_>>()
                .len(),
            12
        );
        assert_eq!(alloc0(&pool, l), None);
        assert_eq!(alloc0(&pool, layout(200, 8)), None);
        free(&pool, held[9]);
        assert_eq!(alloc0(&pool, l), Some(held[9]));
        assert_eq!(alloc0(&pool, l), None);
        // Sub-pool 1 is untouched.
        // SAFETY: only this thread allocates from this pool.
        assert!(unsafe { pool.alloc_from(1, l) }.is_some());
    }

    #[test]
    fn frees_from_other_threads_return_blocks() {
        const ROUNDS: usize = 20_000;
        const FREERS: usize = 3;
        let pool = Box::new(Small::new());
        let l = layout(40, 8);
        let (back_tx, back_rx) = mpsc::channel::<()>();
        thread::scope(|s| {
            let mut to_freers = Vec::new();
            for _ in 0..FREERS {
                let (tx, rx) = mpsc::channel::<(usize, u64)>();
                to_freers.push(tx);
                let pool = &*pool;
                let back = back_tx.clone();
                s.spawn(move || {
                    for (addr, tag) in rx {
                        let p = addr as *mut u8;
                        // SAFETY: the owner gave this block to us with `tag` written in it.
                        let seen = unsafe { p.cast::<u64>().add(1).read() };
                        assert_eq!(seen, tag, "block handed out twice");
                        // SAFETY: the block is ours to free.
                        assert_eq!(unsafe { pool.free(p) }, Some(0));
                        back.send(()).unwrap();
                    }
                });
            }
            drop(back_tx);
            let mut outstanding = 0;
            let t0 = Instant::now();
            for round in 0..ROUNDS {
                let p = loop {
                    match alloc0(&pool, l) {
                        Some(p) => break p,
                        None => {
                            // Exhausted: wait for a freer to return one.
                            back_rx
                                .recv_timeout(Duration::from_secs(30))
                                .expect("no block back");
                            outstanding -= 1;
                        }
                    }
                };
                while back_rx.try_recv().is_ok() {
                    outstanding -= 1;
                }
                let tag = round as u64 * 31 + 7;
                // SAFETY: the block is ours and holds 40 bytes.
                unsafe { p.as_ptr().cast::<u64>().add(1).write(tag) };
                outstanding += 1;
                to_freers[round % FREERS]
                    .send((p.as_ptr() as usize, tag))
                    .unwrap();
                assert!(t0.elapsed() < Duration::from_secs(60), "hung");
            }
            drop(to_freers);
            while outstanding > 0 {
                back_rx
                    .recv_timeout(Duration::from_secs(30))
                    .expect("no block back");
                outstanding -= 1;
            }
        });
        // Everything came back: the whole sub-pool can be allocated again.
        let all: HashSet<_> = (0..12)
            .map(|_| alloc0(&pool, l).unwrap().as_ptr())
            .collect();
        assert_eq!(all.len(), 12);
        assert_eq!(alloc0(&pool, l), None);
    }

    /// Enters realtime mode with a slot, waiting for one if other tests hold them all.
    fn enter_with_slot() -> RealtimeGuard {
        let t0 = Instant::now();
        loop {
            let g = enter_realtime();
            if g.slot().is_some() {
                return g;
            }
            drop(g);
            assert!(t0.elapsed() < Duration::from_secs(30), "no free slot");
            thread::sleep(Duration::from_millis(1));
        }
    }

    #[test]
    fn realtime_mode_nests_and_gives_the_slot_back() {
        assert!(!in_realtime());
        let outer = enter_with_slot();
        let slot = outer.slot();
        assert!(in_realtime());
        let inner = enter_realtime();
        assert_eq!(inner.slot(), slot);
        drop(inner);
        assert!(in_realtime(), "the inner guard ended realtime mode");
        drop(outer);
        assert!(!in_realtime());
        assert_eq!(realtime_slot(), None);
        // The slot is free again.
        assert_eq!(CLAIMED.load(Ordering::Relaxed) & (1 << slot.unwrap()), 0);
        leave_realtime(); // harmless when not in realtime mode
        let g = enter_with_slot();
        leave_realtime();
        assert!(!in_realtime());
        drop(g); // already left: nothing happens
        assert!(!in_realtime());
    }

    /// The only test that calls [`RtAllocator`] (the counters are process-wide; the other
    /// tests of this binary may enter realtime mode but allocate through the test
    /// allocator), by hand, on the shared pool.
    #[test]
    fn allocator_serves_realtime_threads_from_the_pool_and_counts_the_rest() {
        let a = RtAllocator::new();
        // SAFETY: `l` has a non-zero size.
        let alloc = |l: Layout| unsafe { a.alloc(l) };
        // SAFETY: `l` has a non-zero size.
        let alloc_zeroed = |l: Layout| unsafe { a.alloc_zeroed(l) };
        let small = layout(48, 8);
        let s0 = stats();

        // Outside realtime mode: the system heap, not counted.
        let p = alloc(small);
        assert!(!p.is_null() && !a.owns(p));
        // SAFETY: allocated above with `small`, freed once.
        unsafe { a.dealloc(p, small) };
        assert_eq!(stats(), s0);

        let g = enter_with_slot();
        // Small: the pool.
        let p = alloc(small);
        assert!(a.owns(p));
        let z = alloc_zeroed(layout(100, 4));
        assert!(a.owns(z));
        // SAFETY: `z` holds 100 initialised (zeroed) bytes.
        assert!(
            unsafe { std::slice::from_raw_parts(z, 100) }
                .iter()
                .all(|&b| b == 0)
        );
        // SAFETY: allocated above with `layout(100, 4)`, freed once.
        unsafe { a.dealloc(z, layout(100, 4)) };
        // Realloc within the block stays in place.
        // SAFETY: `p` was allocated with `small`; 64 is non-zero.
        assert_eq!(unsafe { a.realloc(p, small, 64) }, p);
        let s = stats().since(&s0);
        assert_eq!(
            (s.pool_allocs, s.pool_frees, s.system_allocs_in_realtime),
            (2, 1, 0)
        );
        // Realloc beyond the pool: moved to the system heap, counted, old block freed.
        // SAFETY: `p` holds 64 bytes.
        unsafe { p.write(42) };
        // SAFETY: `p` is now of layout (64, 8); `p` is not used after.
        let q = unsafe { a.realloc(p, layout(64, 8), 1000) };
        assert!(!q.is_null() && !a.owns(q));
        // SAFETY: the first byte was copied.
        assert_eq!(unsafe { q.read() }, 42);
        let s = stats().since(&s0);
        assert_eq!(
            (s.pool_frees, s.system_allocs_in_realtime, s.pool_exhausted),
            (2, 1, 0)
        );
        // SAFETY: `q` has layout (1000, 8), freed once.
        unsafe { a.dealloc(q, layout(1000, 8)) };
        assert_eq!(stats().since(&s0).system_frees_in_realtime, 1);
        // Over-aligned: the system heap.
        let o = alloc(layout(32, 128));
        assert!(!o.is_null() && !a.owns(o) && (o as usize).is_multiple_of(128));
        // SAFETY: allocated above with this layout, freed once.
        unsafe { a.dealloc(o, layout(32, 128)) };

        // Exhaustion: every block of the sub-pool, then one more.
        let before = stats();
        let held: Vec<_> = (0..CLASSES * BLOCKS_PER_CLASS)
            .map(|_| alloc(small))
            .collect();
        assert!(
            held.iter().all(|&p| a.owns(p)),
            "sub-pool smaller than expected"
        );
        let extra = alloc(small);
        assert!(!extra.is_null() && !a.owns(extra));
        let s = stats().since(&before);
        assert_eq!(s.pool_exhausted, 1);
        assert_eq!(s.system_allocs_in_realtime, 1);
        // SAFETY: allocated above with `small`, freed once.
        unsafe { a.dealloc(extra, small) };

        // Blocks freed by another thread (not in realtime mode) return to the pool.
        let addrs: Vec<usize> = held.iter().map(|&p| p as usize).collect();
        thread::spawn(move || {
            for p in addrs {
                // SAFETY: handed over by the owner, allocated with `layout(48, 8)`, freed
                // once.
                unsafe { RtAllocator::new().dealloc(p as *mut u8, layout(48, 8)) };
            }
        })
        .join()
        .unwrap();
        let again = alloc(small);
        assert!(a.owns(again));
        // SAFETY: allocated above with `small`, freed once.
        unsafe { a.dealloc(again, small) };
        drop(g);

        // A pool block freed outside realtime mode still goes back to the pool.
        let g = enter_with_slot();
        let p = alloc(small);
        drop(g);
        assert!(a.owns(p));
        // SAFETY: allocated above with `small`, freed once.
        unsafe { a.dealloc(p, small) };
        let s = stats().since(&s0);
        assert_eq!(s.pool_in_use(), 0, "{s:?}");
        assert_eq!(s.pool_exhausted, 1);
        assert_eq!(s.system_allocs_in_realtime, 3);
        assert_eq!(s.system_frees_in_realtime, 3);
    }
}
