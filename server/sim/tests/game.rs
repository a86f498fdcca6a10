//! Behaviour of the tag game: physics, tagging, episode end, concepts, rewards, observations,
//! the `real` profile's shifts, batching and determinism.

use intervene_sim::defenders::{DefenderKind, ReferenceDefenders};
use intervene_sim::rng::derive_seed;
use intervene_sim::{
    Action, BatchEnv, Body, Concept, ConceptSchema, Env, GameConfig, ObservationFrame, Outcome,
    Strategy, StrategyChoice, TagEvent, Teams,
};
use std::f32::consts::PI;

const N: Action = Action::Noop;

fn env(teams: &str) -> Env {
    Env::new(
        GameConfig::sim(),
        teams.parse().unwrap(),
        StrategyChoice::Fixed(Strategy::Left),
    )
    .unwrap()
}

/// Puts agent `i` at `pos` facing `heading`, at rest, alive.
fn place(env: &mut Env, i: usize, pos: [f32; 2], heading: f32) {
    env.bodies_mut()[i] = Body::at(pos, heading);
}

/// A 1v1 with the defender at `d` and the attacker at `a`, far from the fort.
fn duel(d: ([f32; 2], f32), a: ([f32; 2], f32)) -> Env {
    let mut e = env("1v1");
    place(&mut e, 0, d.0, d.1);
    place(&mut e, 1, a.0, a.1);
    e.refresh();
    e
}

#[test]
fn terminal_speed_under_constant_thrust_is_thrust_dt_over_damping() {
    let mut e = duel(([-0.9, -0.7], 0.0), ([0.9, 0.7], PI));
    // Drive right along the bottom for 15 steps: v_n = 0.75 v_(n-1) + 0.3, so v_n = 1.2 (1 - 0.75^n) -> 1.2.
    for _ in 0..15 {
        e.step_all(&[Action::Forward, N]);
    }
    let v = e.bodies()[0].vel;
    assert!(
        (v[0] - 1.2 * (1.0 - 0.75f32.powi(15))).abs() < 1e-4,
        "{v:?}"
    );
    assert!(v[0] > 1.18);
    assert!(v[1].abs() < 1e-6);
    // The recurrence after one step from rest: 0.3 exactly.
    let mut e = duel(([0.0, 0.0], 0.0), ([0.9, 0.7], PI));
    e.step_all(&[Action::Forward, N]);
    assert!((e.bodies()[0].vel[0] - 0.3).abs() < 1e-6);
    assert!((e.bodies()[0].pos[0] - 0.03).abs() < 1e-6);
    // Backward thrusts against the heading.
    e.step_all(&[Action::Backward, N]);
    assert!((e.bodies()[0].vel[0] - (0.225 - 0.3)).abs() < 1e-6);
}

#[test]
fn rotation_turns_by_the_step_each_way_and_wraps() {
    let mut e = duel(([0.0, 0.0], 0.0), ([0.9, 0.7], PI));
    e.step_all(&[Action::RotateLeft, N]);
    assert!((e.bodies()[0].heading - 0.17).abs() < 1e-6);
    e.step_all(&[Action::RotateRight, N]);
    e.step_all(&[Action::RotateRight, N]);
    assert!((e.bodies()[0].heading + 0.17).abs() < 1e-6);
    // Rotation does not move the body.
    assert_eq!(e.bodies()[0].pos, [0.0, 0.0]);
    let mut e = duel(([0.0, 0.0], PI - 0.1), ([0.9, 0.7], PI));
    e.step_all(&[Action::RotateLeft, N]);
    assert!(
        (e.bodies()[0].heading - (-PI + 0.07)).abs() < 1e-5,
        "{}",
        e.bodies()[0].heading
    );
}

#[test]
fn agents_stay_inside_the_arena() {
    for seed in 0..20 {
        let mut e = Env::new(GameConfig::sim(), Teams::equal(5), StrategyChoice::Sampled).unwrap();
        e.reset(seed);
        let mut rng = intervene_sim::rng::Rng::new(seed);
        for _ in 0..100 {
            // Mostly forward, so bodies hit the walls hard.
            let actions: Vec<Action> = (0..10)
                .map(|_| {
                    if rng.unit() < 0.6 {
                        Action::Forward
                    } else {
                        Action::from_index(rng.below(5))
                    }
                })
                .collect();
            e.step_all(&actions);
            for b in e.bodies() {
                assert!(
                    b.pos[0] >= -1.0 + 0.05 - 1e-6 && b.pos[0] <= 1.0 - 0.05 + 1e-6,
                    "{b:?}"
                );
                assert!(
                    b.pos[1] >= -0.8 + 0.05 - 1e-6 && b.pos[1] <= 0.8 - 0.05 + 1e-6,
                    "{b:?}"
                );
            }
            if e.outcome().is_some() {
                break;
            }
        }
    }
}

