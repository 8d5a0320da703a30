//! Generalised Advantage Estimation over time-major `(T, K)` flat slices (index `t·K + k`).
//!
//! ```text
//! δ_t  = r_t + γ · (1 − terminated_t) · V(s'_t) − V(s_t)
//! A_t  = δ_t + γλ · (1 − (terminated_t ∨ truncated_t)) · A_{t+1},   A_T = 0
//! R_t  = A_t + V(s_t)                                   (the value target, as CleanRL)
//! ```
//!
//! `next_values[t,k] = V(true s_{t+1})`: for a truncated step the runner passes V(final_obs),
//! otherwise V(obs[t+1]); a terminated step's bootstrap is masked here whatever it holds. Any
//! episode end (terminated or truncated) stops the advantage recursion, so advantages never
//! leak across episodes; truncation still bootstraps δ with V(final_obs) (docs/design.md §2 Episodes).

#[derive(Debug, thiserror::Error, PartialEq)]
#[error("gae: {what} has length {got}, expected T·K = {expected}")]
pub struct GaeShapeError {
    pub what: &'static str,
    pub got: usize,
    pub expected: usize,
}

/// Returns `(advantages, returns)`, both `(T, K)` time-major. Flags are 0/1 bytes as on the wire.
#[allow(clippy::too_many_arguments)]
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    next_values: &[f32],
    terminated: &[u8],
    truncated: &[u8],
    t: usize,
    k: usize,
    gamma: f32,
    lam: f32,
) -> Result<(Vec<f32>, Vec<f32>), GaeShapeError> {
    let n = t * k;
    for (what, got) in [
        ("rewards", rewards.len()),
        ("values", values.len()),
        ("next_values", next_values.len()),
        ("terminated", terminated.len()),
        ("truncated", truncated.len()),
    ] {
        if got != n {
            return Err(GaeShapeError { what, got, expected: n });
        }
    }
    let mut adv = vec![0.0f32; n];
    let mut next_adv = vec![0.0f32; k];
    for ti in (0..t).rev() {
        for (ki, carry_in) in next_adv.iter_mut().enumerate() {
            let i = ti * k + ki;
            let term = terminated[i] != 0;
            let done = term || truncated[i] != 0;
            let boot = if term { 0.0 } else { gamma * next_values[i] };
            let delta = rewards[i] + boot - values[i];
            let carry = if done { 0.0 } else { gamma * lam * *carry_in };
            adv[i] = delta + carry;
            *carry_in = adv[i];
        }
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    Ok((adv, ret))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// T = 4, K = 2, γ = 0.9, λ = 0.5, worked by hand.
    /// env 0: steps 0,1 then TRUNCATED at t=1 (bootstrap V(final_obs) = 10), new episode t=2,3.
    /// env 1: TERMINATED at t=2 (next value 99 must be ignored), new episode at t=3.
    #[test]
    fn hand_worked_truncation_and_termination() {
        let (t, k, g, l) = (4, 2, 0.9f32, 0.5f32);
        let rewards = [1.0, 0.0, 2.0, 1.0, 0.0, 5.0, 1.0, 1.0];
        let values = [0.5, 1.0, 1.5, 2.0, 1.0, 3.0, 2.0, 1.0];
        let next_values = [1.5, 2.0, 10.0, 3.0, 2.0, 99.0, 4.0, 6.0];
        let terminated = [0, 0, 0, 0, 0, 1, 0, 0];
        let truncated = [0, 0, 1, 0, 0, 0, 0, 0];
        let (adv, ret) = gae(&rewards, &values, &next_values, &terminated, &truncated, t, k, g, l).unwrap();
        // env 0:
        //  t=3: δ = 1 + 0.9·4 − 2 = 2.6;             A = 2.6
        //  t=2: δ = 0 + 0.9·2 − 1 = 0.8;             A = 0.8 + 0.45·2.6 = 1.97
        //  t=1: δ = 2 + 0.9·10 − 1.5 = 9.5 (trunc);  A = 9.5 (no carry)
        //  t=0: δ = 1 + 0.9·1.5 − 0.5 = 1.85;        A = 1.85 + 0.45·9.5 = 6.125
        // env 1:
        //  t=3: δ = 1 + 0.9·6 − 1 = 5.4;             A = 5.4
        //  t=2: δ = 5 + 0 − 3 = 2 (term);            A = 2
        //  t=1: δ = 1 + 0.9·3 − 2 = 1.7;             A = 1.7 + 0.45·2 = 2.6
        //  t=0: δ = 0 + 0.9·2 − 1 = 0.8;             A = 0.8 + 0.45·2.6 = 1.97
        let expect = [6.125, 1.97, 9.5, 2.6, 1.97, 2.0, 2.6, 5.4];
        for i in 0..8 {
            assert!((adv[i] - expect[i]).abs() < 1e-5, "adv[{i}] = {} expected {}", adv[i], expect[i]);
            assert!((ret[i] - (expect[i] + values[i])).abs() < 1e-5);
        }
    }

    #[test]
    fn lambda_one_no_ends_is_discounted_return_minus_value() {
        let (t, g) = (5, 0.8f32);
        let r = [1.0, 2.0, 3.0, 4.0, 5.0];
        let v = [0.0; 5];
        let nv = [0.0; 5];
        let z = [0u8; 5];
        let (adv, _) = gae(&r, &v, &nv, &z, &z, t, 1, g, 1.0).unwrap();
        let mut acc = 0.0f32;
        for i in (0..t).rev() {
            acc = r[i] + g * acc;
            assert!((adv[i] - acc).abs() < 1e-5);
        }
    }

    #[test]
    fn shape_mismatch_is_an_error() {
        let e = gae(&[0.0; 3], &[0.0; 4], &[0.0; 4], &[0; 4], &[0; 4], 2, 2, 0.99, 0.95).unwrap_err();
        assert_eq!(e.what, "rewards");
    }
}
