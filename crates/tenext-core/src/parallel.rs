//! The one place that touches rayon: a thread pool of our own, with a settable size and an
//! off switch, that survives `fork`.
//!
//! Every parallel loop of the core goes through the helpers here, which split work into tasks
//! whose results are combined in task order, so that outputs never depend on the thread count.
//! With one thread the same code runs sequentially on the caller's thread, without any pool.
//! With `n` threads the pool has `n - 1` workers and the caller is the `n`-th: it claims tasks of
//! each step itself instead of sleeping until the pool is done (see `run_tasks`).
//!
//! `fork()` copies only the calling thread, so a pool created in the parent has no workers in the
//! child and would hang forever. The pool remembers the pid that built it; a call from another
//! process (a forked DataLoader worker) leaks the stale pool and builds a fresh one.

use std::cell::Cell;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

struct PoolState {
    pid: u32,
    threads: usize,
    pool: Option<Arc<Pool>>,
}

/// The rayon pool and how many of its workers are inside a linger job now (lingering or dozing;
/// see [`linger`]). The count belongs to its pool: workers of a replaced pool finishing their
/// linger job cannot keep a new pool's workers from lingering.
struct Pool {
    workers: rayon::ThreadPool,
    awake: Arc<AtomicUsize>,
}

static STATE: Mutex<PoolState> = Mutex::new(PoolState { pid: 0, threads: 0, pool: None });

fn default_threads() -> usize {
    std::env::var("TENEXT_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
}

fn lock() -> std::sync::MutexGuard<'static, PoolState> {
    // A panic while holding the lock cannot leave the state inconsistent (plain fields), so a
    // poisoned lock is still usable.
    STATE.lock().unwrap_or_else(|e| e.into_inner())
}

/// Sets how many threads core calls use (1 = run sequentially on the calling thread).
///
/// ```
/// tenext_core::set_num_threads(2);
/// assert_eq!(tenext_core::num_threads(), 2);
/// ```
pub fn set_num_threads(n: usize) {
    let mut st = lock();
    let n = n.max(1);
    if st.threads != n {
        st.threads = n;
        if let Some(old) = st.pool.take() {
            // Dropping a pool from another process could touch workers that do not exist there.
            if st.pid != std::process::id() {
                std::mem::forget(old);
            }
        }
    }
}

/// The number of threads core calls use (`TENEXT_NUM_THREADS`, else the machine's cores, until
/// [`set_num_threads`] is called).
///
/// ```
/// assert!(tenext_core::num_threads() >= 1);
/// ```
pub fn num_threads() -> usize {
    let mut st = lock();
    if st.threads == 0 {
        st.threads = default_threads();
    }
    st.threads
}

/// The pool to run on, or `None` for sequential execution.
fn current_pool() -> Option<Arc<Pool>> {
    let threads = num_threads();
    if threads <= 1 {
        return None;
    }
    let mut st = lock();
    let pid = std::process::id();
    if st.pid != pid {
        if let Some(stale) = st.pool.take() {
            std::mem::forget(stale);
        }
        st.pid = pid;
    }
    if st.pool.is_none() {
        // the caller of each step is one of its `threads` (see `run_tasks`)
        match rayon::ThreadPoolBuilder::new()
            .num_threads(threads - 1)
            .thread_name(|i| format!("tenext-{i}"))
            .build()
        {
            Ok(p) => st.pool = Some(Arc::new(Pool { workers: p, awake: Arc::new(AtomicUsize::new(0)) })),
            Err(_) => return None, // cannot spawn threads: run sequentially, never fail
        }
    }
    st.pool.clone()
}

/// How long, in microseconds, the workers stay awake after a call (see [`linger`]).
const DEFAULT_LINGER_US: u64 = 2000;
static LINGER_US: AtomicU64 = AtomicU64::new(u64::MAX);
/// End of the current linger window, in nanoseconds since [`epoch`].
static LINGER_UNTIL_NS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static IN_LINGER: Cell<bool> = const { Cell::new(false) };
}