#[test]
fn coincident_agents_separate_without_nan() {
    let mut e = duel(([0.2, 0.1], 0.0), ([0.2, 0.1], PI));
    for _ in 0..5 {
        e.step_all(&[N, N]);
    }
    let (a, b) = (e.bodies()[0], e.bodies()[1]);
    for x in [a.pos[0], a.pos[1], a.vel[0], a.vel[1], b.pos[0], b.pos[1]] {
        assert!(x.is_finite());
    }
    assert!(a.pos[0] < b.pos[0], "pushed apart along x: {a:?} {b:?}");
    // Concepts and observations stay finite too.
    let mut obs = vec![0.0; e.observation_len()];
    let mut nodes = vec![0.0; e.concept_len()];
    e.write_observation(0, &mut obs);
    e.write_concepts(0, &mut nodes);
    assert!(obs.iter().chain(&nodes).all(|x| x.is_finite()));
}

#[test]
fn overlapping_agents_push_each_other_apart() {
    let mut e = duel(([0.0, 0.0], 0.0), ([0.06, 0.0], PI));
    e.step_all(&[N, N]);
    // Overlap 0.04 -> force 4 each way -> velocity 0.4 after one step.
    assert!(
        (e.bodies()[0].vel[0] + 0.4).abs() < 1e-5,
        "{:?}",
        e.bodies()[0]
    );
    assert!((e.bodies()[1].vel[0] - 0.4).abs() < 1e-5);
}

#[test]
fn tag_range_edges() {
    for (dist, hit) in [
        (0.79, true),
        (0.8 - 1e-4, true),
        (0.8 + 1e-4, false),
        (0.9, false),
    ] {
        let mut e = duel(([0.0, 0.0], 0.0), ([dist, 0.0], PI));
        e.step_all(&[Action::Tag, N]);
        assert_eq!(
            e.tag_events()[0] == TagEvent::Hit(1),
            hit,
            "distance {dist}"
        );
        assert_eq!(e.bodies()[1].alive, !hit);
    }
}

#[test]
fn tag_angle_edges() {
    let half = PI / 5.0;
    for (bearing, hit) in [
        (0.0, true),
        (half - 1e-3, true),
        (-(half - 1e-3), true),
        (half + 1e-3, false),
        (-(half + 1e-3), false),
        (PI, false),
    ] {
        let p = [0.5 * bearing.cos(), 0.5 * bearing.sin()];
        let mut e = duel(([0.0, 0.0], 0.0), (p, 0.0));
        e.step_all(&[Action::Tag, N]);
        assert_eq!(
            e.tag_events()[0] == TagEvent::Hit(1),
            hit,
            "bearing {bearing}"
        );
        assert_eq!(e.tag_events()[0] == TagEvent::Miss, !hit);
    }
}

#[test]
fn a_tag_removes_only_the_nearest_taggable_opponent() {
    let mut e = env("1v3");
    place(&mut e, 0, [0.0, 0.0], 0.0);
    place(&mut e, 1, [0.6, 0.05], PI);
    place(&mut e, 2, [0.3, -0.05], PI);
    place(&mut e, 3, [0.2, 0.6], PI); // nearer than 1 but out of the cone
    e.refresh();
    e.step_all(&[Action::Tag, N, N, N]);
    assert_eq!(e.tag_events()[0], TagEvent::Hit(2));
    assert_eq!(
        e.bodies().iter().map(|b| b.alive).collect::<Vec<_>>(),
        [true, true, false, true]
    );
    // The tagged attacker is frozen in place.
    assert_eq!(e.bodies()[2].pos, [0.3, -0.05]);
}

#[test]
fn mutual_tags_resolve_simultaneously() {
    let mut e = duel(([0.0, 0.0], 0.0), ([0.5, 0.0], PI));
    e.step_all(&[Action::Tag, Action::Tag]);
    assert_eq!(e.tag_events(), [TagEvent::Hit(1), TagEvent::Hit(0)]);
    assert!(!e.bodies()[0].alive && !e.bodies()[1].alive);
    assert_eq!(e.outcome(), Some(Outcome::AllTagged));
}

