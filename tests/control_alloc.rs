//! A control step allocates nothing: a counting global allocator sees zero allocations on the
//! stepping thread over thousands of steps of every scheme with every basis.

// A global allocator needs `unsafe impl GlobalAlloc`; it only forwards to the system
// allocator and counts, which is the whole point of this test.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use fxtrack::control::Controller;
use fxtrack::control::config::{BasisKind, Scheme};
use fxtrack::control::types::{Engagement, Reference, StateEstimate, StepInput, Vec3};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Whether this thread's allocations count: only the measured loop's, so that the test
    /// harness's own threads (output capture, timers) cannot make the count flaky.
    static COUNTED: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTED.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
    }
}

// SAFETY: forwards every call unchanged to `System`, which upholds the contract.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same layout, forwarded.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn control_step_allocates_nothing() {
    for basis in [
        BasisKind::Gaussian,
        BasisKind::Quadratic,
        BasisKind::QuadraticAxis,
    ] {
        for scheme in Scheme::ALL {
            let mut cfg = fxtrack::params::Settings::flight()
                .controller
                .with_scheme(scheme);
            cfg.critic.basis = basis;
            let mut c = Controller::new(cfg).expect("valid");
            let inputs: Vec<StepInput> = (0..2000)
                .map(|k| {
                    let t = k as f64 * 0.02;
                    StepInput {
                        state: StateEstimate {
                            p: Vec3::new(t.sin(), t.cos(), -1.0),
                            v: Vec3::new(t.cos(), -t.sin(), 0.1),
                        },
                        reference: Reference::hold(Vec3::zeros()),
                        dt: 0.02,
                        engagement: if k < 100 {
                            Engagement::Frozen
                        } else {
                            Engagement::Engaged
                        },
                    }
                })
                .collect();
            let before = ALLOCATIONS.load(Ordering::SeqCst);
            let mut sum = 0.0;
            COUNTED.set(true);
            for inp in &inputs {
                sum += c.step(inp).expect("step").u.x;
            }
            COUNTED.set(false);
            let allocated = ALLOCATIONS.load(Ordering::SeqCst) - before;
            assert!(sum.is_finite());
            assert_eq!(
                allocated, 0,
                "{scheme:?} with {basis:?} allocated {allocated} times in 2000 steps"
            );
        }
    }
}
