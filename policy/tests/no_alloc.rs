//! A warm cache makes forward and backward allocation-free (actor and critic).

use policy::testgraph::random_batch;
use policy::{Actor, ActorCache, Critic, CriticCache, ModelConfig, SeqInput};
use rand::SeedableRng;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations(f: impl FnOnce()) -> usize {
    let before = COUNT.with(|c| c.get());
    f();
    COUNT.with(|c| c.get()) - before
}

#[test]
fn warm_forward_and_backward_allocate_nothing() {
    let cfg = ModelConfig::default();
    let (actor, critic) = (Actor::new(&cfg), Critic::new(&cfg));
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
    let (mut pa, mut pc) = (vec![0.0; actor.num_params()], vec![0.0; critic.num_params()]);
    actor.init(&mut pa, &mut rng);
    critic.init(&mut pc, &mut rng);
    let (t, c, n) = (4, 6, 3);
    let (obs, g) = random_batch(&mut rng, t * c, n, 3, 1.0);
    // a smaller second batch must fit in the grown buffers too
    let (obs2, g2) = random_batch(&mut rng, 2 * c, n, 3, 1.0);
    let reset = vec![false; t * c];
    let (h0a, h0c) = (vec![0.1; c * n * cfg.hidden], vec![0.1; c * cfg.hidden]);
    let xa = SeqInput { t, c, n, obs: &obs, graph: Some(&g), reset: &reset, h0: &h0a };
    let xc = SeqInput { h0: &h0c, ..xa };
    let xa2 = SeqInput { t: 2, obs: &obs2, graph: Some(&g2), reset: &reset[..2 * c], ..xa };
    let xc2 = SeqInput { h0: &h0c, ..xa2 };
    let (dl, dv) = (vec![0.1; t * c * n * 5], vec![0.1; t * c]);
    let (mut ga, mut gc) = (vec![0.0; actor.num_params()], vec![0.0; critic.num_params()]);
    let (mut ca, mut cc) = (ActorCache::default(), CriticCache::default());
    let mut step = |xa: &SeqInput, xc: &SeqInput, rows: usize, inst: usize| {
        actor.forward(&pa, &mut ca, xa);
        actor.backward(&pa, &mut ca, &dl[..rows * 5], &mut ga);
        critic.forward(&pc, &mut cc, xc);
        critic.backward(&pc, &mut cc, &dv[..inst], &mut gc);
    };
    step(&xa, &xc, t * c * n, t * c); // warm-up grows the caches
    let warm = allocations(|| {
        step(&xa, &xc, t * c * n, t * c);
        step(&xa2, &xc2, 2 * c * n, 2 * c);
    });
    assert_eq!(warm, 0, "allocations in warm forward/backward passes");

    // a cache grown by a larger batch gives the same results as a fresh one
    let (mut fresh_a, mut fresh_c) = (ActorCache::default(), CriticCache::default());
    actor.forward(&pa, &mut fresh_a, &xa2);
    critic.forward(&pc, &mut fresh_c, &xc2);
    actor.forward(&pa, &mut ca, &xa2);
    critic.forward(&pc, &mut cc, &xc2);
    assert_eq!(ca.logits(), fresh_a.logits());
    assert_eq!(ca.h_last(), fresh_a.h_last());
    assert_eq!(cc.values(), fresh_c.values());
    let (mut g1, mut g2) = (vec![0.0; actor.num_params()], vec![0.0; actor.num_params()]);
    actor.backward(&pa, &mut ca, &dl[..2 * c * n * 5], &mut g1);
    actor.backward(&pa, &mut fresh_a, &dl[..2 * c * n * 5], &mut g2);
    assert_eq!(g1, g2);
}