#[test]
fn a_tag_without_target_is_a_miss_and_costs_the_miss_penalty() {
    let mut e = duel(([0.0, 0.0], 0.0), ([0.0, 0.5], PI));
    e.step_all(&[Action::Tag, N]);
    assert_eq!(e.tag_events()[0], TagEvent::Miss);
    assert!(e.bodies()[1].alive);
    assert_eq!(e.rewards()[0].miss, -GameConfig::sim().rewards.miss);
}

#[test]
fn tagged_agents_cannot_act() {
    let mut e = duel(([0.0, 0.0], 0.0), ([0.5, 0.0], PI));
    e.step_all(&[Action::Tag, N]);
    let frozen = e.bodies()[1];
    let mut e2 = e.clone();
    e2.step_all(&[N, Action::Forward]); // the episode already ended; nothing changes
    assert_eq!(e2.bodies()[1], frozen);
    // In a 1v2 the game goes on and the tagged attacker stays frozen and harmless.
    let mut e = env("1v2");
    place(&mut e, 0, [0.0, 0.0], 0.0);
    place(&mut e, 1, [0.5, 0.0], PI);
    place(&mut e, 2, [-0.5, -0.5], PI);
    e.refresh();
    e.step_all(&[Action::Tag, N, N]);
    e.step_all(&[N, Action::Tag, N]);
    assert_eq!(e.executed_actions()[1], N);
    assert!(e.bodies()[0].alive);
}

#[test]
fn episode_ends_when_the_fort_is_reached() {
    let mut e = duel(([-0.8, -0.6], 0.0), ([0.0, 0.5], PI / 2.0));
    let mut steps = 0;
    while e.outcome().is_none() {
        e.step_all(&[N, Action::Forward]);
        steps += 1;
    }
    assert_eq!(e.outcome(), Some(Outcome::FortReached));
    assert!(!Outcome::FortReached.defenders_win());
    assert!(steps < 10, "{steps}");
    let a = e.bodies()[1].pos;
    assert!(((a[0]).powi(2) + (a[1] - 0.8).powi(2)).sqrt() < 0.15);
    assert_eq!(e.rewards()[0].lose, -10.0);
    assert_eq!(e.rewards()[0].win, 0.0);
}

#[test]
fn episode_ends_when_all_attackers_are_tagged() {
    let mut e = duel(([0.0, 0.0], 0.0), ([0.5, 0.0], PI));
    assert_eq!(e.step_all(&[Action::Tag, N]), Some(Outcome::AllTagged));
    assert_eq!(e.rewards()[0].tag, 1.0);
    assert_eq!(e.rewards()[0].win, 10.0);
}

#[test]
fn episode_ends_at_the_time_limit_as_a_defender_win() {
    let mut e = duel(([0.0, 0.0], 0.0), ([0.0, -0.7], 0.0));
    for step in 1..=100 {
        let o = e.step_all(&[N, N]);
        assert_eq!(o.is_some(), step == 100, "step {step}");
    }
    assert_eq!(e.outcome(), Some(Outcome::TimeLimit));
    assert!(Outcome::TimeLimit.defenders_win());
    assert_eq!(e.steps(), 100);
}

#[test]
fn range_concept_says_exactly_when_a_tag_would_hit() {
    // Over random play, Range(opponent j) at step t is true iff a tag at t+1 hits someone.
    let mut checked = 0;
    for seed in 0..30 {
        let mut e = Env::new(GameConfig::sim(), Teams::equal(3), StrategyChoice::Sampled).unwrap();
        e.reset(seed);
        let mut rng = intervene_sim::rng::Rng::new(seed);
        while e.outcome().is_none() {
            let any_in_range: Vec<bool> = (0..3)
                .map(|d| e.concepts(d).in_range.iter().any(|&r| r))
                .collect();
            let mut actions = vec![Action::Tag; 3];
            actions.extend((0..3).map(|_| Action::from_index(rng.below(5))));
            e.step_all(&actions);
            for (d, &r) in any_in_range.iter().enumerate() {
                if e.bodies()[d].alive || e.tagged_last_step()[d] {
                    assert_eq!(
                        matches!(e.tag_events()[d], TagEvent::Hit(_)),
                        r,
                        "seed {seed} defender {d}"
                    );
                    checked += 1;
                }
            }
        }
    }
    assert!(checked > 100);
}

