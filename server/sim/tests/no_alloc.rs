//! The hot path does not allocate: stepping, resetting, observing and reading concepts, single
//! and batched, on both profiles. A counting global allocator (per thread) checks it.

use intervene_sim::defenders::{DefenderKind, ReferenceDefenders};
use intervene_sim::{Action, BatchEnv, Env, GameConfig, StrategyChoice, Teams};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCATIONS.with(|c| c.get())
}

#[test]
fn stepping_allocates_nothing() {
    for cfg in [GameConfig::sim(), GameConfig::real()] {
        let teams = Teams::equal(5);
        let mut env = Env::new(cfg.clone(), teams, StrategyChoice::Sampled).unwrap();
        let mut batch = BatchEnv::new(cfg, teams, StrategyChoice::Sampled, 4, 1).unwrap();
        let mut defenders = ReferenceDefenders::new(DefenderKind::Heuristic, 0);
        let mut actions = vec![Action::Noop; teams.defenders];
        let batch_actions = vec![Action::Forward; 4 * teams.defenders];
        let mut obs = vec![0.0; env.observation_len()];
        let mut nodes = vec![0.0; env.concept_len()];
        let before = allocations();
        let mut episodes = 0;
        for step in 0..3000u64 {
            defenders.act(&env, &mut actions);
            if env.step(&actions).is_some() {
                episodes += 1;
                env.reset(step);
            }
            for d in 0..teams.defenders {
                env.write_observation(d, &mut obs);
                env.write_concepts(d, &mut nodes);
            }
            batch.step(&batch_actions);
        }
        assert_eq!(
            allocations(),
            before,
            "allocations during {episodes} episodes"
        );
        assert!(episodes > 10);
    }
}
