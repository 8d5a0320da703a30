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
//!
//! [`vtrace`] is the same recursion for steps another policy chose (V-trace, Espeholt et al.
//! 2018, with ρ̄ = c̄ = 1), each step's TD error and the trace through it weighted by
//! ρ_t = min(1, π(a_t|s_t) / μ(a_t|s_t)):
//!
//! ```text
//! A_t  = ρ_t · δ_t + γλ · ρ_t · (1 − (terminated_t ∨ truncated_t)) · A_{t+1}
//! R_t  = A_t + V(s_t)                                   (V-trace's target v_t)
//! ```
//!
//! so V learns π's own value, not the value of whoever acted, and a stretch π would not have
//! driven adds little to the advantages before it. With every ρ = 1 it is [`gae`], bit for bit.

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
    traced(rewards, values, next_values, terminated, truncated, None, t, k, gamma, lam)
}

/// [`gae`] with each step weighted by `rho[t·K + k]` = min(1, π/μ) (the caller clips).
#[allow(clippy::too_many_arguments)]
pub fn vtrace(
    rewards: &[f32],
    values: &[f32],
    next_values: &[f32],
    terminated: &[u8],
    truncated: &[u8],
    rho: &[f32],
    t: usize,
    k: usize,
    gamma: f32,
    lam: f32,
) -> Result<(Vec<f32>, Vec<f32>), GaeShapeError> {
    traced(rewards, values, next_values, terminated, truncated, Some(rho), t, k, gamma, lam)
}

#[allow(clippy::too_many_arguments)]
fn traced(
    rewards: &[f32],
    values: &[f32],
    next_values: &[f32],
    terminated: &[u8],
    truncated: &[u8],
    rho: Option<&[f32]>,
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
        ("rho", rho.map_or(n, <[f32]>::len)),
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
            adv[i] = match rho {
                None => delta + carry,
                Some(rho) => rho[i] * delta + rho[i] * carry,
            };
            *carry_in = adv[i];
        }
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    Ok((adv, ret))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// T = 4, K = 2, γ = 0.9, λ = 0.5, worked by hand; V-trace with unit ratios gives the same.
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
        // V-trace with every ρ = 1 is the same recursion, to the bit.
        let traced = vtrace(&rewards, &values, &next_values, &terminated, &truncated, &[1.0; 8], t, k, g, l).unwrap();
        assert_eq!((adv, ret), traced);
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

    /// T = 3, K = 1, γ = 0.9, λ = 1, no episode end; the other policy chose step 1 (ρ = 0.25).
    #[test]
    fn vtrace_hand_worked_off_policy_step() {
        let (r, v, nv, z) = ([1.0, 2.0, 3.0], [0.0, 1.0, 2.0], [1.0, 2.0, 4.0], [0u8; 3]);
        let (adv, ret) = vtrace(&r, &v, &nv, &z, &z, &[1.0, 0.25, 1.0], 3, 1, 0.9, 1.0).unwrap();
        //  t=2: δ = 3 + 0.9·4 − 2 = 4.6;          A = 4.6
        //  t=1: δ = 2 + 0.9·2 − 1 = 2.8;          A = 0.25·2.8 + 0.25·0.9·4.6 = 1.735
        //  t=0: δ = 1 + 0.9·1 − 0 = 1.9;          A = 1.9 + 0.9·1.735 = 3.4615
        let expect = [3.4615, 1.735, 4.6];
        for i in 0..3 {
            assert!((adv[i] - expect[i]).abs() < 1e-5, "adv[{i}] = {} expected {}", adv[i], expect[i]);
            assert!((ret[i] - (expect[i] + v[i])).abs() < 1e-5);
        }
        // ρ = 0 cuts the trace: the step before bootstraps from V alone.
        let (cut, _) = vtrace(&r, &v, &nv, &z, &z, &[1.0, 0.0, 1.0], 3, 1, 0.9, 1.0).unwrap();
        assert_eq!(cut[1], 0.0);
        assert!((cut[0] - 1.9).abs() < 1e-6);
    }

    #[test]
    fn shape_mismatch_is_an_error() {
        let e = gae(&[0.0; 3], &[0.0; 4], &[0.0; 4], &[0; 4], &[0; 4], 2, 2, 0.99, 0.95).unwrap_err();
        assert_eq!(e.what, "rewards");
        let e = vtrace(&[0.0; 4], &[0.0; 4], &[0.0; 4], &[0; 4], &[0; 4], &[1.0; 3], 2, 2, 0.99, 0.95).unwrap_err();
        assert_eq!(e.what, "rho");
    }
}