#[test]
fn target_is_sticky_and_hands_over_when_its_opponent_is_tagged() {
    let mut e = env("1v2");
    place(&mut e, 0, [0.0, 0.0], 0.0);
    place(&mut e, 1, [0.4, 0.0], PI); // nearest: the first Target
    place(&mut e, 2, [-0.6, 0.0], 0.0);
    e.retarget();
    assert_eq!(e.concepts(0).target, 0);
    // Opponent 2 comes closer than opponent 1: the Target stays.
    e.bodies_mut()[2].pos = [-0.2, 0.0];
    e.refresh();
    assert_eq!(e.concepts(0).target, 0);
    // Opponent 1 is tagged: the Target hands over to the closest alive one.
    e.step_all(&[Action::Tag, N, N]);
    assert_eq!(e.tag_events()[0], TagEvent::Hit(1));
    assert_eq!(e.concepts(0).target, 1);
}

#[test]
fn tagged_opponents_have_defined_concept_values() {
    let mut e = env("1v2");
    place(&mut e, 0, [0.0, 0.0], 0.0);
    place(&mut e, 1, [0.4, 0.1], PI);
    place(&mut e, 2, [-0.6, 0.0], 0.0);
    e.refresh();
    e.step_all(&[Action::Tag, N, N]);
    let c = e.concepts(0);
    assert!(!c.in_range[0]);
    assert_eq!(c.bearing[0], 0.0);
    assert_eq!(c.position[0], 1.0);
    // The alive opponent keeps its geometry: behind, 0.6 away.
    assert!((c.bearing[1].abs() - PI).abs() < 1e-3);
    assert!((c.position[1] - (2.0 * 0.6 / 2.56125 - 1.0)).abs() < 1e-3);
}

#[test]
fn concept_nodes_follow_the_schema() {
    for n in [2, 3, 5] {
        let e = Env::new(
            GameConfig::sim(),
            Teams::equal(n),
            StrategyChoice::Fixed(Strategy::Random),
        )
        .unwrap();
        let schema = ConceptSchema::full(n);
        assert_eq!(e.concept_len(), schema.len());
        let mut nodes = vec![0.0; schema.len()];
        e.write_concepts(0, &mut nodes);
        for g in schema
            .groups
            .iter()
            .filter(|g| g.kind == intervene_sim::ConceptKind::Discrete)
        {
            let sum: f32 = nodes[g.offset..g.offset + g.len].iter().sum();
            assert_eq!(sum, 1.0, "{} is one-hot", g.label);
        }
        let s = schema.groups_of(Concept::Strategy).next().unwrap();
        assert_eq!(nodes[s.offset + Strategy::Random.index()], 1.0);
        for g in schema
            .groups
            .iter()
            .filter(|g| g.concept == Concept::Orientation)
        {
            assert!(nodes[g.offset].abs() <= PI);
        }
        for g in schema
            .groups
            .iter()
            .filter(|g| g.concept == Concept::Position)
        {
            assert!(nodes[g.offset].abs() <= 1.0);
        }
    }
}

#[test]
fn observations_are_egocentric_and_ordered() {
    let mut e = env("2v2");
    place(&mut e, 0, [0.0, 0.0], PI / 2.0); // facing +y
    place(&mut e, 1, [0.5, 0.0], 0.0);
    place(&mut e, 2, [0.0, 0.4], 0.0);
    place(&mut e, 3, [-0.2, 0.0], 0.0);
    e.refresh();
    let mut o = vec![0.0; e.observation_len()];
    assert_eq!(o.len(), 28);
    e.write_observation(0, &mut o);
    let near = |a: f32, b: f32| (a - b).abs() < 1e-5;
    // Self: alive, x, y, cos, sin.
    assert!(
        near(o[0], 1.0) && near(o[1], 0.0) && near(o[2], 0.0) && near(o[3], 0.0) && near(o[4], 1.0)
    );
    // Teammate (agent 1) is to the right: forward 0, left -0.5 (scaled by 2); its heading is -pi/2 relative.
    assert!(
        near(o[7], 1.0) && near(o[8], 0.0) && near(o[9], -0.25) && near(o[13], -1.0),
        "{:?}",
        &o[7..14]
    );
    // Opponent 1 (agent 2) is straight ahead, 0.4 away.
    assert!(near(o[15], 0.2) && near(o[16], 0.0), "{:?}", &o[14..21]);
    // Opponent 2 (agent 3) is to the left.
    assert!(near(o[22], 0.0) && near(o[23], 0.1), "{:?}", &o[21..28]);
    // After a tag the tagged opponent reads alive = 0.
    e.step_all(&[Action::Tag, N, N, N]);
    e.write_observation(0, &mut o);
    assert_eq!(o[14], 0.0);
    assert_eq!(o[21], 1.0);
}

