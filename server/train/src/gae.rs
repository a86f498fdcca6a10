//! Generalised advantage estimation (Schulman et al. 2016), per row of a rollout, with episode
//! ends cutting the bootstrap (MAPPO's `compute_returns` with `use_gae`; time limits are true
//! terminals in this game, since reaching the limit is a defender win).

/// Advantages and returns of one row: `rewards[t]`, `values[t]`, `dones[t]` (the episode ended
/// after step t) for t in 0..T, and `last_value`, the value of the state after step T - 1.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    last_value: f32,
    gamma: f32,
    lambda: f32,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let t_len = rewards.len();
    let mut next_adv = 0.0;
    let mut next_value = last_value;
    for t in (0..t_len).rev() {
        let nonterminal = if dones[t] { 0.0 } else { 1.0 };
        let delta = rewards[t] + gamma * next_value * nonterminal - values[t];
        next_adv = delta + gamma * lambda * nonterminal * next_adv;
        advantages[t] = next_adv;
        returns[t] = next_adv + values[t];
        next_value = values[t];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_hand_computed_values() {
        // gamma 0.5, lambda 0.5; rewards 1, 0, 2; values 0.5, 1, 1; done after step 1; last value 4.
        // t=2: delta = 2 + 0.5*4 - 1 = 3; A2 = 3.
        // t=1: terminal: delta = 0 - 1 = -1; A1 = -1.
        // t=0: delta = 1 + 0.5*1 - 0.5 = 1; A0 = 1 + 0.25 * (-1) = 0.75.
        let (mut a, mut r) = ([0.0; 3], [0.0; 3]);
        gae(
            &[1.0, 0.0, 2.0],
            &[0.5, 1.0, 1.0],
            &[false, true, false],
            4.0,
            0.5,
            0.5,
            &mut a,
            &mut r,
        );
        assert_eq!(a, [0.75, -1.0, 3.0]);
        assert_eq!(r, [1.25, 0.0, 4.0]);
    }

    #[test]
    fn lambda_one_gives_discounted_returns() {
        let (mut a, mut r) = ([0.0; 3], [0.0; 3]);
        gae(
            &[1.0, 1.0, 1.0],
            &[0.0; 3],
            &[false; 3],
            0.0,
            0.9,
            1.0,
            &mut a,
            &mut r,
        );
        assert!((r[0] - (1.0 + 0.9 + 0.81)).abs() < 1e-6);
    }
}
