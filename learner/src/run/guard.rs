//! Chunks that decode but would poison training (docs/design.md §2 "Bad numbers"): each
//! admitted chunk is checked against the run's `[guard]` bounds; a refusal, by this check or by
//! the decoder, is counted per actor and field, asks the actor for the chunk again (Resync), and
//! `guard.max_refused_chunks` refusals of one actor in a row stop the run with an error naming
//! the actor, the field and the value: a broken env must not keep a run resyncing forever.

use std::collections::BTreeMap;

use anyhow::{bail, Result};
use serde_json::{json, Map, Value};
use valex_protocol::Rollout;

use crate::config::GuardConfig;

/// Why one chunk was refused: its first offending value.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    pub field: &'static str,
    /// What is wrong, e.g. `obs[123] = 1e25 is beyond guard.max_abs_obs = 1e10`.
    pub what: String,
}

/// The first value of `r` beyond its `[guard]` bound, if any. Observations (`obs`, `final_obs`)
/// and rewards are bounded; `behavior_logp` is not, as PPO clamps the log-ratio it enters
/// (`ppo::LOG_RATIO_MAX`); the decoder has already refused every non-finite value.
pub fn check_chunk(r: &Rollout, g: &GuardConfig) -> std::result::Result<(), Refusal> {
    let fields: [(&'static str, &[f32], f64, &str); 3] = [
        ("obs", &r.obs, g.max_abs_obs, "guard.max_abs_obs"),
        ("final_obs", &r.final_obs, g.max_abs_obs, "guard.max_abs_obs"),
        ("rewards", &r.rewards, g.max_abs_reward, "guard.max_abs_reward"),
    ];
    for (field, values, bound, key) in fields {
        if let Some(i) = values.iter().position(|x| !x.is_finite() || x.abs() as f64 > bound) {
            let what = format!("{field}[{i}] = {:e} is beyond {key} = {bound:e}", values[i]);
            return Err(Refusal { field, what });
        }
    }
    Ok(())
}

/// Refusals per actor: in a row (reset by an admitted chunk), and in all by field.
#[derive(Debug, Default)]
pub struct Guard {
    in_a_row: BTreeMap<String, u32>,
    by_field: BTreeMap<(String, &'static str), u64>,
}

impl Guard {
    /// Counts one refused chunk of `actor`; fails once `max_in_a_row` of its chunks in a row were
    /// refused.
    pub fn refuse(&mut self, actor: &str, refusal: &Refusal, max_in_a_row: u32) -> Result<()> {
        *self.by_field.entry((actor.to_string(), refusal.field)).or_default() += 1;
        let n = self.in_a_row.entry(actor.to_string()).or_default();
        *n += 1;
        if *n >= max_in_a_row {
            bail!(
                "actor {actor}: {n} chunks in a row refused (guard.max_refused_chunks = {max_in_a_row}), the last for \
                 {}: its env returns numbers that would poison training; fix or wrap the env, or raise the bound \
                 (docs/design.md §2 \"Bad numbers\")",
                refusal.what
            );
        }
        Ok(())
    }

    /// A chunk of `actor` joined the batch: its refusals are no longer in a row.
    pub fn admitted(&mut self, actor: &str) {
        self.in_a_row.remove(actor);
    }

    /// `guard/refused` (all chunks refused) and `guard/refused/<actor>/<field>`.
    pub fn metrics(&self, row: &mut Map<String, Value>) {
        row.insert("guard/refused".into(), json!(self.by_field.values().sum::<u64>()));
        for ((actor, field), n) in &self.by_field {
            row.insert(format!("guard/refused/{actor}/{field}"), json!(n));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A chunk of `t` steps of `k` envs, observations of `d` values, every number finite and small.
    fn rollout(actor: &str, t: usize, k: usize, d: usize) -> Rollout {
        Rollout {
            actor_id: actor.into(),
            policy_version: 0,
            chunk_seq: 0,
            t: t as u32,
            k: k as u32,
            obs_dim: d as u32,
            act_dim: 1,
            obs: vec![0.5; (t + 1) * k * d],
            actions: vec![0.1; t * k],
            behavior_logp: vec![-1.0; t * k],
            selected: vec![0; t * k],
            kl: vec![0.0; t * k],
            rewards: vec![1.0; t * k],
            terminated: vec![0; t * k],
            truncated: vec![0; t * k],
            final_obs: Vec::new(),
        }
    }

    #[test]
    fn a_value_beyond_its_bound_is_named() {
        let g = GuardConfig::default();
        let mut r = rollout("a", 2, 3, 4);
        assert_eq!(check_chunk(&r, &g), Ok(()));
        r.obs[5] = 1e25;
        let e = check_chunk(&r, &g).unwrap_err();
        assert_eq!(e.field, "obs");
        assert!(e.what.contains("obs[5] = 1e25"), "{}", e.what);
        r.obs[5] = 0.0;
        r.rewards[1] = -1e30;
        assert_eq!(check_chunk(&r, &g).unwrap_err().field, "rewards");
        r.rewards[1] = 1e10; // the bound itself is admitted
        assert_eq!(check_chunk(&r, &g), Ok(()));
        r.behavior_logp[0] = -1e30; // no bound: PPO clamps the log-ratio
        assert_eq!(check_chunk(&r, &g), Ok(()));
    }

    #[test]
    fn refusals_in_a_row_stop_and_an_admitted_chunk_resets_them() {
        let mut g = Guard::default();
        let r = Refusal { field: "obs", what: "obs[0] = 1e25 is beyond guard.max_abs_obs = 1e10".into() };
        for _ in 0..4 {
            g.refuse("a", &r, 5).unwrap();
        }
        g.admitted("a");
        for _ in 0..4 {
            g.refuse("a", &r, 5).unwrap();
            g.refuse("b", &r, 5).unwrap();
        }
        let e = g.refuse("a", &r, 5).unwrap_err().to_string();
        assert!(e.contains("actor a") && e.contains("obs[0] = 1e25"), "{e}");
        let mut row = Map::new();
        g.metrics(&mut row);
        assert_eq!((row["guard/refused"].clone(), row["guard/refused/a/obs"].clone()), (json!(13), json!(9)));
    }
}