#[test]
fn reward_terms_sum_to_the_total() {
    let mut e = Env::new(GameConfig::sim(), Teams::equal(2), StrategyChoice::Sampled).unwrap();
    let mut defenders = ReferenceDefenders::new(DefenderKind::Heuristic, 0);
    let mut actions = vec![N; 2];
    let mut saw_orientation = false;
    while e.outcome().is_none() {
        defenders.act(&e, &mut actions);
        e.step(&actions);
        for t in e.rewards() {
            let sum = t.orientation + t.miss + t.tagged + t.lose + t.tag + t.win;
            assert_eq!(sum, t.total());
            assert!(t.orientation <= 0.0 && t.orientation >= -0.01);
            saw_orientation |= t.orientation < 0.0;
        }
    }
    assert!(saw_orientation);
}

#[test]
fn a_seed_and_actions_give_a_bit_identical_trajectory() {
    let run = |seed: u64| {
        let mut e = Env::new(GameConfig::real(), Teams::equal(3), StrategyChoice::Sampled).unwrap();
        e.reset(seed);
        let mut d = ReferenceDefenders::new(DefenderKind::Random, seed);
        let mut actions = vec![N; 3];
        let mut hashes = Vec::new();
        while e.outcome().is_none() {
            d.act(&e, &mut actions);
            e.step(&actions);
            hashes.push(e.state_hash());
        }
        hashes
    };
    assert_eq!(run(42), run(42));
    assert_ne!(run(42), run(43));
}

#[test]
fn a_cloned_episode_continues_identically() {
    let mut e = Env::new(GameConfig::real(), Teams::equal(2), StrategyChoice::Sampled).unwrap();
    e.reset(7);
    for _ in 0..10 {
        e.step(&[Action::Forward, Action::RotateLeft]);
    }
    let mut twin = e.clone();
    for _ in 0..30 {
        e.step(&[Action::Tag, Action::Forward]);
        twin.step(&[Action::Tag, Action::Forward]);
        assert_eq!(e.state_hash(), twin.state_hash());
    }
}

#[test]
fn attackers_random_stream_does_not_depend_on_the_defenders() {
    // Two defender behaviours, same seed: while no defender interferes, the attackers move alike.
    let mut a = Env::new(GameConfig::sim(), Teams::equal(2), StrategyChoice::Sampled).unwrap();
    a.reset(3);
    let mut b = a.clone();
    for _ in 0..5 {
        a.step(&[N, N]);
        b.step(&[Action::RotateLeft, Action::RotateLeft]);
    }
    let (pa, pb) = (&a.bodies()[2..], &b.bodies()[2..]);
    assert_eq!(pa, pb);
}

#[test]
fn strategies_are_sampled_evenly_or_fixed() {
    let mut e = Env::new(GameConfig::sim(), Teams::equal(2), StrategyChoice::Sampled).unwrap();
    let mut counts = [0; 3];
    for seed in 0..3000 {
        e.reset(seed);
        counts[e.strategy().index()] += 1;
    }
    assert!(
        counts.iter().all(|&c| (900..1100).contains(&c)),
        "{counts:?}"
    );
    let mut e = Env::new(
        GameConfig::sim(),
        Teams::equal(2),
        StrategyChoice::Fixed(Strategy::Right),
    )
    .unwrap();
    e.reset(5);
    assert_eq!(e.strategy(), Strategy::Right);
}

#[test]
fn left_and_right_attackers_stay_on_their_side() {
    for (strategy, side) in [(Strategy::Left, -1.0f32), (Strategy::Right, 1.0)] {
        // Where attackers cross the upper middle band (y in [0.1, 0.45], past their side
        // waypoint): on their side of the arena.
        let (mut on_side, mut count) = (0, 0);
        for seed in 0..50 {
            let mut e = Env::new(
                GameConfig::sim(),
                Teams::equal(2),
                StrategyChoice::Fixed(strategy),
            )
            .unwrap();
            e.reset(seed);
            while e.outcome().is_none() {
                e.step(&[N, N]);
                for b in &e.bodies()[2..] {
                    if b.alive && (0.1..0.45).contains(&b.pos[1]) {
                        count += 1;
                        on_side += (b.pos[0] * side > 0.0) as u32;
                    }
                }
            }
        }
        assert!(
            on_side as f32 > 0.9 * count as f32,
            "{strategy}: {on_side} of {count}"
        );
    }
}

