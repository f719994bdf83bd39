//! The pool's workers doze through the doze window after a call and then go to sleep. A test
//! binary of its own: the pool and the windows are process-wide, and the unit tests resize the
//! pool and call it concurrently.

use std::time::{Duration, Instant};
use tenext_core::{awake_workers, set_doze_ms, set_linger_us, set_num_threads, voxelize};

fn parallel_call() {
    let points: Vec<[f32; 3]> = (0..200_000).map(|i| [(i % 97) as f32 * 0.3, (i % 89) as f32 * 0.3, (i % 13) as f32 * 0.3]).collect();
    let v = voxelize(&points, [0.2; 3]).expect("finite points");
    assert_eq!(v.inverse.len(), points.len());
}

/// Polls `awake_workers()` every millisecond until `done` holds or `limit` passes.
fn wait_for(done: impl Fn(usize) -> bool, limit: Duration) -> Duration {
    let t0 = Instant::now();
    while !done(awake_workers()) && t0.elapsed() < limit {
        std::thread::sleep(Duration::from_millis(1));
    }
    t0.elapsed()
}

#[test]
fn workers_doze_through_the_window_then_sleep() {
    set_num_threads(2);
    set_linger_us(0);
    set_doze_ms(300);
    parallel_call();
    let t0 = Instant::now();
    wait_for(|n| n == 1, Duration::from_millis(200));
    assert_eq!(awake_workers(), 1, "the one worker dozes after a call");
    wait_for(|n| n == 0, Duration::from_secs(5));
    let left = t0.elapsed();
    assert_eq!(awake_workers(), 0, "the worker still dozes {left:?} after a 300 ms window");
    assert!(left >= Duration::from_millis(250), "the worker left after {left:?}, inside the 300 ms window");

    // Off: nothing stays awake past a 1 ms linger.
    set_doze_ms(0);
    set_linger_us(1000);
    parallel_call();
    let gone = wait_for(|n| n == 0, Duration::from_secs(5));
    assert!(gone < Duration::from_millis(100), "without a doze window the worker stayed {gone:?}");
}
