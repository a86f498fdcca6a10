//! Blame on the shipped hard 2v2 model on `real`: snapshots resume exactly, branches in a batch
//! agree with branches in one lane and with replays from the start, the pruning keeps outcomes,
//! every reported rescue wins when replayed from the start, and a whole 5v5 episode's snapshots
//! stay within the documented bound.

use intervene_blame::{
    blame, candidates, check, play, replay, run_branches, BlameError, Correction,
};
use intervene_policy::{load_policy, ConceptPolicy};
use intervene_sim::rng::derive_seed;
use intervene_sim::{Env, GameConfig, StrategyChoice};
use std::path::PathBuf;

fn model(name: &str) -> (ConceptPolicy, Env) {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/models")
        .join(name);
    let device = intervene_policy::device::cpu();
    let policy = load_policy(&dir, &device).unwrap();
    let game = Env::new(
        GameConfig::profile("real").unwrap(),
        policy.config.teams(),
        StrategyChoice::Sampled,
    )
    .unwrap();
    (policy, game)
}

/// The first lost episode among the seeds of `seed`.
fn lost_episode(policy: &ConceptPolicy, game: &Env, seed: u64) -> intervene_blame::Recording {
    let device = intervene_policy::device::cpu();
    (0..50)
        .map(|k| play(policy, game, derive_seed(seed, k), &[], &device))
        .find(|r| !r.won())
        .expect("plain hard loses most episodes on real")
}

#[test]
fn an_uncorrected_branch_from_any_snapshot_replays_the_episode() {
    let (policy, game) = model("hard-2v2");
    let device = intervene_policy::device::cpu();
    let rec = play(&policy, &game, derive_seed(3, 0), &[], &device);
    let again = play(&policy, &game, rec.seed, &[], &device);
    assert_eq!(rec.hashes, again.hashes, "an episode replays bit for bit");
    assert_eq!(rec.outcome, again.outcome);
    // A correction whose window the episode never reaches changes nothing, and nor does one that
    // only corrects what the model already gets right: the branch is the original.
    let late = Correction {
        defender: 0,
        concept: intervene_sim::Concept::Strategy,
        opponent: None,
        from_step: rec.len() + 5,
        to_step: rec.len() + 9,
    };
    let out = replay(&policy, &rec, &[late], &device);
    assert_eq!(
        (out.outcome, out.length, out.departs_at),
        (rec.outcome, rec.len(), None)
    );
    // Resuming from every snapshot: playing on from step t with nothing corrected gives the
    // recorded states at every later step.
    for t in (0..rec.len()).step_by(7) {
        let snap = &rec.snapshots[t as usize];
        let mut env = snap.env.clone();
        let mut rng = snap.rng.clone();
        let mut agent = intervene_policy::PolicyAgent::new(&policy, 2, &device);
        agent.restore(&snap.agent);
        loop {
            let step = agent
                .act_lanes(
                    &[&env],
                    &[env.steps() == 0],
                    None,
                    None,
                    intervene_policy::Sampling::Sample,
                    std::slice::from_mut(&mut rng),
                )
                .pop()
                .unwrap();
            let ended = env.step(&step.actions);
            assert_eq!(
                env.state_hash(),
                rec.hashes[env.steps() as usize],
                "resumed at {t}, step {}",
                env.steps()
            );
            if ended.is_some() {
                assert_eq!(env.steps(), rec.len());
                break;
            }
        }
    }
}