#[test]
fn attackers_spawn_across_the_lower_half_facing_their_route() {
    let mut e = env("2v2");
    let (mut at_clamp, mut total) = (0, 0);
    for seed in 0..500 {
        e.reset(seed);
        for (j, b) in e.bodies()[2..].iter().enumerate() {
            total += 1;
            at_clamp += (b.pos[1] <= -0.75 + 1e-6) as u32;
            assert!(b.pos[1] < 0.0, "lower half");
            let goal = e.attacker_scripts()[j].remaining()[0];
            let want = (goal[1] - b.pos[1]).atan2(goal[0] - b.pos[0]);
            assert!((b.heading - want).abs() < 1e-4, "faces its first waypoint");
        }
    }
    assert!(at_clamp * 100 < total, "{at_clamp} of {total} at the clamp");
}

#[test]
fn attackers_tag_defenders_that_stand_still() {
    // Noop defenders are tagged: attackers aim and tag, they are not targets.
    let mut e = env("2v2");
    let mut tagged = 0;
    for seed in 0..100 {
        e.reset(seed);
        while e.outcome().is_none() {
            e.step(&[N, N]);
        }
        tagged += e.bodies()[..2].iter().filter(|b| !b.alive).count();
    }
    assert!(tagged > 150, "{tagged} of 200 defenders tagged");
}

#[test]
fn severity_zero_is_the_simulation_exactly() {
    let mut a = Env::new(GameConfig::sim(), Teams::equal(2), StrategyChoice::Sampled).unwrap();
    let mut b = Env::new(
        GameConfig::real().with_severity(0.0),
        Teams::equal(2),
        StrategyChoice::Sampled,
    )
    .unwrap();
    let (mut oa, mut ob) = (vec![0.0; 28], vec![0.0; 28]);
    for seed in 0..20 {
        a.reset(seed);
        b.reset(seed);
        while a.outcome().is_none() {
            a.step(&[Action::Forward, Action::Tag]);
            b.step(&[Action::Forward, Action::Tag]);
            assert_eq!(a.state_hash(), b.state_hash());
            a.write_observation(0, &mut oa);
            b.write_observation(0, &mut ob);
            assert_eq!(oa, ob);
        }
    }
}

#[test]
fn severity_scales_the_shifts() {
    let mut win = Vec::new();
    for sev in [0.0, 1.0, 2.0] {
        let cfg = GameConfig::sim().with_severity(sev);
        assert_eq!(cfg.reality.latency_steps(), sev as usize);
        let mut e = Env::new(cfg, Teams::equal(1), StrategyChoice::Sampled).unwrap();
        // Distance covered by 20 forward steps from rest, on average over seeds.
        let mut dist = 0.0;
        for seed in 0..20 {
            e.reset(seed);
            place(&mut e, 0, [0.0, 0.0], PI / 2.0);
            place(&mut e, 1, [-0.9, -0.7], 0.0);
            e.refresh();
            for _ in 0..10 {
                e.step_all(&[Action::Forward, N]);
            }
            dist += e.bodies()[0].pos[1];
        }
        win.push(dist);
    }
    assert!(win[0] > win[1] && win[1] > win[2], "{win:?}");
    assert!(GameConfig::sim().with_severity(2.5).validate().is_err());
}

#[test]
fn world_frame_observations_are_absolute() {
    let mut e = Env::new(
        GameConfig::sim().with_frame(ObservationFrame::World),
        Teams::equal(1),
        StrategyChoice::Sampled,
    )
    .unwrap();
    place(&mut e, 0, [0.5, 0.4], PI / 2.0);
    place(&mut e, 1, [-0.5, -0.4], 0.0);
    e.bodies_mut()[1].vel = [0.24, 0.0];
    e.refresh();
    let mut o = vec![0.0; 14];
    e.write_observation(0, &mut o);
    let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5);
    assert!(
        close(&o[..7], &[1.0, 0.5, 0.5, 0.0, 0.0, 0.0, 1.0]),
        "{o:?}"
    );
    assert!(
        close(&o[7..], &[1.0, -0.5, -0.5, 0.1, 0.0, 1.0, 0.0]),
        "{o:?}"
    );
    // The other frame on request, whatever the config says.
    e.write_observation_in(ObservationFrame::Egocentric, 0, &mut o);
    assert!((o[8] + 0.4).abs() < 1e-5, "opponent 0.8 behind: {o:?}");
    assert!((o[9] - 0.5).abs() < 1e-5, "and 1.0 to the left: {o:?}");
}