fn epoch() -> Instant {
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

/// A setting kept in `cell` (`u64::MAX` = not set yet): read once from the environment variable
/// `var`, else `default`, unless a setter stored a value first.
fn setting(cell: &AtomicU64, var: &str, default: u64) -> u64 {
    let v = cell.load(Ordering::Relaxed);
    if v != u64::MAX {
        return v;
    }
    let v = std::env::var(var).ok().and_then(|s| s.trim().parse().ok()).unwrap_or(default);
    cell.store(v, Ordering::Relaxed);
    v
}

fn linger_us() -> u64 {
    setting(&LINGER_US, "TENEXT_LINGER_US", DEFAULT_LINGER_US)
}

/// Sets how long (microseconds; 0 = not at all) the pool's workers keep looking for work after a
/// call before they go to sleep (default 2000, or `TENEXT_LINGER_US`).
///
/// A network's forward pass makes a hundred core calls with a little Python between them. A
/// sleeping worker takes 50-250 microseconds to wake on a virtual machine, more than many of those
/// calls last; a lingering one picks the next call up at once. It yields its core to any other
/// runnable thread (`sched_yield`) while it waits, so the Python thread between calls keeps it.
///
/// ```
/// tenext_core::set_linger_us(0);
/// tenext_core::set_linger_us(2000);
/// ```
pub fn set_linger_us(us: u64) {
    LINGER_US.store(us.min(1_000_000), Ordering::Relaxed);
}

/// How long, in milliseconds, the workers doze after their linger window (see [`linger`]).
const DEFAULT_DOZE_MS: u64 = 250;
static DOZE_MS: AtomicU64 = AtomicU64::new(u64::MAX);
/// End of the current doze window, in nanoseconds since [`epoch`].
static DOZE_UNTIL_NS: AtomicU64 = AtomicU64::new(0);
/// How long a dozing worker sleeps between two looks for work.
const DOZE_POLL: std::time::Duration = std::time::Duration::from_micros(200);

fn doze_ms() -> u64 {
    setting(&DOZE_MS, "TENEXT_DOZE_MS", DEFAULT_DOZE_MS)
}

/// Sets how long (milliseconds; 0 = not at all) the pool's workers doze after their linger window
/// before they go to sleep (default 250, or `TENEXT_DOZE_MS`).
///
/// A dozing worker sleeps 200 microseconds at a time and looks for work in between. It exists
/// because of how a sleeping worker is woken: on the 2-vCPU VM this was built on, a rayon worker
/// asleep longer than the linger window started its job 1.8-3.9 ms after a call posted it (the
/// guest wakes it onto the caller's busy vCPU, where it waits for a scheduler tick), longer than
/// a whole 3^3 kernel map, so the first call after a pause ran on the caller alone. A dozer
/// wakes on its own timer, on its own vCPU, typically within 0.2 ms, at a cost of 10-14 ms of CPU
/// time over a 250 ms window (about 5% of one core).
///
/// ```
/// tenext_core::set_doze_ms(0);
/// tenext_core::set_doze_ms(250);
/// ```
pub fn set_doze_ms(ms: u64) {
    DOZE_MS.store(ms.min(60_000), Ordering::Relaxed);
}

/// How many pool workers are lingering or dozing right now (0 once both windows have closed).
///
/// ```
/// assert!(tenext_core::awake_workers() < 1024);
/// ```
pub fn awake_workers() -> usize {
    lock().pool.as_ref().map_or(0, |p| p.awake.load(Ordering::SeqCst))
}

/// Whether a linger job should go on at `now`: `Some(true)` spinning, `Some(false)` dozing.
fn linger_phase(now: u64) -> Option<bool> {
    if now < LINGER_UNTIL_NS.load(Ordering::SeqCst) {
        Some(true)
    } else if now < DOZE_UNTIL_NS.load(Ordering::SeqCst) {
        Some(false)
    } else {
        None
    }
}

/// After a call on `pool`: extend the linger and doze windows and, unless the workers are still
/// in them, start one linger job per worker. A job spins (yielding the core each round) until the
/// linger window closes, then dozes until the doze window closes, running any job that arrives
/// meanwhile; a linger job started inside another is a no-op, so lingering never nests.
///
/// A worker leaving its job first uncounts itself and then reads the windows once more, while a
/// caller first extends the windows and then reads the count (both sequentially consistent): so
/// either the caller sees no worker awake and posts new jobs, or the worker sees the extension
/// and stays. A window extended while a worker leaves is never lost.
fn linger(pool: &Pool) {
    let linger_ns = linger_us() * 1000;
    let doze_ns = doze_ms() * 1_000_000;
    if linger_ns == 0 && doze_ns == 0 {
        return;
    }
    let now = epoch().elapsed().as_nanos() as u64;
    LINGER_UNTIL_NS.store(now + linger_ns, Ordering::SeqCst);
    DOZE_UNTIL_NS.store(now + linger_ns + doze_ns, Ordering::SeqCst);
    if pool.awake.load(Ordering::SeqCst) != 0 {
        return; // the workers are still awake: they now stay longer
    }
    let awake = Arc::clone(&pool.awake);
    pool.workers.spawn_broadcast(move |_| {
        if IN_LINGER.with(|f| f.replace(true)) {
            return;
        }
        awake.fetch_add(1, Ordering::SeqCst);
        loop {
            let phase = match linger_phase(epoch().elapsed().as_nanos() as u64) {
                Some(p) => p,
                None => {
                    awake.fetch_sub(1, Ordering::SeqCst);
                    if linger_phase(epoch().elapsed().as_nanos() as u64).is_none() {
                        break;
                    }
                    awake.fetch_add(1, Ordering::SeqCst);
                    continue;
                }
            };
            match rayon::yield_now() {
                Some(rayon::Yield::Executed) => {}
                _ if phase => std::thread::yield_now(),
                _ => std::thread::sleep(DOZE_POLL),
            }
        }
        IN_LINGER.with(|f| f.set(false));
    });
}

/// Runs `task(i)` for every `i in 0..n_tasks`, the calling thread taking part.
///
/// The caller does not hand the step to the pool and sleep until it is done (rayon's `install`):
/// on a virtual machine that sleep and the wake-up after it cost tens of microseconds per step,
/// and a worker that went to sleep between calls can take a millisecond to wake. Instead the
/// caller posts one helper job per worker and then claims tasks itself from a shared counter, as
/// the helpers do when they start; it returns once every task is claimed and no helper is still
/// running one. A helper that starts late finds nothing left and leaves at once.
///
/// Without a pool (one thread, or one task) the caller runs the tasks alone, through the same
/// [`Team`], so a panicking task is handled the same way: every other task still runs and the
/// first panic reaches the caller afterwards, whatever the thread count.
fn run_tasks(n_tasks: usize, task: &(dyn Fn(usize) + Sync)) {
    let Some(pool) = (n_tasks > 1).then(current_pool).flatten() else {
        let team = Team::new(n_tasks, task);
        team.work();
        team.resume_panic();
        return;
    };
    let team = Arc::new(Team::new(n_tasks, task));
    for _ in 0..pool.workers.current_num_threads().min(n_tasks - 1) {
        let helper = Arc::clone(&team);
        pool.workers.spawn(move || helper.help());
    }
    team.work();
    let mut spins = 0u32;
    while team.active.load(Ordering::SeqCst) != 0 {
        if spins < 256 {
            std::hint::spin_loop();
            spins += 1;
        } else {
            std::thread::yield_now();
        }
    }
    linger(&pool);
    team.resume_panic();
}

/// The task of a [`Team`] with its lifetime erased.
#[derive(Clone, Copy)]
struct TaskPtr(*const (dyn Fn(usize) + Sync + 'static));
// SAFETY: the pointee is `Sync` (shared calls from any thread are fine) and [`Team`] only
// dereferences it while the caller that owns it waits (see `Team::help`).
#[allow(unsafe_code)]
unsafe impl Send for TaskPtr {}
#[allow(unsafe_code)]
unsafe impl Sync for TaskPtr {}

/// One parallel step of [`run_tasks`]: tasks claimed from a counter by the caller and helpers.
struct Team {
    n_tasks: usize,
    next: AtomicUsize,
    /// Helpers that may still claim or run a task.
    active: AtomicUsize,
    task: TaskPtr,
    panic: Mutex<Option<Box<dyn std::any::Any + Send>>>,
}

impl Team {
    #[allow(unsafe_code)]
    fn new(n_tasks: usize, task: &(dyn Fn(usize) + Sync)) -> Team {
        let ptr: *const (dyn Fn(usize) + Sync + '_) = task;
        // SAFETY: only the lifetime changes (same fat-pointer layout); the pointer is used only
        // while `run_tasks`, which borrows `task`, waits (see `help`).
        let ptr: *const (dyn Fn(usize) + Sync + 'static) = unsafe { std::mem::transmute(ptr) };
        Team { n_tasks, next: AtomicUsize::new(0), active: AtomicUsize::new(0), task: TaskPtr(ptr), panic: Mutex::new(None) }
    }

    /// Claims and runs tasks until none is left; a panic is kept for the caller to resume.
    #[allow(unsafe_code)]
    fn work(&self) {
        loop {
            let i = self.next.fetch_add(1, Ordering::SeqCst);
            if i >= self.n_tasks {
                return;
            }
            // SAFETY: task `i` was claimed before the counter ran out, so the caller of
            // `run_tasks` is still inside it: it returns only after its own claim failed and then
            // `active` read zero, and a helper counts itself active before it claims (`help`).
            let task = unsafe { &*self.task.0 };
            if let Err(p) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| task(i))) {
                self.panic.lock().unwrap_or_else(|e| e.into_inner()).get_or_insert(p);
            }
        }
    }

    /// Re-raises, on the caller's thread, the first panic any task raised.
    fn resume_panic(&self) {
        let panic = self.panic.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(p) = panic {
            std::panic::resume_unwind(p);
        }
    }

    /// A pool worker's part: counted active (before claiming, so the caller cannot miss it) while
    /// it works.
    fn help(&self) {
        self.active.fetch_add(1, Ordering::SeqCst);
        self.work();
        self.active.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Runs `task(i)` for `i in 0..n_tasks` and returns the results in task order.
pub(crate) fn map_tasks<U, F>(n_tasks: usize, task: F) -> Vec<U>
where
    U: Send,
    F: Fn(usize) -> U + Sync + Send,
{
    let slots: Vec<Mutex<Option<U>>> = (0..n_tasks).map(|_| Mutex::new(None)).collect();
    run_tasks(n_tasks, &|i| *slots[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(task(i)));
    slots.into_iter().map(|s| s.into_inner().unwrap_or_else(|e| e.into_inner()).expect("every task ran")).collect()
}

/// Splits `out` into consecutive chunks of `chunk` items and runs `f(chunk_index, chunk)` on each.
pub(crate) fn for_each_chunk_mut<T, F>(out: &mut [T], chunk: usize, f: F)
where
    T: Send,
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    for_each_owned(out.chunks_mut(chunk.max(1)).collect(), f);
}

/// Runs `f(i, task)` for every owned task (e.g. disjoint `&mut` pieces of an output).
pub(crate) fn for_each_owned<T, F>(tasks: Vec<T>, f: F)
where
    T: Send,
    F: Fn(usize, T) + Sync + Send,
{
    let n = tasks.len();
    let slots: Vec<Mutex<Option<T>>> = tasks.into_iter().map(|t| Mutex::new(Some(t))).collect();
    run_tasks(n, &|i| {
        let t = slots[i].lock().unwrap_or_else(|e| e.into_inner()).take().expect("each task is claimed once");
        f(i, t)
    });
}

/// A new vector of `n` zeros built chunk by chunk: the thread that runs `f(chunk_index, chunk)`
/// zeroes that chunk first, so the zeros are written into its cache just before `f` fills them
/// in, instead of by a pass over the whole output beforehand that leaves memory to be read back.
#[allow(unsafe_code)]
pub(crate) fn zeroed_chunks<T, F>(n: usize, chunk: usize, f: F) -> Vec<T>
where
    T: Copy + Default + Send,
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    let mut v: Vec<T> = Vec::with_capacity(n);
    for_each_chunk_mut(&mut v.spare_capacity_mut()[..n], chunk, |i, c| f(i, zero_fill(c)));
    // SAFETY: the chunks cover `0..n`, and `zero_fill` initialised each.
    unsafe { v.set_len(n) };
    v
}

/// Two new vectors built block by block as [`zeroed_chunks`] builds one: block `b` is chunk `b` of
/// each (`chunk_a` and `chunk_b` values), zeroed by the thread that then runs `f(block, chunk_a, chunk_b)`.
/// `n_a / chunk_a` and `n_b / chunk_b` must give the same number of blocks.
pub(crate) fn zeroed_chunks2<A, B, F>(n_a: usize, chunk_a: usize, n_b: usize, chunk_b: usize, f: F) -> (Vec<A>, Vec<B>)
where
    A: Copy + Default + Send,
    B: Copy + Default + Send,
    F: Fn(usize, &mut [A], &mut [B]) + Sync + Send,
{
    let (chunk_a, chunk_b) = (chunk_a.max(1), chunk_b.max(1));
    assert_eq!(n_a.div_ceil(chunk_a), n_b.div_ceil(chunk_b), "both outputs need the same number of blocks");
    let lens = |n: usize, chunk: usize| -> Vec<usize> { (0..n.div_ceil(chunk)).map(|i| chunk.min(n - i * chunk)).collect() };
    zeroed_pieces2(&lens(n_a, chunk_a), &lens(n_b, chunk_b), f)
}

/// Zeroes (`T::default()`) a chunk of a vector's spare capacity and hands it out initialised (the
/// vectors of [`zeroed_chunks`] / [`zeroed_chunks2`] / [`zeroed_pieces2`] are `set_len` only
/// after every chunk was).
#[allow(unsafe_code)]
fn zero_fill<T: Copy + Default>(c: &mut [std::mem::MaybeUninit<T>]) -> &mut [T] {
    c.fill(std::mem::MaybeUninit::new(T::default()));
    // SAFETY: every element was initialised just above, and `MaybeUninit<T>` has the layout of `T`.
    unsafe { std::slice::from_raw_parts_mut(c.as_mut_ptr().cast::<T>(), c.len()) }
}

/// Two new vectors of zeros (`T::default()`), split into consecutive pieces of `lens_a` and
/// `lens_b` (as many of each); the thread that runs `f(i, a_i, b_i)` zeroes piece `i` of both just
/// before filling them (as [`zeroed_chunks`], for pieces of any sizes).
#[allow(unsafe_code)]
pub(crate) fn zeroed_pieces2<A, B, F>(lens_a: &[usize], lens_b: &[usize], f: F) -> (Vec<A>, Vec<B>)
where
    A: Copy + Default + Send,
    B: Copy + Default + Send,
    F: Fn(usize, &mut [A], &mut [B]) + Sync + Send,
{
    assert_eq!(lens_a.len(), lens_b.len(), "both outputs need the same number of pieces");
    let (n_a, n_b): (usize, usize) = (lens_a.iter().sum(), lens_b.iter().sum());
    let (mut va, mut vb): (Vec<A>, Vec<B>) = (Vec::with_capacity(n_a), Vec::with_capacity(n_b));
    let pieces: Vec<_> = crate::sort::split_lengths(&mut va.spare_capacity_mut()[..n_a], lens_a)
        .into_iter()
        .zip(crate::sort::split_lengths(&mut vb.spare_capacity_mut()[..n_b], lens_b))
        .collect();
    for_each_owned(pieces, |i, (a, b)| f(i, zero_fill(a), zero_fill(b)));
    // SAFETY: the pieces cover `0..n_a` and `0..n_b`, and `zero_fill` initialised each.
    unsafe {
        va.set_len(n_a);
        vb.set_len(n_b);
    }
    (va, vb)
}

/// A permutation of `0..len` (checked once, when made): the rows [`scattered_blocks2`] writes.
#[derive(Debug, Clone)]
pub(crate) struct Permutation(std::sync::Arc<[u32]>);

impl Permutation {
    /// `rows` if it holds every value of `0..rows.len()` exactly once.
    pub(crate) fn new(rows: Vec<u32>) -> Option<Permutation> {
        let mut seen = vec![false; rows.len()];
        let ok = rows.iter().all(|&r| seen.get_mut(r as usize).is_some_and(|s| !std::mem::replace(s, true)));
        ok.then(|| Permutation(rows.into()))
    }
    pub(crate) fn as_slice(&self) -> &[u32] {
        &self.0
    }
}

/// A pointer that tasks of one parallel step may share: each writes only rows no other task
/// writes (see [`scattered_blocks2`]).
#[derive(Clone, Copy)]
struct SharedRows(*mut f32);
// SAFETY: only used by `scattered_blocks2`, whose tasks write disjoint rows.
#[allow(unsafe_code)]
unsafe impl Send for SharedRows {}
#[allow(unsafe_code)]
unsafe impl Sync for SharedRows {}

/// Two new `(n, len_a)` and `(n, len_b)` row-major outputs (`n = rows.len()`) built block by
/// block: block `b` covers positions `b * rows_per_block ..` of `rows`, the thread that runs
/// `f(b, a, b)` fills two zeroed scratch blocks of those consecutive positions, and row `j` of
/// each is then copied to row `rows[b * rows_per_block + j]` of its output. A convolution over a
/// coordinate set in sorted order writes its rows in the caller's order this way. `len_b` may be
/// 0 (one output). Every row is written exactly once because `rows` is a [`Permutation`].
#[allow(unsafe_code)]
pub(crate) fn scattered_blocks2<F>(rows: &Permutation, rows_per_block: usize, len_a: usize, len_b: usize, f: F) -> (Vec<f32>, Vec<f32>)
where
    F: Fn(usize, &mut [f32], &mut [f32]) + Sync + Send,
{
    let rows = rows.as_slice();
    let n_rows = rows.len();
    let rows_per_block = rows_per_block.max(1);
    let (mut va, mut vb): (Vec<f32>, Vec<f32>) = (Vec::with_capacity(n_rows * len_a), Vec::with_capacity(n_rows * len_b));
    let (pa, pb) = (SharedRows(va.as_mut_ptr()), SharedRows(vb.as_mut_ptr()));
    run_tasks(n_rows.div_ceil(rows_per_block), &|b| {
        let targets = &rows[b * rows_per_block..((b + 1) * rows_per_block).min(n_rows)];
        let (mut sa, mut sb) = (vec![0f32; targets.len() * len_a], vec![0f32; targets.len() * len_b]);
        f(b, &mut sa, &mut sb);
        let (pa, pb) = (pa, pb);
        for (j, &r) in targets.iter().enumerate() {
            let r = r as usize;
            // SAFETY: `rows` is a permutation, so row `r` is in bounds and no other task writes
            // it; the capacity holds `n_rows` rows of each output.
            unsafe {
                copy_row(&sa[j * len_a..(j + 1) * len_a], pa.0.add(r * len_a));
                copy_row(&sb[j * len_b..(j + 1) * len_b], pb.0.add(r * len_b));
            }
        }
    });
    // SAFETY: every row of both outputs was written once (a permutation), by a finished task.
    unsafe {
        va.set_len(n_rows * len_a);
        vb.set_len(n_rows * len_b);
    }
    (va, vb)
}

/// Copies `src` to `dst` in 8-value pieces (rows of a few dozen values: no `memcpy` call per row).
///
/// # Safety
/// `dst` must be valid for `src.len()` writes and not overlap `src`.
#[allow(unsafe_code)]
#[inline(always)]
unsafe fn copy_row(src: &[f32], dst: *mut f32) {
    let mut pieces = src.chunks_exact(8);
    let mut at = 0;
    for piece in pieces.by_ref() {
        let v: [f32; 8] = piece.try_into().expect("8 values");
        // SAFETY: within the row, as the caller guarantees.
        unsafe { dst.add(at).cast::<[f32; 8]>().write_unaligned(v) };
        at += 8;
    }
    for (t, &v) in pieces.remainder().iter().enumerate() {
        // SAFETY: as above.
        unsafe { dst.add(at + t).write(v) };
    }
}

/// `vec![T::default(); n]` (zeros), written by the pool's threads from 1 MB on.
///
/// A big `vec!` of zeros is one `calloc`: once the allocator reuses freed memory (see
/// `tenext.tune_allocator`) that is a single-threaded memset on the caller's thread.
pub(crate) fn zeros<T: Copy + Default + Send>(n: usize) -> Vec<T> {
    zeros_from(n, 1 << 20)
}

/// [`zeros`], written by the pool's threads from `min_bytes` on.
pub(crate) fn zeros_from<T: Copy + Default + Send>(n: usize, min_bytes: usize) -> Vec<T> {
    let min_parallel = (min_bytes / std::mem::size_of::<T>().max(1)).max(1);
    if n < min_parallel || num_threads() <= 1 {
        return vec![T::default(); n];
    }
    zeroed_chunks(n, chunk_len(n, min_parallel / 4), |_, _: &mut [T]| {})
}

/// A chunk size that gives every thread a few tasks (for load balance) but not tiny ones.
pub(crate) fn chunk_len(n: usize, min_chunk: usize) -> usize {
    let tasks = num_threads() * 4;
    n.div_ceil(tasks.max(1)).max(min_chunk).max(1)
}

/// Splits `0..n` into at most one range per thread (none shorter than `min_len` unless `n` is),
/// for passes whose tasks need per-task state (radix histograms) and cost the same per item.
/// The split depends on the thread count; callers make their results independent of it.
pub(crate) fn task_ranges(n: usize, min_len: usize) -> Vec<std::ops::Range<usize>> {
    let tasks = num_threads().min(n / min_len.max(1)).max(1);
    (0..tasks).map(|t| t * n / tasks..(t + 1) * n / tasks).collect()
}

/// `items.iter().map(f).collect()`, in parallel for large inputs; each task zeroes its own chunk
/// of the output just before filling it ([`zeroed_chunks`]; 77,677 rows mapped at two threads
/// in 0.86x the time of a `vec!` of zeros filled in parallel).
pub(crate) fn map_chunks<T, U, F>(items: &[T], f: F) -> Vec<U>
where
    T: Sync,
    U: Send + Default + Copy,
    F: Fn(&T) -> U + Sync + Send,
{
    let chunk = chunk_len(items.len(), 1 << 14);
    zeroed_chunks(items.len(), chunk, |ci, dst: &mut [U]| {
        let src = &items[ci * chunk..ci * chunk + dst.len()];
        for (d, s) in dst.iter_mut().zip(src) {
            *d = f(s);
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_are_in_task_order_for_any_thread_count() {
        let expect: Vec<usize> = (0..1000).map(|i| i * i).collect();
        for t in [1, 2, 3] {
            set_num_threads(t);
            assert_eq!(map_tasks(1000, |i| i * i), expect);
            let v: Vec<u64> = (0..100_000u64).collect();
            let m = map_chunks(&v, |x| x + 1);
            assert!(m.iter().enumerate().all(|(i, &x)| x == i as u64 + 1));
        }
        set_num_threads(2);
    }

    #[test]
    fn zeroed_chunks_hands_out_zeros_and_keeps_what_each_chunk_wrote() {
        for t in [1, 2, 3] {
            set_num_threads(t);
            for (n, chunk) in [(0usize, 4usize), (1, 4), (10, 3), (1 << 19, 1000)] {
                let v = zeroed_chunks(n, chunk, |i, c| {
                    assert!(c.iter().all(|&x| x == 0.0), "chunk {i} not zeroed");
                    assert!(c.len() == chunk || (i + 1) * chunk >= n, "chunk {i} short");
                    if i % 2 == 0 {
                        c.iter_mut().enumerate().for_each(|(j, x)| *x = (i * chunk + j) as f32);
                    }
                });
                assert_eq!(v.len(), n);
                assert!(v.iter().enumerate().all(|(j, &x)| x == if (j / chunk) % 2 == 0 { j as f32 } else { 0.0 }));
            }
        }
        set_num_threads(2);
    }

    #[test]
    fn zeroed_pieces_hand_out_zeros_of_the_given_lengths() {
        for t in [1, 2, 3] {
            set_num_threads(t);
            for lens in [vec![], vec![0, 0], vec![3], vec![5, 0, 7, 1], vec![1 << 18, 3, 1 << 17]] {
                let (a, b): (Vec<i32>, Vec<i32>) = zeroed_pieces2(&lens, &lens, |i, x, y| {
                    assert_eq!((x.len(), y.len()), (lens[i], lens[i]), "piece {i}");
                    assert!(x.iter().chain(y.iter()).all(|&v| v == 0), "piece {i} not zeroed");
                    if i % 2 == 1 {
                        x.fill(i as i32);
                        y.fill(-(i as i32));
                    }
                });
                let expect: Vec<i32> = lens.iter().enumerate().flat_map(|(i, &l)| std::iter::repeat_n(if i % 2 == 1 { i as i32 } else { 0 }, l)).collect();
                assert_eq!(a, expect);
                assert_eq!(b, expect.iter().map(|v| -v).collect::<Vec<_>>());
            }
        }
        set_num_threads(2);
    }

    #[test]
    fn a_panicking_task_reaches_the_caller_after_every_other_task_ran() {
        // Other tests resize the shared pool meanwhile, so this runs at whatever thread count
        // they leave: the sequential path must keep the same promise as the parallel one.
        for (bad, threads) in [0usize, 3, 7].into_iter().flat_map(|b| [(b, 1usize), (b, 2)]) {
            set_num_threads(threads);
            let ran: Vec<AtomicUsize> = (0..8).map(|_| AtomicUsize::new(0)).collect();
            let got = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                map_tasks(8, |i| {
                    ran[i].fetch_add(1, Ordering::SeqCst);
                    assert_ne!(i, bad, "task {i} fails");
                    i
                })
            }));
            assert!(got.is_err(), "the panic of task {bad} was lost");
            assert!(ran.iter().all(|r| r.load(Ordering::SeqCst) == 1), "every task runs exactly once");
        }
        assert_eq!(map_tasks(5, |i| i * 2), vec![0, 2, 4, 6, 8], "the pool still works");
    }

    #[test]
    fn nested_steps_finish() {
        set_num_threads(2);
        let got = map_tasks(4, |i| map_tasks(3, |j| i * 10 + j).iter().sum::<usize>());
        assert_eq!(got, vec![3, 33, 63, 93]);
    }

    #[test]
    fn lingering_workers_take_back_to_back_calls_without_nesting() {
        set_num_threads(2);
        set_linger_us(50_000);
        // Thousands of calls inside one linger window: each is picked up by a lingering worker
        // (nested linger jobs would grow the stack by one frame per call and overflow).
        for round in 0..5000u64 {
            let got = map_tasks(4, |i| i as u64 * round);
            assert_eq!(got, vec![0, round, 2 * round, 3 * round]);
        }
        set_linger_us(0);
        assert_eq!(map_tasks(3, |i| i + 1), vec![1, 2, 3]);
        set_linger_us(DEFAULT_LINGER_US);
    }
}