#[test]
fn batched_branches_agree_with_single_lane_replays_and_replays_from_the_start() {
    let (policy, game) = model("hard-2v2");
    let device = intervene_policy::device::cpu();
    let rec = lost_episode(&policy, &game, 11);
    let cands = candidates(&rec, &policy);
    assert!(!cands.is_empty(), "a lost episode has mispredicted groups");
    // Every candidate starts where its group is mispredicted.
    let groups = policy.schema().groups.len();
    for c in &cands {
        let gi = policy
            .schema()
            .groups
            .iter()
            .position(|g| g.concept == c.concept && g.opponent == c.opponent)
            .unwrap();
        assert!(
            rec.missed[c.from_step as usize][c.defender * groups + gi],
            "{c}"
        );
    }
    let some: Vec<Vec<Correction>> = cands.iter().step_by(5).take(24).map(|c| vec![*c]).collect();
    let batched = run_branches(&policy, &rec, &some, 16, &device);
    let mut same = 0;
    for (b, out) in some.iter().zip(&batched) {
        let one = replay(&policy, &rec, b, &device);
        let full = play(&policy, &game, rec.seed, b, &device);
        // One lane from a snapshot is a replay from the start, exactly.
        assert_eq!(
            (one.outcome, one.length),
            (full.outcome, full.len()),
            "{}",
            b[0]
        );
        same += (out.outcome == one.outcome && out.length == one.length) as usize;
    }
    // A batch may round differently from one lane, which can flip a sampled action now and then;
    // most branches must still agree.
    assert!(
        same * 10 >= some.len() * 8,
        "{same} of {} batched branches agree with one lane",
        some.len()
    );
}

#[test]
fn every_reported_rescue_wins_from_the_start_and_is_ranked() {
    let (policy, game) = model("hard-2v2");
    let device = intervene_policy::device::cpu();
    let mut rescued = 0;
    for k in 0..6 {
        let rec = play(&policy, &game, derive_seed(21, k), &[], &device);
        let found = blame(&policy, &rec, &device);
        if rec.won() {
            assert!(found.rescues.is_empty() && found.candidates == 0);
            continue;
        }
        for pair in found.rescues.windows(2) {
            let (a, b) = (pair[0].corrections[0], pair[1].corrections[0]);
            assert!(
                (a.from_step, a.window()) <= (b.from_step, b.window()),
                "{a} before {b}"
            );
        }
        for r in &found.rescues {
            let full = play(&policy, &game, rec.seed, &r.corrections, &device);
            assert!(full.won(), "{} wins seed {}", r.corrections[0], rec.seed);
            assert_eq!(full.len(), r.result.length);
            let departs = r.result.departs_at.expect("a rescue leaves the original");
            assert_eq!(
                rec.hashes[..departs as usize],
                full.hashes[..departs as usize]
            );
            assert_ne!(
                rec.hashes.get(departs as usize),
                full.hashes.get(departs as usize)
            );
            assert!(departs > r.corrections[0].from_step);
        }
        if found.rescues.is_empty() {
            let longest = found
                .longest
                .as_ref()
                .expect("the longest-lasting correction");
            assert!(!longest.result.won());
            assert!(found.best_pair.is_some());
        } else {
            rescued += 1;
        }
    }
    assert!(rescued > 0, "one correction rescues some lost episode");
}

#[test]
fn blame_refuses_a_model_without_concepts_and_corrections_that_do_not_fit() {
    let (base, game) = model("base-2v2");
    assert!(matches!(
        check(&base, &game, &[]),
        Err(BlameError::NoConcepts { .. })
    ));
    let (hard, game) = model("hard-2v2");
    let c: Correction = "2:target:1-3".parse().unwrap();
    let err = check(&hard, &game, &[c]).unwrap_err();
    assert!(err.to_string().contains("defender"), "{err}");
}

#[test]
fn a_whole_5v5_episode_of_snapshots_fits_in_about_2_mb() {
    let (policy, game) = model("hard-5v5");
    let device = intervene_policy::device::cpu();
    // The longest of a few episodes (the step limit is 100).
    let rec = (0..8)
        .map(|k| play(&policy, &game, derive_seed(5, k), &[], &device))
        .max_by_key(|r| r.len())
        .unwrap();
    let per_step = rec.bytes() as f64 / rec.len() as f64;
    let hundred = per_step * 100.0;
    assert!(
        hundred <= 2.0 * 1024.0 * 1024.0,
        "{per_step:.0} bytes a step, {hundred:.0} for 100 steps"
    );
    println!("5v5 snapshots: {per_step:.0} bytes a step, {hundred:.0} for 100 steps");
}