#[test]
fn orientation_reward_is_about_the_nearest_opponent_not_the_target() {
    let mut e = env("1v2");
    place(&mut e, 0, [0.0, 0.0], 0.0);
    place(&mut e, 1, [0.3, 0.0], 0.0); // nearest, dead ahead
    place(&mut e, 2, [0.0, -0.9], 0.0);
    e.refresh();
    e.step_all(&[N, N, N]);
    assert!(
        e.rewards()[0].orientation.abs() < 1e-3,
        "{:?}",
        e.rewards()[0]
    );
    place(&mut e, 1, [0.0, 0.3], 0.0); // nearest, now at 90 degrees
    e.refresh();
    e.step_all(&[N, N, N]);
    assert!(e.rewards()[0].orientation < -1e-3);
}

#[test]
fn concept_mask_leaves_out_tagged_agents_constants() {
    let mut e = env("1v2");
    place(&mut e, 0, [0.0, 0.0], 0.0);
    place(&mut e, 1, [0.3, 0.0], PI);
    place(&mut e, 2, [-0.9, -0.7], 0.0);
    e.refresh();
    let mut m = vec![0.0; 13];
    e.write_concept_mask(0, &mut m);
    assert!(m.iter().all(|&x| x == 1.0));
    e.step_all(&[Action::Tag, N, N]);
    assert!(!e.bodies()[1].alive);
    e.write_concept_mask(0, &mut m);
    // Range opponent 1 (nodes 0, 1), Orientation 1 (node 9), Position 1 (node 11) are constants.
    let zeros: Vec<usize> = (0..13).filter(|&i| m[i] == 0.0).collect();
    assert_eq!(zeros, vec![0, 1, 9, 11]);
    e.bodies_mut()[0].alive = false;
    e.write_concept_mask(0, &mut m);
    assert!(m.iter().all(|&x| x == 0.0));
}

#[test]
fn unequal_and_large_teams_play() {
    for teams in ["1v1", "2v3", "3v2", "5v5", "8v8"] {
        let t: Teams = teams.parse().unwrap();
        let mut e = Env::new(GameConfig::sim(), t, StrategyChoice::Sampled).unwrap();
        let mut d = ReferenceDefenders::new(DefenderKind::Heuristic, 1);
        let mut actions = vec![N; t.defenders];
        while e.outcome().is_none() {
            d.act(&e, &mut actions);
            e.step(&actions);
        }
        assert_eq!(e.observation_len(), 7 * t.total());
        assert_eq!(e.concept_len(), 5 * t.attackers + 3);
    }
    assert!(Env::new(
        GameConfig::sim(),
        Teams {
            defenders: 0,
            attackers: 2
        },
        StrategyChoice::Sampled
    )
    .is_err());
}

#[test]
fn spawns_do_not_overlap() {
    for n in [2, 3, 5] {
        let mut e = Env::new(GameConfig::sim(), Teams::equal(n), StrategyChoice::Sampled).unwrap();
        for seed in 0..200 {
            e.reset(seed);
            let b = e.bodies();
            for i in 0..b.len() {
                assert!(b[i].pos[1] > if i < n { 0.6 } else { -0.8 });
                for j in i + 1..b.len() {
                    let d = ((b[i].pos[0] - b[j].pos[0]).powi(2)
                        + (b[i].pos[1] - b[j].pos[1]).powi(2))
                    .sqrt();
                    assert!(d >= 0.1, "{n}v{n} seed {seed}: agents {i} and {j} at {d}");
                }
            }
        }
    }
}

#[test]
fn real_profile_delays_actions_by_one_step() {
    let mut cfg = GameConfig::real();
    cfg.reality.actuation_noise = 0.0;
    let mut e = Env::new(cfg, Teams::equal(1), StrategyChoice::Sampled).unwrap();
    place(&mut e, 0, [0.0, 0.0], 0.0);
    place(&mut e, 1, [0.5, 0.0], PI);
    e.refresh();
    e.step_all(&[Action::Tag, N]);
    assert_eq!(e.executed_actions()[0], N);
    assert!(e.bodies()[1].alive);
    e.step_all(&[N, N]);
    assert_eq!(e.executed_actions()[0], Action::Tag);
    assert!(!e.bodies()[1].alive);
}

#[test]
fn real_profile_tagged_agents_drive_off_as_obstacles() {
    let mut cfg = GameConfig::real();
    cfg.reality.action_latency = 0;
    let mut e = Env::new(
        cfg,
        Teams {
            defenders: 1,
            attackers: 2,
        },
        StrategyChoice::Sampled,
    )
    .unwrap();
    place(&mut e, 0, [0.3, 0.0], 0.0);
    place(&mut e, 1, [0.7, 0.0], PI); // nearest wall: right
    place(&mut e, 2, [-0.9, -0.7], 0.0);
    e.refresh();
    e.step_all(&[Action::Tag, N, N]);
    assert!(!e.bodies()[1].alive && e.bodies()[1].obstacle);
    let mut left_at = None;
    for step in 0..20 {
        e.step_all(&[N, N, N]);
        if !e.bodies()[1].obstacle {
            left_at = Some(step);
            break;
        }
    }
    assert!(left_at.is_some(), "the tagged robot left the arena");
    assert!(e.bodies()[1].pos[0] > 1.0);
}

