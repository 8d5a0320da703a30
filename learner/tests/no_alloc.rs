//! The PPO hot path allocates nothing per minibatch once its buffers are sized: a counting
//! global allocator (this test binary only) watches `PpoLearner::minibatch_step`, counting the
//! test thread's allocations only: the test harness's own threads allocate when they please.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use valex_learner::config::PpoConfig;
use valex_learner::method::ppo::{PpoBatch, PpoLearner};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static WATCHED: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if WATCHED.with(Cell::get) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn minibatch_step_does_not_allocate_after_warm_up() {
    let (n, od, ad) = (64, 17, 6);
    let mut l = PpoLearner::new(od, ad, PpoConfig::default(), 0).unwrap();
    let f = |k: usize, s: f32| -> Vec<f32> { (0..k).map(|i| ((i as f32) * s).sin()).collect() };
    let (obs, act, logp, adv, ret, oldv) =
        (f(n * od, 0.37), f(n * ad, 0.11), f(n, 0.5), f(n, 0.9), f(n, 0.3), f(n, 0.7));
    let b =
        PpoBatch { obs: &obs, actions: &act, behavior_logp: &logp, advantages: &adv, returns: &ret, old_values: &oldv };
    l.minibatch_step(&b).unwrap();
    WATCHED.with(|w| w.set(true));
    let before = ALLOCS.load(Ordering::Relaxed);
    for _ in 0..20 {
        l.minibatch_step(&b).unwrap();
    }
    let after = ALLOCS.load(Ordering::Relaxed);
    WATCHED.with(|w| w.set(false));
    assert_eq!(after - before, 0, "allocations in 20 minibatch steps");
}