#[test]
fn real_profile_observations_go_through_the_motion_capture_pipeline() {
    let cfg = GameConfig::real().with_frame(ObservationFrame::World);
    let mut e = Env::new(cfg, Teams::equal(2), StrategyChoice::Sampled).unwrap();
    let mut o = vec![0.0; e.observation_len()];
    e.write_observation(0, &mut o);
    let truth = e.bodies()[0];
    // World frame: x / 1.0, y / 0.8, heading as cos/sin.
    let (x, y) = (o[1], o[2] * 0.8);
    assert!(
        (x - truth.pos[0]).abs() > 1e-6,
        "noisy pose: {x} vs {}",
        truth.pos[0]
    );
    assert!((x - truth.pos[0]).abs() < 0.06, "x is not stretched");
    assert!(
        (y - 1.25 * truth.pos[1]).abs() < 0.06,
        "y stretched by 1.25"
    );
    // The heading comes a quarter turn off (mocap yaw convention), with noise.
    let seen = o[6].atan2(o[5]);
    let off = intervene_sim::env::wrap_angle(seen - truth.heading);
    assert!((off - PI / 2.0).abs() < 0.2, "heading offset {off}");
    // At rest, a finite-difference velocity is nonzero (noise / dt), the true one is zero.
    e.step(&[N, N]);
    e.write_observation(0, &mut o);
    assert!(o[3].abs() + o[4].abs() > 1e-4);
}

#[test]
fn batch_resets_ended_episodes_and_reports_their_outcome() {
    let mut b = BatchEnv::new(
        GameConfig::sim(),
        Teams::equal(2),
        StrategyChoice::Sampled,
        8,
        11,
    )
    .unwrap();
    let mut ended = 0;
    for _ in 0..250 {
        b.step(&vec![N; 16]);
        for e in 0..8 {
            assert_eq!(b.dones()[e], b.finished()[e].is_some());
            if b.dones()[e] {
                ended += 1;
                assert_eq!(b.envs()[e].steps(), 0, "reset at once");
            }
        }
    }
    assert!(ended >= 16, "{ended}");
    assert_eq!(b.obs().len(), 16 * 28);
    assert_eq!(b.concepts().len(), 16 * 13);
}

#[test]
fn batch_matches_single_envs_step_for_step() {
    let cfg = GameConfig::sim();
    let mut b = BatchEnv::new(cfg.clone(), Teams::equal(2), StrategyChoice::Sampled, 3, 5).unwrap();
    let mut single = Env::new(cfg, Teams::equal(2), StrategyChoice::Sampled).unwrap();
    single.reset(derive_seed(5, 1)); // the batch's second episode seed is environment 1's first
    let mut obs = vec![0.0; single.observation_len()];
    for _ in 0..20 {
        b.step(&[Action::Forward; 6]);
        single.step(&[Action::Forward; 2]);
        if single.outcome().is_some() {
            break;
        }
        single.write_observation(0, &mut obs);
        assert_eq!(&b.obs()[2 * 28..3 * 28], &obs[..]);
    }
}

#[test]
fn reference_defenders_bracket_the_game() {
    // The game is not won for free, and the concepts suffice for a good policy (2v2, sim).
    let rate = |kind: DefenderKind| {
        let mut e = Env::new(GameConfig::sim(), Teams::equal(2), StrategyChoice::Sampled).unwrap();
        let mut wins = 0;
        for ep in 0..300 {
            e.reset(derive_seed(123, ep));
            let mut d = ReferenceDefenders::new(kind, ep);
            let mut actions = vec![N; 2];
            while e.outcome().is_none() {
                d.act(&e, &mut actions);
                e.step(&actions);
            }
            wins += e.outcome().unwrap().defenders_win() as u32;
        }
        wins as f32 / 300.0
    };
    // The calibration goals (game.md section 4), with a margin for 300 episodes.
    assert!(rate(DefenderKind::Noop) <= 0.05);
    assert!(rate(DefenderKind::Random) <= 0.15);
    assert!(rate(DefenderKind::SpinTag) <= 0.25);
    let h = rate(DefenderKind::Heuristic);
    assert!((0.72..=0.91).contains(&h), "heuristic {h}");
}
